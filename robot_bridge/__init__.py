"""Robot bridge: limits and watchdog between the controller and a robot backend."""
