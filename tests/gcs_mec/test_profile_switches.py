"""The dt2 retry switch and profile-keyed determinism (the roadmap switch: test_planner.py)."""

import numpy as np

from gcs_mec.batch.engine import run_batch
from gcs_mec.batch.modes import MODES, attempts_per_exchange, mec_round
from gcs_mec.twin import init_twin
from missions import load_mission
from missions.profiles import apply_profile, with_overrides
from tests.mission_helpers import write_easy_mission
from uav_firmware_sim.brain import init_agents


def test_paper_dt2_rule_sends_one_downlink_per_successful_upload():
    r, n = 200, 12
    rng = np.random.default_rng(0)
    a = init_agents(rng.integers(0, 10, size=(r, n, 2)))
    a = a.__class__(**{**a.__dict__, "d": rng.uniform(1, 50, (r, n))})
    per = np.full((10, 10), 0.6)
    m = MODES["dt2"]
    att = attempts_per_exchange(m, n, "n-2")
    twin = init_twin((r,), n)
    _, ours = mec_round(m, twin, a, per, per, np.random.default_rng(1), 0, 0, att)
    _, paper = mec_round(m, twin, a, per, per, np.random.default_rng(1), 0, 0, att, dl_attempts=1)
    assert np.array_equal(paper.ul_tx, ours.ul_tx)  # uploads retry in both rules
    assert np.array_equal(paper.dl_tx, paper.ul_ok)  # paper: one DL attempt per agent heard, no retries
    assert (ours.dl_tx > ours.ul_ok).all()  # ours: the downlink retries too
    assert paper.dl_ok.sum() < ours.dl_ok.sum()
    from uav_firmware_sim.brain.modes import downlink_attempts

    assert downlink_attempts(m, n, "n-2", "ul") == 1 and downlink_attempts(m, n, "n-2", "ul_dl") == att == n - 1


def test_rows_depend_only_on_profile_seed_and_config(tmp_path):
    base = with_overrides(load_mission(write_easy_mission(tmp_path)), {"convergence.max_iterations": 40,
                                                                     "planner.roadmap_vertices": 200})
    rows = {}
    for prof in ("paper", "ours"):
        m = apply_profile(base, prof)
        a = run_batch(m, "dt2", 6, 0, range(3), seed=5)
        b = run_batch(apply_profile(base, prof), "dt2", 6, 0, range(3), seed=5)
        strip = lambda rs: [{k: v for k, v in r.items() if k != "wall_s"} for r in rs]  # noqa: E731
        assert strip(a) == strip(b)
        rows[prof] = strip(a)
    assert rows["paper"] != rows["ours"]
