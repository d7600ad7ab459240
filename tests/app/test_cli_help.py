"""Every ``ballcatch`` option says what it does, and its default where it has one."""

from __future__ import annotations

import argparse
from collections.abc import Iterator

from ballcatch.cli import build_parser

OWN_HELP: set[str] = set()  # subcommands whose flags another module documents


def _options(p: argparse.ArgumentParser, path: tuple[str, ...] = ()) -> Iterator[
        tuple[str, argparse.Action]]:
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sp in a.choices.items():
                if name not in OWN_HELP:
                    yield from _options(sp, (*path, name))
        elif a.dest != "help":
            yield " ".join(path) + " " + "/".join(a.option_strings or [a.dest]), a


def test_every_option_has_help_and_names_its_default():
    """No option without help; one with a default value says which (or is a choice list)."""
    missing = [name for name, a in _options(build_parser()) if not a.help]
    assert not missing, missing
    silent = [name for name, a in _options(build_parser())
              if a.default not in (None, False, [], argparse.SUPPRESS) and a.option_strings
              and "default" not in (a.help or "") and "(0:" not in (a.help or "")]
    assert not silent, silent
