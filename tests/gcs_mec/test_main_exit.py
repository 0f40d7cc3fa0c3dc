"""``python -m gcs_mec``'s exit: ``os._exit`` only after a ``--swarm`` run closed everything, and
then with the log file flushed, the standard streams flushed and the exit status kept."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import gcs_mec.cli.swarm as swarm
from gcs_mec.__main__ import exit_now

ROOT = Path(__file__).resolve().parents[2]

_SCRIPT = """
import logging, sys, atexit
from pathlib import Path
import gcs_mec.cli.swarm as swarm
from gcs_mec.__main__ import exit_now
log = logging.getLogger("gcs_mec.test")
handler = logging.FileHandler(sys.argv[1])
logging.getLogger().addHandler(handler)
logging.getLogger().setLevel(logging.INFO)
log.info("the last line")
atexit.register(lambda: Path(sys.argv[2]).write_text("atexit ran"))
sys.stdout.write("summary without a newline")
sys.stderr.write("status line")
swarm._CLOSED["ok"] = sys.argv[3] == "closed"
exit_now(int(sys.argv[4]))
"""


@pytest.mark.parametrize("code", [0, 1, 130])
def test_a_cleanly_closed_run_exits_at_once_with_its_logs_and_streams_flushed(tmp_path, code):
    log_file, marker = tmp_path / "mec.log", tmp_path / "atexit"
    p = subprocess.run([sys.executable, "-c", _SCRIPT, str(log_file), str(marker), "closed", str(code)],
                       capture_output=True, text=True, timeout=60, cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == code, p.stderr
    assert p.stdout == "summary without a newline" and p.stderr == "status line"
    assert log_file.read_text() == "the last line\n"
    assert not marker.exists()  # the interpreter's exit handlers were skipped: os._exit


def test_otherwise_the_ordinary_exit(tmp_path):
    log_file, marker = tmp_path / "mec.log", tmp_path / "atexit"
    p = subprocess.run([sys.executable, "-c", _SCRIPT, str(log_file), str(marker), "open", "2"],
                       capture_output=True, text=True, timeout=60, cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 2 and marker.read_text() == "atexit ran"
    swarm._CLOSED["ok"] = False
    with pytest.raises(SystemExit) as exc:
        exit_now(3)  # in-process (tests, other subcommands): never os._exit
    assert exc.value.code == 3
