"""``--swarm 1000``: four MAVLink networks of 250, one swarm (issue 11).

Three lockstep rounds of 1,000 real vehicle processes' worth of autopilots (4 hosts of 250),
one link emulator and the MEC with one UDP endpoint per network. Checks that every vehicle is
admitted on its own network (each endpoint hears exactly its 250 systems), that the run is
the batch engine's row (agent i of the batch is vehicle i + 1 over the networks, so the
network split changes nothing; detours: planned as in the batch, each accepted or counted
failed), and that every datagram is accounted for: each network's
uplink frames the emulator delivered are the frames that network's MEC endpoint took, and
every datagram that entered the emulator is one of its counted attempts.
About 30 CPU-seconds (MEC 5, emulator 5, hosts 4 x 3, start-up and the batch row the rest).
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from gcs_mec.batch.engine import run_batch
from missions import load_mission
from missions.profiles import with_overrides
from sitl_helpers import swarm_cmd, write_easy_mission

N, SEED, RUN, PER, ROUNDS = 1000, 7, 2, 0.1, 3
KEYS = ("iterations", "moves", "ul_tx", "dl_tx", "ul_ok", "dl_ok", "conv_fraction")


@pytest.mark.slow
def test_swarm_1000_on_four_networks(tmp_path: Path):
    mission_path = write_easy_mission(tmp_path / "mission", 400, 80)
    out = tmp_path / "summary.json"
    cmd = swarm_cmd("--swarm", str(N), "--vehicles-per-host", "250", "--mission", str(mission_path),
                    "--seed", str(SEED), "--run", str(RUN), "--per", str(PER), "--no-latency", "--lockstep",
                    "--no-rerun", "--max-iterations", str(ROUNDS), "--log-dir", str(tmp_path / "logs"),
                    "--json", str(out))
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=400)
    assert p.returncode == 0, p.stderr[-2000:]
    s = json.loads(out.read_text())
    assert s["status"] == "completed" and s["iterations"] == ROUNDS
    assert s["admission"]["admitted"] == N and s["vehicle_loss"]["lost"] == 0
    assert sorted(map(int, s["vehicles"])) == list(range(1, N + 1))

    nets = s["networks"]
    assert [n["vehicles"] for n in nets] == [250] * 4
    assert [n["systems_heard"] for n in nets] == [250] * 4  # every vehicle on its own network, nothing more
    assert len({n["port"] for n in nets}) == 4

    mission = with_overrides(load_mission(mission_path), {"convergence.max_iterations": ROUNDS})
    row = run_batch(mission, "dt1", N, 0, [RUN], seed=SEED, per=PER)[0]
    diff = {k: (row[k], s[k]) for k in KEYS if row[k] != s[k]}
    assert not diff, f"(batch, SITL) {diff}"
    # the batch row's detours were all planned; on a loaded machine a vehicle may cancel an upload on
    # its wall-clock mission time-out (MAV_MISSION_OPERATION_CANCELLED): counted, never lost
    assert s["detours_planned"] == row["detours"] > 0
    assert s["detours"] + s["detour_failures"] == s["detours_planned"]
    assert row["ul_ok"] < row["ul_tx"] and s["dropped"] > 0  # the run exercises losses

    link = json.loads(Path(s["link_stats_file"]).read_text())
    assert link["final"]
    for j, net in enumerate(nets):  # uplink: what the emulator delivered on network j reached its endpoint
        ids = range(250 * j + 1, 250 * (j + 1) + 1)
        up = [link["vehicles"][str(v)]["up"] for v in ids]
        assert sum(u["delivered"] for u in up) == net["rx_frames"] > 0
        assert all(u["attempts"] >= u["delivered"] for u in up)
    t, ev = link["totals"], link["events"]
    # every datagram in: a vehicle's (vehicle_rx), the MEC's (its tx frames), or a link-level retry
    assert t["up"]["attempts"] + t["down"]["attempts"] == ev["vehicle_rx"] + s["mec_endpoint"]["tx_frames"] + \
        ev.get("control_retries", 0)
    assert t["peer"]["attempts"] == 0  # no frame crossed to another vehicle (nor another network)
