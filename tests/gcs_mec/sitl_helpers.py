"""Shared by the SITL tests: the CLI runner and process-tree clean-up (mission: ``mission_helpers``)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from mission_helpers import write_easy_mission  # noqa: F401 (re-exported for the SITL tests)

def swarm_cmd(*args: str, report: bool = False) -> list[str]:
    """``python -m gcs_mec ARGS``; a ``--swarm`` run skips the end-of-run report (about 1.7 s CPU)
    unless ``report``."""
    skip = ["--no-report"] if "--swarm" in args and not report else []
    return [sys.executable, "-m", "gcs_mec", *args, *skip]


def stop_tree(proc: subprocess.Popen, grace_s: float = 15.0) -> tuple[str, str]:
    """SIGTERM ``proc`` (the MEC stops its children and writes its summary), then SIGKILL whatever
    of its process tree is left: no process survives a test, even one that timed out."""
    import psutil

    try:
        kids = psutil.Process(proc.pid).children(recursive=True)
    except psutil.Error:
        kids = []
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        out, err = proc.communicate(timeout=grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate(timeout=5)
    for k in kids:
        try:
            k.kill()
        except psutil.Error:
            pass
    return out or "", err or ""


def run_bounded(cmd: list[str], timeout_s: float) -> subprocess.CompletedProcess:
    """``subprocess.run`` whose timeout stops the whole process tree cleanly (see :func:`stop_tree`)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        _, err = stop_tree(proc)
        raise AssertionError(f"{' '.join(cmd[2:5])}... did not finish in {timeout_s:g} s: {err[-1500:]}") from None
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def run_swarm(tmp: Path, *args: str, timeout_s: float = 90.0, report: bool = False) -> tuple[subprocess.CompletedProcess, dict]:
    """Run ``python -m gcs_mec --swarm ...`` with --json; returns (process, summary)."""
    out = Path(tmp) / "summary_cli.json"
    p = run_bounded(swarm_cmd(*args, "--log-dir", str(Path(tmp) / "logs"), "--json", str(out), report=report), timeout_s)
    summary = json.loads(out.read_text()) if out.exists() else {}
    return p, summary


def child_cmdline(pid: int, *words: str) -> list[str]:
    """Command line of the first descendant of ``pid`` whose argv holds all ``words`` ([] if none)."""
    import psutil

    for p in psutil.Process(pid).children(recursive=True):
        try:
            cmd = p.cmdline()
        except psutil.Error:
            continue
        if all(w in cmd for w in words):
            return cmd
    return []
class StatusReader:
    """The MEC's live status line through a pseudo-terminal (it redraws it every round there)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.text = ""
        self.round = -1
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while True:
            try:
                chunk = os.read(self.fd, 65536).decode("utf-8", "replace")
            except OSError:  # EIO: the child closed the terminal
                return
            if not chunk:
                return
            self.text += chunk
            rounds = re.findall(r"round\s+(\d+)", self.text[-4096:])
            if rounds:
                self.round = max(self.round, int(rounds[-1]))


def until(pred, timeout_s: float, what: str):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        got = pred()
        if got:
            return got
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")
