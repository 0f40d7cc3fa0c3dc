"""Profiles: every departure is one schema switch; apply_profile sets exactly those."""

import pytest

from missions import MissionError, builtin_mission, load_mission
from missions.profiles import DEPARTURES, PROFILES, apply_profile, profile_of, with_overrides


@pytest.fixture(scope="module")
def plant():
    return load_mission(builtin_mission("paper_plant"))


def test_profiles_set_every_switch(plant):
    assert profile_of(plant) == "ours"  # the shipped plant holds our choices
    paper = apply_profile(plant, "paper")
    assert profile_of(paper) == "paper"
    assert paper.config.pso.random_walk == "independent" and paper.config.pso.assist_after_traps == 1
    assert paper.config.twin.dt2_retry == "ul" and paper.config.twin.dt2_hover == "every_failure"
    assert paper.config.pso.r_low == -1.0 and paper.config.planner.roadmap == "incremental"
    assert apply_profile(plant, None) is plant
    # the profiles differ in every switch and only there
    assert all(d.paper != d.ours for d in DEPARTURES)
    same = {k: v for k, v in paper.config.model_dump().items() if k not in ("pso", "twin", "planner")}
    assert same == {k: v for k, v in plant.config.model_dump().items() if k not in ("pso", "twin", "planner")}
    assert set(PROFILES["paper"]) == set(PROFILES["ours"]) == {d.key for d in DEPARTURES}


def test_bad_profile_and_override_are_one_line_errors(plant):
    with pytest.raises(MissionError, match="unknown profile 'papr'"):
        apply_profile(plant, "papr")
    with pytest.raises(MissionError, match="convergence.max_iter: override: unknown key"):
        with_overrides(plant, {"convergence.max_iter": 3})
    with pytest.raises(MissionError, match="pso.random_walk"):
        with_overrides(plant, {"pso.random_walk": "levy"})
    assert with_overrides(plant, {"convergence.max_iterations": 2000}).config.convergence.max_iterations == 2000
