"""At PER 0 and no latency the networked stack and the batch engine agree statistically.

Both run the same functions (brain.step, twin, planner, modes); only the transport differs.
A handful of networked dt1 runs (real processes) is compared with 40 batch runs of the same
mission: mean iterations and mean moves must lie within 3 standard errors.
"""

from __future__ import annotations

import numpy as np

from gcs_mec.batch.engine import run_batch
from missions import load_mission
from sitl_helpers import run_swarm, write_easy_mission

SEEDS = (11, 12, 13, 14)
N = 10


def test_networked_dt1_matches_batch(tmp_path):
    mission_path = write_easy_mission(tmp_path / "mission")
    net_it, net_moves = [], []
    for seed in SEEDS:
        p, s = run_swarm(tmp_path / f"s{seed}", "--swarm", str(N), "--mode", "dt1", "--mission", str(mission_path),
                         "--seed", str(seed), "--speedup", "10", "--per", "0", "--no-latency", "--no-rerun")
        assert p.returncode == 0, p.stderr[-1500:]
        assert s["ul_tx"] == s["ul_ok"] and s["dl_tx"] == s["dl_ok"] and s["dropped"] == 0  # PER 0
        net_it.append(s["iterations"])
        net_moves.append(s["moves"])
    rows = run_batch(load_mission(mission_path), "dt1", N, 0, range(40), seed=100)
    b_it = np.array([r["iterations"] for r in rows], float)
    b_mv = np.array([r["moves"] for r in rows], float)
    for name, net, ref in (("iterations", np.array(net_it, float), b_it), ("moves", np.array(net_moves, float), b_mv)):
        se = ref.std(ddof=1) * np.sqrt(1.0 / len(ref) + 1.0 / len(net))
        assert abs(net.mean() - ref.mean()) <= 3.0 * se, (name, net.tolist(), ref.mean(), se)
