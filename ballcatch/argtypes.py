"""The command line's argument types: ``type=`` of argparse flags, one place for all.

Each returns the parsed value or raises :class:`argparse.ArgumentTypeError` with the value
and what was expected (argparse prints it with the flag). A leaf of ``ballcatch``.
"""

from __future__ import annotations

import argparse
import math


def positive_int(text: str) -> int:
    """An integer of 1 or more."""
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"{v}: expected 1 or more")
    return v


def non_negative_int(text: str) -> int:
    """An integer of 0 or more."""
    v = int(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"{v}: expected 0 or more")
    return v


def positive_float(text: str) -> float:
    """A finite number above 0."""
    v = float(text)
    if not v > 0.0 or v != v or v == float("inf"):
        raise argparse.ArgumentTypeError(f"{text}: expected a positive number")
    return v


def non_negative_seconds(text: str) -> float:
    """[s] a finite duration of 0 or more."""
    v = float(text)
    if not v >= 0.0 or v == math.inf:
        raise argparse.ArgumentTypeError(f"{text}: expected 0 or more seconds")
    return v


def scale_or_auto(text: str) -> float | str:
    """``bench realtime --time-scale``: ``auto``, or a time scale as every service takes it."""
    from services.process import parse_time_scale

    return text if text == "auto" else parse_time_scale(text)
