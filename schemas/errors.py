"""One exception tree for the whole project; messages carry their context."""

from __future__ import annotations


class BallCatchError(Exception):
    """Root of every error raised on purpose by this project."""


class ConfigError(BallCatchError):
    """A configuration file or flag is invalid; the message names the field."""


class MessageError(BallCatchError):
    """A payload could not be decoded or validated."""


class KinematicsError(BallCatchError):
    """The robot model could not be built or a frame is unknown."""


class LockstepError(BallCatchError):
    """A lockstep participant did not answer in time or answered out of order."""


class SafetyError(BallCatchError):
    """A command or state violates a safety limit."""
