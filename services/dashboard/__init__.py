"""`proctor dashboard`: the live web page of a running deployment and its browser teleop station."""
