"""MAVLink telemetry logs (.tlog), pymavlink's format: 8-byte big-endian microsecond
UNIX timestamp followed by the raw frame, frame after frame. Readable by
``mavutil.mavlink_connection(path)``, mavlogdump.py and MAVExplorer.

One file per vehicle link (``tlog/<sysid>.tlog``), holding what the MEC sent to and
received from that system id.
"""

from __future__ import annotations

import logging
import struct
from pathlib import Path

log = logging.getLogger(__name__)

_TS = struct.Struct(">Q")


class TlogWriter:
    """Append frames to ``<folder>/<sysid>.tlog``; ``tap(direction, sysid, raw, t_wall_s)``.

    ``flush_every``: flush the files written every so many frames; None: only on :meth:`flush`
    (and when a file's buffer fills), for an owner that flushes at its own pace: ``--swarm``'s
    journal flushes before every round's commit and cuts what came after it on resume, so
    flushing in between only cost write calls (at 1,000 vehicles about one per frame)."""

    def __init__(self, folder: str | Path, flush_every: int | None = 256):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._files: dict[int, object] = {}
        self._sizes: dict[int, int] = {}  # bytes in each file (its length once flushed)
        self._dirty: set[int] = set()  # files written since the last flush
        self._pending = 0
        self.flush_every = flush_every
        self.frames = 0
        self.closed = False

    def path(self, sysid: int) -> Path:
        return self.folder / f"{sysid}.tlog"

    def tap(self, direction: str, sysid: int, raw: bytes, t_wall_s: float) -> None:
        """Record one frame (``direction`` is informational: rx and tx share a file)."""
        if self.closed:
            return
        f = self._files.get(sysid)
        if f is None:
            f = self._files[sysid] = open(self.path(sysid), "ab")
            self._sizes[sysid] = f.tell()  # append mode: the length of what an earlier run wrote
        rec = _TS.pack(int(t_wall_s * 1e6)) + raw
        f.write(rec)
        self._sizes[sysid] += len(rec)
        self._dirty.add(sysid)
        self.frames += 1
        self._pending += 1
        if self.flush_every is not None and self._pending >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        """Flush the files written since the last flush (with 1,000 vehicles, flushing every
        file every 256 frames cost more than the frames' writes)."""
        for sysid in self._dirty:
            try:
                self._files[sysid].flush()
            except (OSError, ValueError):
                pass
        self._dirty.clear()
        self._pending = 0

    def sizes(self) -> dict[str, int]:
        """``{"<sysid>.tlog": length}`` of every file written, counted as written (the file's
        length on disk after :meth:`flush`; no ``stat`` per file)."""
        return {f"{sysid}.tlog": n for sysid, n in self._sizes.items()}

    def close(self) -> None:
        self._dirty.update(self._files)
        self.flush()
        for f in self._files.values():
            try:
                f.close()
            except OSError:
                pass
        self.closed = True

    def files(self) -> list[Path]:
        return sorted(self.path(s) for s in self._files)
