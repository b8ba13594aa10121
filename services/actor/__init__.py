"""The actor: runs one simulated task, obeys the supervisor's control, streams transitions.

`core.ActorCore` holds all the logic and no transport; `main` is the Zenoh shell (`proctor actor`).
"""
