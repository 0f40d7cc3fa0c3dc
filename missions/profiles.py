"""Named rule profiles: ``paper`` (every rule as the paper writes it) and ``ours``.

Each departure from the paper is one mission-schema switch; a profile is a set of values for
those switches (dotted keys into :class:`missions.schema.MissionConfig`). Any CLI applies one
with :func:`apply_profile`; results then depend only on profile, seed and configuration.
The departure table with the paper's words and our reasons is docs/study.md ("Profiles").
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from pydantic import ValidationError

from .errors import MissionError
from .loader import Mission
from .schema import MissionConfig


@dataclass(frozen=True)
class Departure:
    """One switch: its key, the paper's value and ours."""

    key: str
    paper: Any
    ours: Any


DEPARTURES: tuple[Departure, ...] = (
    Departure("pso.random_walk", "independent", "correlated"),
    Departure("pso.assist_after_traps", 1, 2),
    Departure("twin.dt2_retry", "ul", "ul_dl"),
    Departure("twin.dt2_hover", "every_failure", "not_twice"),
    Departure("pso.r_low", -1.0, 0.0),
    Departure("planner.roadmap", "incremental", "global"),
)
PROFILES: dict[str, dict[str, Any]] = {
    "paper": {d.key: d.paper for d in DEPARTURES},
    "ours": {d.key: d.ours for d in DEPARTURES},
}


def with_overrides(mission: Mission, overrides: Mapping[str, Any], what: str = "override") -> Mission:
    """A copy of ``mission`` with dotted keys (``"convergence.max_iterations"``) replaced and the
    whole configuration validated again. A bad key or value is a one-line :class:`MissionError`."""
    data = mission.config.model_dump()
    for key, value in overrides.items():
        node = data
        *tables, leaf = key.split(".")
        for t in tables:
            if not isinstance(node.get(t), dict):
                raise MissionError(mission.path, key, f"{what}: no table [{t}]")
            node = node[t]
        if leaf not in node:
            raise MissionError(mission.path, key, f"{what}: unknown key")
        node[leaf] = value
    try:
        cfg = MissionConfig.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise MissionError(mission.path, ".".join(map(str, err["loc"])), f"{what}: {err['msg']}") from None
    return Mission(mission.path, cfg, mission.grid)


def apply_profile(mission: Mission, profile: str | None) -> Mission:
    """``mission`` with the switches of ``profile`` ("paper" or "ours"); None keeps the file's values."""
    if profile is None:
        return mission
    if profile not in PROFILES:
        raise MissionError(mission.path, "profile", f"unknown profile {profile!r} (choose from {', '.join(PROFILES)})")
    return with_overrides(mission, PROFILES[profile], what=f"profile {profile}")


def profile_of(mission: Mission) -> str | None:
    """The profile whose switch values ``mission`` has, or None for a mix."""
    for name, values in PROFILES.items():
        if all(_get(mission.config, k) == v for k, v in values.items()):
            return name
    return None


def _get(cfg, key: str):
    for part in key.split("."):
        cfg = getattr(cfg, part)
    return cfg
