"""A ``--swarm`` run's children are never orphaned for good (docs/faults.md, "The MEC crashes").

The real link emulator and a real vehicle host, started by the Orchestrator as in a run, watch
the MEC's lease file. While it is renewed they run (longer than their orphan time-out); once
it stops being renewed (the MEC died and nobody resumed it) they stop on their own, cleanly.
"""

from __future__ import annotations

import time

from gcs_mec.swarm.orchestrator import Orchestrator, StackConfig
from missions.lease import LeaseKeeper, LeaseWatch
from mission_helpers import write_easy_mission
from sitl_helpers import until
from udp_helpers import free_udp_port

TIMEOUT_S = 2.0


def test_lease_watch_expires_only_without_renewal(tmp_path):
    now = [1000.0]
    watch = LeaseWatch(tmp_path / "mec.lease", 5.0, wall=lambda: now[0])
    now[0] += 4.0
    assert not watch.expired()  # no file yet: counted from the watch's start
    now[0] += 2.0
    assert watch.expired()


def test_children_outlive_a_renewed_lease_and_stop_after_it_goes_stale(tmp_path):
    mission = write_easy_mission(tmp_path / "mission")
    proc_dir = tmp_path / "run" / "proc"
    cfg = StackConfig(mission_path=mission, run_id="orphans", n_agents=1, mode="dt1", seed=0, speedup=5.0,
                      mec_port=free_udp_port(), proc_dir=proc_dir,  # Zenoh port: the OS's
                      orphan_timeout_s=TIMEOUT_S)
    keeper = LeaseKeeper(proc_dir / "mec.lease", period_s=0.5)
    orch = Orchestrator(cfg)
    try:
        orch.start(wait=True)
        orch.start_vehicles()
        until(lambda: "running" in orch.tail("vehicles_0"), 60, "the vehicle host")
        time.sleep(2 * TIMEOUT_S)  # kept, the window under test: the MEC is alive, so its children are too
        assert all(p.poll() is None for _, p, _ in orch.children), [orch.tail(n) for n, _, _ in orch.children]
        keeper.stop()  # the MEC dies (kill -9 stops its lease thread with it)
        t_dead = time.monotonic()
        deadline = t_dead + TIMEOUT_S + 20.0
        while time.monotonic() < deadline and any(p.poll() is None for _, p, _ in orch.children):
            time.sleep(0.1)
        waited = time.monotonic() - t_dead
        codes = {n: p.poll() for n, p, _ in orch.children}
        print(f"children stopped {waited:.1f} s after the last renewal (time-out {TIMEOUT_S:g} s): {codes}")
        assert codes == {"link_emulator": 0, "vehicles_0": 0}
        assert TIMEOUT_S - 1.0 <= waited <= TIMEOUT_S + 10.0
        assert "orphan time-out" in orch.tail("link_emulator") and "orphan time-out" in orch.tail("vehicles_0")
    finally:
        keeper.stop()
        orch.stop()
