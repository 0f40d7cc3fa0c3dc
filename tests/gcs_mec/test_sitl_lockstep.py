"""Lockstep SITL runs equal batch rows (issues 8 and 9): real processes, UDP, MAVLink and the
Zenoh link emulator against ``run_batch`` of the same (profile, mode, n, tau 0, run, seed) at a
constant PER.

One test per mode runs its three cases at once (three stacks side by side: profile ``ours`` at
PER 0 and 0.3, profile ``paper`` at PER 0.3 with a 60-round cap), so the five modes cost five
start-ups of wall time. The dt1 case also checks ``ul_ok`` against the SWARM_STATE frames
in the MEC's tlogs. dt1 at n = 20 on the paper plant: ``benchmarks/lockstep_equality.py``.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest
from pymavlink import mavutil

from gcs_mec.batch.engine import run_batch
from missions import load_mission
from missions.profiles import apply_profile, with_overrides
from sitl_helpers import stop_tree, swarm_cmd, write_easy_mission
from uav_firmware_sim.dialect import dialect_name
from uav_firmware_sim.swarm_agent import MEC_SYSID

KEYS = ("iterations", "moves", "ul_tx", "dl_tx", "ul_ok", "dl_ok", "detours", "conv_fraction")
N, SEED, RUN = 5, 7, 2
CASES = (("ours", 0.0), ("ours", 0.3), ("paper", 0.3))  # (profile, PER)
PAPER_CAP = 60  # rounds: under ``paper`` rw1, rw2 and p2p run to the cap on this mission


# Both worlds read the roadmap size and the round cap from the mission, so equality does not
# depend on them: 400 PRM milestones still give dt1/dt2 their detour on this map at a fraction of
# the CPU of 1500 (each MEC start and run_batch), and 80 rounds (not 150) still hold the ``ours``
# convergences (dt1/dt2/rw1/rw2 at PER 0, rounds 25-26; dt1/dt2/rw2 at PER 0.3, rounds 24-38) and
# 80 rounds of losses and retries; p2p (150 rounds at PER 0, 124 at 0.3) and rw1 at 0.3 stop at 80.
ROADMAP_VERTICES, MAX_ITERATIONS = 400, 80


@pytest.fixture(scope="module")
def mission_path(tmp_path_factory):
    return write_easy_mission(tmp_path_factory.mktemp("mission"), ROADMAP_VERTICES, MAX_ITERATIONS)


def _mission_of(mission_path: Path, profile: str):
    """The mission a case runs: the file with ``profile`` applied (``paper`` also capped)."""
    m = apply_profile(load_mission(mission_path), profile)
    return with_overrides(m, {"convergence.max_iterations": PAPER_CAP}) if profile == "paper" else m


def _lockstep_runs(tmp: Path, mission_path: Path, mode: str, timeout_s: float = 180.0) -> dict[tuple, dict]:
    """The CASES of ``mode`` as concurrent ``--swarm N --lockstep`` runs; summaries by case."""
    procs = {}
    for profile, per in CASES:
        out = tmp / f"{mode}_{profile}_{per}.json"
        cap = ["--max-iterations", str(PAPER_CAP)] if profile == "paper" else []
        cmd = swarm_cmd("--swarm", str(N), "--mode", mode, "--mission", str(mission_path), "--seed", str(SEED),
                        "--run", str(RUN), "--per", str(per), "--no-latency", "--lockstep", "--no-rerun",
                        "--profile", profile, *cap,
                        "--log-dir", str(tmp / f"logs_{profile}_{per}"), "--json", str(out))  # one run folder each
        procs[profile, per] = (subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), out)
    res = {}
    try:
        for case, (p, out) in procs.items():
            _, err = p.communicate(timeout=timeout_s)
            assert p.returncode == 0, err[-1500:]
            res[case] = json.loads(out.read_text())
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
    sitl = _lockstep_runs(tmp_path, mission_path, mode)
    for (profile, per), s in sitl.items():
        row = run_batch(_mission_of(mission_path, profile), mode, N, 0, [RUN], seed=SEED, per=per)[0]
        assert s["lockstep"] and s["status"] == "completed" and s["profile"] == profile
        diff = {k: (row[k], s[k]) for k in KEYS if row[k] != s[k]}
        assert not diff, f"{mode} {profile} PER {per}: (batch, SITL) {diff}"
        if per > 0:  # the case exercises losses (and retries in dt2/rw2)
            assert row["ul_ok"] < row["ul_tx"] and s["dropped"] > 0
        if mode == "dt1" and profile == "ours":
            assert _swarm_state_frames_received(s) == s["ul_ok"]
        if mode in ("dt1", "dt2") and (profile == "paper" or per == 0):
            assert row["detours"] > 0  # the mission makes detours happen (paper: the incremental roadmap's)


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


@pytest.mark.slow
def test_lockstep_equals_batch_row_with_the_compiled_brain(tmp_path, mission_path):
    """Vehicle hosts on the brain's compiled kernels (``SWARM_BRAIN_COMPILED=on``: what hosts of
    many vehicles run, here at N = 5, batches of one to five agents) keep the row: dt2 at PER 0.3
    (losses, retries, hovers and detours)."""
    out = tmp_path / "compiled.json"
    cmd = swarm_cmd("--swarm", str(N), "--mode", "dt2", "--mission", str(mission_path), "--seed", str(SEED),
                    "--run", str(RUN), "--per", "0.3", "--no-latency", "--lockstep", "--no-rerun", "--profile", "ours",
                    "--log-dir", str(tmp_path / "logs"), "--json", str(out))
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=150,
                       env=dict(os.environ, SWARM_BRAIN_COMPILED="on"))
    assert p.returncode == 0, p.stderr[-1500:]
    s = json.loads(out.read_text())
    row = run_batch(_mission_of(mission_path, "ours"), "dt2", N, 0, [RUN], seed=SEED, per=0.3)[0]
    diff = {k: (row[k], s[k]) for k in KEYS if row[k] != s[k]}
    assert not diff, f"dt2 compiled brain: (batch, SITL) {diff}"
    logs = "".join(f.read_text(errors="replace") for f in (tmp_path / "logs").rglob("*.log"))
    assert "brain on the compiled kernels" in logs, sorted(str(f) for f in (tmp_path / "logs").rglob("*"))
    assert row["ul_ok"] < row["ul_tx"] and row["detours"] > 0
