"""Shared runtime: Zenoh sessions, typed pub/sub, lockstep time, logging, launcher, CLI."""
