"""Lockstep SITL runs equal batch rows (issue 8): real processes, UDP, MAVLink and the Zenoh
link emulator against ``run_batch`` of the same (mode, n, tau 0, run, seed) at a constant PER.

One test per mode runs both PER cases at once (two stacks side by side), so the five modes cost
five start-ups of wall time. The dt1 case also checks ``ul_ok`` against the SWARM_STATE frames
in the MEC's tlogs. dt1 at n = 20 on the paper plant: ``benchmarks/lockstep_equality.py``.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from pymavlink import mavutil

from gcs_mec.batch.engine import run_batch
from missions import load_mission
from sitl_helpers import stop_tree, swarm_cmd, write_easy_mission
from uav_firmware_sim.dialect import dialect_name
from uav_firmware_sim.swarm_agent import MEC_SYSID

KEYS = ("iterations", "moves", "ul_tx", "dl_tx", "ul_ok", "dl_ok", "detours", "conv_fraction")
N, SEED, RUN = 5, 7, 2
PERS = (0.0, 0.3)


# Both worlds read the roadmap size and the round cap from the mission, so equality does not
# depend on them: 400 PRM milestones still give dt1/dt2 their detours on this map at a fraction of
# the CPU of 1500, and 80 rounds (not 150) still hold the PER 0 convergences of dt1/dt2/p2p
# (rounds 49-60) and 80 rounds of losses and retries at PER 0.3, in about half the rounds' time.
ROADMAP_VERTICES, MAX_ITERATIONS = 400, 80


@pytest.fixture(scope="module")
def mission_path(tmp_path_factory):
    return write_easy_mission(tmp_path_factory.mktemp("mission"), ROADMAP_VERTICES, MAX_ITERATIONS)


def _lockstep_runs(tmp: Path, mission_path: Path, mode: str, timeout_s: float = 150.0) -> dict[float, dict]:
    """Both PER cases of ``mode`` as concurrent ``--swarm N --lockstep`` runs; summaries by PER."""
    procs = {}
    for per in PERS:
        out = tmp / f"{mode}_{per}.json"
        cmd = swarm_cmd("--swarm", str(N), "--mode", mode, "--mission", str(mission_path), "--seed", str(SEED),
                        "--run", str(RUN), "--per", str(per), "--no-latency", "--lockstep", "--no-rerun",
                        "--log-dir", str(tmp / f"logs_{per}"), "--json", str(out))  # one run folder each
        procs[per] = (subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), out)
    res = {}
    try:
        for per, (p, out) in procs.items():
            _, err = p.communicate(timeout=timeout_s)
            assert p.returncode == 0, err[-1500:]
            res[per] = json.loads(out.read_text())
    finally:
        for p, _ in procs.values():
            if p.poll() is None:
                stop_tree(p)
    return res


def _swarm_state_frames_received(summary: dict) -> int:
    """SWARM_STATE frames the MEC received, read back from its tlogs with pymavlink."""
    n = 0
    for tlog in summary["tlogs"]:
        conn = mavutil.mavlink_connection(tlog, dialect=dialect_name())
        while (msg := conn.recv_match(type="SWARM_STATE")) is not None:
            n += msg.get_srcSystem() != MEC_SYSID and msg.target_system == MEC_SYSID
        conn.close()
    return n


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["dt1", "dt2", "p2p", "rw1", "rw2"])
def test_lockstep_equals_batch_row(tmp_path, mission_path, mode):
    mission = load_mission(mission_path)
    sitl = _lockstep_runs(tmp_path, mission_path, mode)
    for per in PERS:
        row = run_batch(mission, mode, N, 0, [RUN], seed=SEED, per=per)[0]
        s = sitl[per]
        assert s["lockstep"] and s["status"] == "completed"
        diff = {k: (row[k], s[k]) for k in KEYS if row[k] != s[k]}
        assert not diff, f"{mode} PER {per}: (batch, SITL) {diff}"
        if per > 0:  # the case exercises losses (and retries in dt2/rw2)
            assert row["ul_ok"] < row["ul_tx"] and s["dropped"] > 0
        if mode == "dt1":
            assert _swarm_state_frames_received(s) == s["ul_ok"]
        if mode in ("dt1", "dt2") and per == 0:
            assert row["detours"] > 0  # the mission makes detours happen


@pytest.mark.slow
def test_lockstep_equals_batch_row_with_the_per_map(tmp_path):
    """The mission's PER map: the emulator looks fates up at the true cells, which lockstep keeps
    equal to the brains' cells (truth tagged with the round, detours flown cell by cell). A weak
    transmitter makes the easy mission's PER map lossy in places (90th percentile ~0.25)."""
    mission_path = write_easy_mission(tmp_path / "mission", ROADMAP_VERTICES, MAX_ITERATIONS)
    mission_path.write_text(mission_path.read_text() + "[link]\nbs_tx_power_dbm = -4.0\nue_tx_power_dbm = -8.0\n")
    out = tmp_path / "map.json"
    cmd = swarm_cmd("--swarm", str(N), "--mode", "dt2", "--mission", str(mission_path), "--seed", str(SEED),
                    "--run", str(RUN), "--no-latency", "--lockstep", "--no-rerun", "--log-dir", str(tmp_path / "logs"),
                    "--json", str(out))
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=150)
    assert p.returncode == 0, p.stderr[-1500:]
    s = json.loads(out.read_text())
    row = run_batch(load_mission(mission_path), "dt2", N, 0, [RUN], seed=SEED)[0]
    diff = {k: (row[k], s[k]) for k in KEYS if row[k] != s[k]}
    assert not diff, f"dt2 PER map: (batch, SITL) {diff}"
    assert s["per_override"] is None and row["ul_ok"] < row["ul_tx"]
