"""Fuzz, short version of ``benchmarks/bench_fuzz.py`` (which sends 10^6 to each target).

10^4 fuzzed datagrams (random bytes, truncated, bad CRC, valid CRC with random payload,
unknown ids, MAVLink 1, oversized, signed garbage, corrupted) to a real ``gcs_mec serve`` and
4000 to a real ``python -m uav_firmware_sim``: no crash, no traceback, every datagram read
(paced, 0 kernel drops), a legitimate client served afterwards, RSS bounded.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from uav_firmware_sim.fuzz import KINDS

BENCH = Path(__file__).parents[2] / "benchmarks" / "bench_fuzz.py"


@pytest.mark.slow
def test_fuzzed_mec_and_vehicle_survive_and_still_serve(tmp_path):
    out = tmp_path / "fuzz.json"
    p = subprocess.run([sys.executable, str(BENCH), "--datagrams", "10000", "--vehicle-datagrams", "4000",
                        "--vehicle-rate", "1900", "--json", str(out)],
                       capture_output=True, text=True, timeout=240, env={**os.environ})
    assert p.returncode == 0, p.stdout + p.stderr[-2000:]
    res = json.loads(out.read_text())
    for name, n in (("mec", 10000), ("vehicle", 4000)):
        r = res[name]
        assert r["sent"] == n and not r["crashed"] and r["exit_code"] == 0 and not r["traceback"]
        assert r["legit_client_served"] and r["kernel_drops"] == 0 and r["rss_ok"]
        assert set(r["kinds"]) == set(KINDS) and min(r["kinds"].values()) > n // 20
    mec = res["mec"]
    assert mec["mec_endpoint"]["bad_datagrams"] > 0 and mec["rejected_by_reason"]["unknown_id"] > 0
    assert mec["admission"]["dropped_frames"]["no_heartbeat"] > 0  # fuzz frames never admit a vehicle by themselves
    counters = res["vehicle"]["vehicle_counters"]
    assert counters["rx_datagrams"] >= 4000 and counters["rx_malformed"] > 0 and counters["rx_mavlink1"] > 0
    assert "PASS" in p.stdout and "FAIL" not in p.stdout
