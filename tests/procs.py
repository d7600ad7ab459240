"""Child processes the tests start and stop as a person at a terminal would."""

from __future__ import annotations

import signal


def ctrl_c_default() -> None:
    """In the child (``preexec_fn``): Ctrl-C back to its default, as in a terminal.

    A test run started in the background of a non-interactive shell (a CI job, ``nohup ...
    &``) has SIGINT ignored, and an ignored signal stays ignored across ``exec``: a command
    a test stops with Ctrl-C would then never see it (and, killed after the test's grace
    period, left its services running).
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)
