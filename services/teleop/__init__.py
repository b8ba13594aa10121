"""Teleop stations: a device (scripted operator, later MTM/joystick) driving an actor under a lease.

`devices` defines the `Device` interface, `station.StationCore` the transport-free lease and command
logic, `main` the Zenoh shell (`proctor attach`).
"""
