"""Shared CLI plumbing: one-line usage errors (exit 2), mission loading, logging set-up."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import NoReturn

from missions import Mission, MissionError, load_mission

EXIT_USAGE = 2


class UsageError(Exception):
    """A bad flag or input file: reported as one line on stderr, exit status 2."""


class OneLineParser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line on stderr and exit status 2."""

    def error(self, message: str) -> NoReturn:  # noqa: D401 - argparse API
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_USAGE)


def load_mission_or_usage(path: str | Path) -> Mission:
    try:
        return load_mission(path)
    except MissionError as exc:
        raise UsageError(str(exc)) from None


def csv_list(kind, name: str):
    """argparse type for comma-separated lists (``10,20,30``)."""

    def parse(text: str):
        try:
            return [kind(v) for v in text.split(",") if v.strip() != ""]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: expected comma-separated values, got {text!r}") from None

    return parse


def setup_logging(verbose: bool = False) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )
