"""Shared runtime and shared models of every service; the launcher and CLI are in ``ballcatch``.

Runtime: the Zenoh node and router, session config, QoS, codec, clocks, lockstep and the lab's
delays, the transport-free handler seam, the service builder and entry point, the real-time
loop, clock sync, logging. Models: the world, the flight models, the quintic, the robot.
"""
