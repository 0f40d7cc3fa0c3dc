"""CLI plumbing shared by every ``__main__`` of every package: one-line usage errors (exit 2),
mission loading, logging set-up, checked numeric flags and the subcommand dispatcher.

It lives in ``missions`` (the bottom of the import graph) so that no package reaches up for it.
"""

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


def load_mission_or_usage(path: str | Path, profile: str | None = None) -> Mission:
    """The mission at ``path`` with rule ``profile`` applied (None: the file's values); a bad
    file or profile is a one-line :class:`UsageError`."""
    from .profiles import apply_profile

    try:
        return apply_profile(load_mission(path), profile)
    except MissionError as exc:
        raise UsageError(str(exc)) from None


def add_profile_argument(parser) -> None:
    """``--profile paper|ours``: the rule profile every CLI applies to the mission the same way
    (docs/study.md, 'Profiles'); without it the mission file's values apply."""
    from .profiles import PROFILES

    parser.add_argument("--profile", choices=list(PROFILES), default=None,
                        help="rule profile applied to the mission (docs/study.md, 'Profiles'; default: the file's values)")


def csv_list(kind, name: str):
    """argparse type for comma-separated lists (``10,20,30``); ``kind`` may be a :func:`number` type."""

    def parse(text: str):
        try:
            return [kind(v) for v in text.split(",") if v.strip() != ""]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: expected comma-separated values, got {text!r}") from None
        except argparse.ArgumentTypeError as exc:  # a checked element type (``number``)
            raise argparse.ArgumentTypeError(f"{exc} (in {text!r})") from None

    return parse


def number(kind=float, *, min_value=None, max_value=None, min_inclusive=True, name: str = "value"):
    """argparse type for a finite number in a range (NaN and inf are always refused).

    ``number(float, min_value=0, min_inclusive=False)`` accepts only positive finite floats; the
    error names the flag's value and the bound, as one line.
    """
    import math

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, got {text!r}") from None
        if isinstance(value, float) and not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
        if min_value is not None and (value < min_value or (not min_inclusive and value == min_value)):
            raise argparse.ArgumentTypeError(f"must be {'>=' if min_inclusive else '>'} {min_value}, got {text!r}")
        if max_value is not None and value > max_value:
            raise argparse.ArgumentTypeError(f"must be <= {max_value}, got {text!r}")
        return value

    parse.__name__ = name
    return parse


def setup_logging(verbose: bool = False) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )


_CLOSED = {"ok": False}  # set by mark_closed(): every file of this process is written and closed


def mark_closed(ok: bool = True) -> None:
    """Say that this process wrote and closed every file it opened (its logs aside, which
    :func:`exit_now` flushes): it may then end with ``os._exit``."""
    _CLOSED["ok"] = ok


def hard_exit(code: int) -> NoReturn:
    """Flush the logs and the standard streams, then ``os._exit(code)``: no interpreter teardown
    (numba's, Zenoh's, Rerun's native teardown: 0.25-0.7 s, docs/performance.md), no atexit
    handlers. Only for a process whose files are all written and closed."""
    import os

    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def exit_now(code: int) -> NoReturn:
    """End a command-line process with ``code``: :func:`hard_exit` after :func:`mark_closed`,
    else the ordinary ``SystemExit``. For ``if __name__ == "__main__"`` blocks only."""
    if _CLOSED["ok"]:
        hard_exit(code)
    raise SystemExit(code)


def dispatch(prog: str, package: str, subcommands: dict[str, tuple[str, str]], usage: str,
             argv: list[str], default: str = "run") -> int:
    """Run ``package.<module>`` for the subcommand in ``argv[0]`` (``default`` when absent).

    ``subcommands`` maps a name to (module, help); each module offers
    ``add_arguments(parser)`` and ``run(args) -> int``. Usage errors: one line, exit 2.
    """
    import importlib

    if argv and argv[0] in ("-h", "--help"):
        sys.stdout.write(usage + "".join(f"  {k:<14} {v[1]}\n" for k, v in subcommands.items()))
        return 0
    name = argv[0] if argv and argv[0] in subcommands else default
    if argv and argv[0] == name:
        argv = argv[1:]
    module_name, help_text = subcommands[name]
    module = importlib.import_module(f"{package}.{module_name}")
    full_prog = prog + ("" if name == default else f" {name}")
    parser = OneLineParser(prog=full_prog, description=help_text)
    module.add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return int(module.run(args) or 0)
    except UsageError as exc:
        sys.stderr.write(f"{full_prog}: error: {exc}\n")
        return EXIT_USAGE
    except KeyboardInterrupt:
        sys.stderr.write(f"{full_prog}: interrupted\n")
        return 130
