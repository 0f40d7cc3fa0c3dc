"""Vehicle loss in a real ``python -m gcs_mec --swarm`` run (docs/faults.md, "A vehicle dies").

Five vehicles, one per host process. At a round drawn from the test's seed (printed), two hosts
are ``kill -9``-ed. The MEC must mark exactly those two lost after its heartbeat time-out, log it,
and keep running. One of them is then restarted with the same sysid (same command line and
environment) and must rejoin and be guided again (SWARM_GBEST to it in the MEC's tlog after the
rejoin). The test then stops the run (SIGTERM): it ends as soon as all that has happened instead
of flying on to --max-iterations. summary.json says how many were lost and when; the share is
judged over the live ones.
"""

from __future__ import annotations

import json
import os
import pty
import signal
import subprocess
from pathlib import Path

import numpy as np
import psutil
import pytest

from sitl_helpers import StatusReader, stop_tree, swarm_cmd, until as _until, write_easy_mission
from uav_firmware_sim.dialect import dialect_name

SEED = 20240611
N = 5


def _hosts(mec_pid: int) -> dict[int, psutil.Process]:
    """Vehicle host processes of the run by their (single) sysid."""
    out = {}
    for p in psutil.Process(mec_pid).children(recursive=True):
        try:
            cmd = p.cmdline()
        except psutil.Error:
            continue
        if "uav_firmware_sim" in cmd and "--sysid-base" in cmd:
            out[int(cmd[cmd.index("--sysid-base") + 1])] = p
    return out


def _gbest_rounds(tlog: Path) -> list[int]:
    from pymavlink import mavutil

    if not tlog.exists():
        return []
    conn = mavutil.mavlink_connection(str(tlog), dialect=dialect_name())
    rounds = []
    while (msg := conn.recv_match(type="SWARM_GBEST")) is not None:
        rounds.append(int(msg.round))
    conn.close()
    return rounds


@pytest.mark.slow
def test_killed_vehicles_marked_lost_run_goes_on_restarted_one_rejoins(tmp_path):
    rng = np.random.default_rng(SEED)
    kill_round = int(rng.integers(6, 12))
    victims = sorted(int(s) for s in rng.choice(np.arange(1, N + 1), size=2, replace=False))
    print(f"seed {SEED}: kill -9 the hosts of vehicles {victims} at round {kill_round}")
    mission = write_easy_mission(tmp_path / "mission")
    log_dir = tmp_path / "logs"
    master, slave = pty.openpty()
    proc = subprocess.Popen(swarm_cmd("--swarm", str(N), "--vehicles-per-host", "1", "--mode", "dt1", "--mission",
                                      str(mission), "--seed", "11", "--speedup", "5", "--max-iterations", "130",  # seed 11: a long run
                                      "--no-rerun", "--log-dir", str(log_dir), "--json", str(tmp_path / "s.json")),
                            stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL, text=True)
    os.close(slave)
    status = StatusReader(master)
    restarted = None
    try:
        _until(lambda: status.round >= kill_round, 90, f"round {kill_round}")
        hosts = _hosts(proc.pid)
        assert sorted(hosts) == list(range(1, N + 1))
        argv, env = hosts[victims[0]].cmdline(), hosts[victims[0]].environ()
        for s in victims:
            os.kill(hosts[s].pid, signal.SIGKILL)
        killed_at = status.round
        print(f"killed {victims} at round {killed_at}")
        run_dir = _until(lambda: next(iter(log_dir.glob("*/mec.log")), None), 10, "mec.log").parent
        mec_log = run_dir / "mec.log"
        _until(lambda: all(f"vehicle {s} timed_out" in mec_log.read_text() for s in victims), 30, "both marked lost")
        lost_round = status.round
        before = max(_gbest_rounds(run_dir / "tlog" / f"{victims[0]}.tlog") or [-1])
        restarted = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     stdin=subprocess.DEVNULL)
        _until(lambda: f"vehicle {victims[0]} rejoined" in mec_log.read_text(), 40, "the restarted vehicle's rejoin")
        rejoin_round = status.round
        print(f"lost at round {lost_round}, vehicle {victims[0]} rejoined at round {rejoin_round}")
        # guided again: a SWARM_GBEST to it in the MEC's (live) tlog after the rejoin; then the run has shown
        # everything and is stopped (SIGTERM) instead of flying on to --max-iterations
        _until(lambda: [r for r in _gbest_rounds(run_dir / "tlog" / f"{victims[0]}.tlog") if r > max(before, rejoin_round)],
               40, "a SWARM_GBEST to the rejoined vehicle")
        stop_round = status.round
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            stop_tree(proc)
        if restarted is not None and restarted.poll() is None:
            restarted.kill()
            restarted.wait(timeout=10)
        status.thread.join(timeout=5)
        os.close(master)
    assert proc.returncode in (0, 130), status.text[-2000:]  # 130: stopped by the test (0: it finished first)
    s = json.loads((tmp_path / "s.json").read_text())
    loss = s["vehicle_loss"]
    assert s["status"] == ("interrupted" if proc.returncode else "completed") and "Traceback" not in status.text
    assert s["iterations"] >= stop_round - 1  # the MEC kept running rounds with two vehicles lost
    assert loss["lost"] == 2 and sorted(e["sysid"] for e in loss["timed_out"]) == victims  # never a live one
    assert all(killed_at <= e["round"] <= lost_round + 1 for e in loss["timed_out"])
    assert [e["sysid"] for e in loss["rejoined"]] == [victims[0]]
    assert loss["lost_at_end"] == [victims[1]] and loss["judged_over"] == N - 1
    assert s["vehicles"][str(victims[0])]["joins"] == 2 and not s["vehicles"][str(victims[1])]["alive"]
    after = [r for r in _gbest_rounds(Path(s["tlogs"][0]).parent / f"{victims[0]}.tlog") if r > max(before, lost_round)]
    assert after, "the rejoined vehicle was never guided again"
    rounds = [json.loads(line) for line in (Path(s["tlogs"][0]).parents[1] / "rounds.jsonl").read_text().splitlines()]
    assert rounds[-1]["lost"] == 1 and s["iterations"] > rejoin_round
    print(f"lost {loss['lost']}, rejoined {len(loss['rejoined'])}, converged {s['converged']} in {s['iterations']} "
          f"iterations, share {s['conv_fraction']:.2f} over {loss['judged_over']}")
