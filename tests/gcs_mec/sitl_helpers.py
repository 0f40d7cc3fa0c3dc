"""Shared by the SITL tests: the CLI runner and process-tree clean-up (mission: ``mission_helpers``)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

from mission_helpers import write_easy_mission  # noqa: F401 (re-exported for the SITL tests)

def swarm_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "gcs_mec", *args]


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


def run_swarm(tmp: Path, *args: str, timeout_s: float = 90.0) -> tuple[subprocess.CompletedProcess, dict]:
    """Run ``python -m gcs_mec --swarm ...`` with --json; returns (process, summary)."""
    out = Path(tmp) / "summary_cli.json"
    p = run_bounded(swarm_cmd(*args, "--log-dir", str(Path(tmp) / "logs"), "--json", str(out)), timeout_s)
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
