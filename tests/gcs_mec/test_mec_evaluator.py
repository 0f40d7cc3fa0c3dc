"""The MEC evaluator's move counting: p2p (no uploads) counts true-cell changes every round,
lockstep counts the agents' own SW_DONE reports."""

from __future__ import annotations

from gcs_mec.mec.evaluator import Evaluator
from gcs_mec.mec.messages import RoundDone
from missions import load_mission
from mission_helpers import write_easy_mission


def _truth(cells):
    return {s: {"x_m": x + 0.5, "y_m": y + 0.5} for s, (x, y) in cells.items()}


def test_p2p_moves_are_counted_from_truth_every_round(tmp_path):
    ev = Evaluator(load_mission(write_easy_mission(tmp_path)), (1, 2), radius_m=2.0, use_reports=False)
    ev.score(0, {}, _truth({1: (5, 5), 2: (9, 9)}), {})
    ev.score(1, {}, _truth({1: (6, 5), 2: (9, 9)}), {})
    sc = ev.score(2, {}, _truth({1: (7, 6), 2: (9, 10)}), {})
    assert sc.moves == 3 and sc.scored_round == 2


def test_lockstep_scores_the_reported_decisions(tmp_path):
    mission = load_mission(write_easy_mission(tmp_path))
    ev = Evaluator(mission, (1, 2), radius_m=mission.config.convergence.radius_m, use_reports=True)
    lx, ly = mission.config.leak.position_m
    dones = {1: RoundDone(1, 4, lx, ly, True), 2: RoundDone(2, 4, 0.5, 0.5, False)}
    sc = ev.score_decisions(4, dones, {}, {})
    assert (sc.share, sc.moves, sc.scored_round) == (0.5, 1, 4)
