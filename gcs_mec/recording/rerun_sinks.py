"""Where a run's Rerun stream goes: always ``run.rrd``, plus a live viewer on request.

``--spawn`` starts a native Rerun viewer (``rr.spawn``) and streams the run to it;
``--connect URL`` streams to a viewer or server that is already running (``rerun``,
``rerun --serve-grpc``, ``rerun --serve-web``), URL like ``rerun+http://127.0.0.1:9876/proxy``.
Both keep writing the file: one ``RecordingStream`` with several sinks (``set_sinks``).
When the run closes, :func:`compact_rrd` rewrites the file with ``rerun rrd optimize``.
"""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover - rerun (~0.3 s) is imported where a sink opens: the CLI starts the emulator first
    import rerun as rr

log = logging.getLogger(__name__)

DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"


@dataclass(frozen=True)
class ViewerOptions:
    """Live viewing of a run: spawn a viewer, and/or connect to one at ``connect_url``."""

    spawn: bool = False
    connect_url: str | None = None

    @property
    def live(self) -> bool:
        return self.spawn or self.connect_url is not None


def add_viewer_arguments(parser) -> None:
    parser.add_argument("--spawn", action="store_true",
                        help="open a Rerun viewer on the live run (run.rrd is still written)")
    parser.add_argument("--connect", default=None, metavar="URL", nargs="?", const=DEFAULT_URL,
                        help=f"stream the live run to a running Rerun viewer or server (default URL {DEFAULT_URL})")


def viewer_options(args) -> ViewerOptions:
    """``ViewerOptions`` from parsed flags; a bad URL is a ``ValueError`` naming it."""
    url = getattr(args, "connect", None)
    if url is not None and not url.startswith(("rerun://", "rerun+http://", "rerun+https://")):
        raise ValueError(f"--connect: expected rerun+http://HOST:PORT/proxy, got {url!r}")
    return ViewerOptions(spawn=bool(getattr(args, "spawn", False)), connect_url=url)


def open_sinks(rec: rr.RecordingStream, path: Path, viewer: ViewerOptions | None, blueprint) -> list[str]:
    """Attach the file sink and the live sinks to ``rec``; returns their descriptions.

    A live sink that cannot be opened (no display for ``--spawn``) is logged and skipped:
    the run and its file go on.
    """
    import rerun as rr

    sinks: list = [rr.FileSink(str(path))]
    names = [str(path)]
    viewer = viewer or ViewerOptions()
    if viewer.spawn:
        try:
            rec.spawn(connect=False, hide_welcome_screen=True)
            sinks.append(rr.GrpcSink(DEFAULT_URL))
            names.append("spawned viewer")
        except Exception as exc:  # noqa: BLE001 - optional
            log.warning("cannot spawn a Rerun viewer: %s", exc)
    if viewer.connect_url and not (viewer.spawn and viewer.connect_url == DEFAULT_URL):
        sinks.append(rr.GrpcSink(viewer.connect_url))
        names.append(viewer.connect_url)
    rec.set_sinks(*sinks, default_blueprint=blueprint)
    return names


def rerun_cli() -> list[str] | None:
    """The ``rerun`` command of the installed rerun-sdk (the ``rerun_cli`` package: its bundled
    binary itself when it is there, which saves the ~1 s of a Python start, else
    ``python -m rerun_cli``), else PATH."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).with_name("rerun.exe" if sys.platform.startswith("win") else "rerun")
        if sys.platform != "darwin" and "RERUN_CLI_PATH" not in os.environ and os.access(exe, os.X_OK):
            return [str(exe)]
        return [sys.executable, "-m", "rerun_cli"]
    except ImportError:
        exe = shutil.which("rerun")
        return [exe] if exe else None


def compact_rrd(path: Path, timeout_s: float = 120.0) -> bool:
    """Rewrite ``path`` with compacted chunks (``rerun rrd optimize``); the original is kept on failure."""
    cli = rerun_cli()
    if cli is None or not path.exists():
        return False
    tmp = path.with_suffix(".compact.rrd")
    env = dict(os.environ, RERUN_ANALYTICS="0")
    try:
        subprocess.run([*cli, "rrd", "optimize", str(path), "-o", str(tmp)], env=env,
                       check=True, timeout=timeout_s, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        tmp.replace(path)
        return True
    except (OSError, subprocess.SubprocessError) as exc:
        err = getattr(exc, "stderr", b"") or b""
        log.warning("rrd compaction failed (file left as written): %s %s", exc, err.decode(errors="replace")[-200:])
        tmp.unlink(missing_ok=True)
        return False
