"""Vehicle parameters (PARAM_* protocol): the swarm brain's coefficients from the mission.

All parameters are MAV_PARAM_TYPE_REAL32. The onboard brain reads them through
``vehicle.params[name]`` so that a ground station's PARAM_SET takes effect.
"""

from __future__ import annotations

import logging
import math

log = logging.getLogger(__name__)

READ_ONLY = frozenset({"SYSID_THISMAV"})


def mission_params(config, sysid: int) -> dict[str, float]:
    """Initial parameter table from a :class:`missions.MissionConfig`."""
    p, m, c, s = config.pso, config.motion, config.convergence, config.sensor
    return {
        "SYSID_THISMAV": float(sysid),
        "PSO_W": p.w,
        "PSO_C1": p.c1,
        "PSO_C2": p.c2,
        "PSO_XI_M": p.perturbation_m,
        "PSO_R_LOW": p.r_low,
        "PSO_R_HIGH": p.r_high,
        "VMAX_M": m.v_max_m_per_iter,
        "ITER_S": m.iteration_s,
        "MIS_TAKEOFF_ALT": m.altitude_m,
        "CONV_RADIUS_M": c.radius_m,
        "CONV_THRESH": c.threshold,
        "CONV_MAX_ITER": float(c.max_iterations),
        "SENS_NOISE_M": s.distance_noise_m,
        "OBST_RANGE_M": s.obstacle_range_m,
        "MPC_Z_VEL_MAX": 3.0,
        "NAV_ACC_RAD": 0.5,
    }


class ParamStore:
    """Ordered name -> float table with MAVLink-style index access."""

    def __init__(self, values: dict[str, float]) -> None:
        for name in values:
            if len(name) > 16:
                raise ValueError(f"param name longer than 16 chars: {name}")
        self._values = {k: float(v) for k, v in values.items()}
        self._names = list(self._values)

    def __len__(self) -> int:
        return len(self._names)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __contains__(self, name: str) -> bool:
        return name in self._values

    def get(self, name: str, default: float | None = None) -> float | None:
        return self._values.get(name, default)

    def names(self) -> list[str]:
        return list(self._names)

    def index(self, name: str) -> int:
        return self._names.index(name)

    def by_index(self, i: int) -> str | None:
        return self._names[i] if 0 <= i < len(self._names) else None

    def set(self, name: str, value: float) -> bool:
        """Set a parameter; False (value unchanged) if unknown, read-only or not finite."""
        if name not in self._values or name in READ_ONLY or not math.isfinite(value):
            log.info("PARAM_SET %s=%r rejected", name, value)
            return False
        self._values[name] = float(value)
        return True
