"""``missions.cli.exit_now``: ``os._exit`` (logs and streams flushed, status kept, atexit skipped)
only after ``mark_closed()``; otherwise the ordinary ``SystemExit``."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

_SCRIPT = """
import atexit, logging, sys
from pathlib import Path
from missions.cli import exit_now, mark_closed
handler = logging.FileHandler(sys.argv[1])
logging.getLogger().addHandler(handler)
logging.getLogger("child").warning("the last line")
atexit.register(lambda: Path(sys.argv[2]).write_text("atexit ran"))
sys.stdout.write("no newline")
if sys.argv[3] == "closed":
    mark_closed()
exit_now(int(sys.argv[4]))
"""


@pytest.mark.parametrize("state, code", [("closed", 0), ("closed", 2), ("open", 0), ("open", 1)])
def test_exit_now(tmp_path, state, code):
    log_file, marker = tmp_path / "child.log", tmp_path / "atexit"
    p = subprocess.run([sys.executable, "-c", _SCRIPT, str(log_file), str(marker), state, str(code)],
                       capture_output=True, text=True, timeout=60, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == code, p.stderr
    assert p.stdout == "no newline" and log_file.read_text() == "the last line\n"
    assert marker.exists() == (state == "open")  # closed: the interpreter's teardown and atexit skipped
