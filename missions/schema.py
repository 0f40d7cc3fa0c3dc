"""Mission file schema: typed, frozen, unit-named configuration objects.

One schema for every package. Unknown keys are errors (``extra="forbid"``); every
physical value carries its unit in its name. The TOML layout mirrors these classes
one table per class (see docs/missions.md, "Mission format").
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, FiniteFloat, PositiveFloat, PositiveInt, model_validator

Vec2 = tuple[FiniteFloat, FiniteFloat]


class _Frozen(BaseModel):
    """Base of every table: unknown keys, NaN and +-inf are errors in every float field."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=False, allow_inf_nan=False)


class MissionMeta(_Frozen):
    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$", description="identifier used in file names")
    description: str = ""


class MapRef(_Frozen):
    """Occupancy map stored the ROS map_server way (YAML beside a PGM/PNG)."""

    yaml: str = Field(description="path of the map_server YAML, relative to the mission file")
    extent_m: tuple[PositiveFloat, PositiveFloat] = Field(
        description="declared map width and height in metres; must match image size x resolution"
    )


class GeodeticOrigin(_Frozen):
    """WGS-84 position of the local frame's origin (map origin, x east, y north, z up)."""

    lat_deg: float = Field(ge=-90.0, le=90.0)
    lon_deg: float = Field(ge=-180.0, le=180.0)
    alt_m: float = Field(description="ellipsoid height of the origin in metres")


class Leak(_Frozen):
    position_m: Vec2 = Field(description="leak source X in local metres (x east, y north)")


class BaseStation(_Frozen):
    position_m: Vec2
    antenna_height_m: PositiveFloat


class Spawn(_Frozen):
    """Agents spawn on uniformly drawn free cells inside this axis-aligned box."""

    min_m: Vec2
    max_m: Vec2

    @model_validator(mode="after")
    def _ordered(self) -> "Spawn":
        if self.max_m[0] <= self.min_m[0] or self.max_m[1] <= self.min_m[1]:
            raise ValueError("max_m must be greater than min_m on both axes")
        return self


class Motion(_Frozen):
    v_max_m_per_iter: PositiveFloat = 5.0
    iteration_s: PositiveFloat = Field(1.0, description="sim time of one PSO iteration in seconds")
    altitude_m: PositiveFloat = Field(10.0, description="flight altitude above ground (UT height)")


class Sensor(_Frozen):
    distance_noise_m: float = Field(1.0, ge=0.0, description="bound b of the uniform noise U[-b, b]")
    obstacle_range_m: PositiveFloat = 5.0


class Pso(_Frozen):
    """PSO update (paper eq. for v). Defaults: Clerc & Kennedy (2002) constriction values
    w = 0.7298, c1 = c2 = 1.49618; r1, r2 ~ U[r_low, r_high] per axis ([-1, 1] as the paper states)."""

    w: float = Field(0.7298, ge=0.0)
    c1: float = Field(1.49618, ge=0.0)
    c2: float = Field(1.49618, ge=0.0)
    perturbation_m: float = Field(1.0, ge=0.0, description="bound of the perturbation xi ~ U[-b, b]^2")
    r_low: float = -1.0
    r_high: float = 1.0
    explore_iterations: int = Field(
        20, ge=0, description="random-walk iterations of an agent that reached the gbest region without locating the leak"
    )
    assist_after_traps: PositiveInt = Field(
        2, description="consecutive Traps before a DT assistance request (the paper: 1, at once; docs/study.md)"
    )
    random_walk: Literal["correlated", "independent"] = Field(
        "correlated",
        description="'independent': each step a fresh uniform sample in the v_max disc (the paper); "
        "'correlated': keep the heading while the full step stays valid (docs/study.md)",
    )

    @model_validator(mode="after")
    def _range(self) -> "Pso":
        if self.r_high <= self.r_low:
            raise ValueError("r_high must be greater than r_low")
        return self


class Convergence(_Frozen):
    """An agent is converged when its true position is within radius_m of the leak X; a run
    converges when the converged share reaches threshold within max_iterations."""

    radius_m: PositiveFloat = 10.0
    threshold: float = Field(0.9, gt=0.0, le=1.0)
    max_iterations: PositiveInt = 500
    gbest_region_m: float = Field(
        5.0, ge=0.0, description="an agent this close to gbest that has not located the leak random-walks"
    )


class Twin(_Frozen):
    sync_delay_iter: int = Field(0, ge=0, description="tau_i: DT sync delay in iterations")
    retries_dt2: Literal["n-2"] | int = "n-2"
    dt2_retry: Literal["ul_dl", "ul"] = Field(
        "ul_dl", description="'ul': dt2/rw2 retry only the upload, one downlink attempt (the paper); 'ul_dl': both"
    )
    dt2_hover: Literal["not_twice", "every_failure"] = Field(
        "not_twice", description="dt2/rw2 hover after a failed exchange: in every such round (the paper) or never twice running"
    )


class Planner(_Frozen):
    """MEC detour planner: one global OMPL PRM roadmap per map, or the paper's incremental
    visibility roadmap grown per query from its start and goal (docs/study.md)."""

    roadmap: Literal["global", "incremental"] = "global"
    incremental_batch: PositiveInt = Field(16, description="samples added per growth step of the incremental roadmap")
    incremental_max_samples: PositiveInt = Field(96, description="sample cap of one incremental query")
    incremental_radius_m: PositiveFloat = Field(40.0, description="longest edge tried between incremental samples")
    simplify: bool = True
    max_detour_waypoints: PositiveInt = 32
    roadmap_vertices: PositiveInt = Field(1500, description="PRM milestones (deterministic roadmap size)")
    roadmap_neighbours: PositiveInt = Field(20, description="PRM k-nearest connection strategy (OMPL default 10)")
    connect_k: PositiveInt = Field(12, description="roadmap vertices tried when connecting start / goal")
    seed: int = Field(0, description="seed of the roadmap sampler")


class LinkBudget(_Frozen):
    """Radio link between UAVs and the BS (docs/radio.md): 3GPP TR 38.901 path loss,
    obstacle-map LOS, correlated log-normal shadowing, uncoded-modulation PER."""

    scenario: Literal["InF-SL", "InF-DL", "InF-SH", "InF-DH", "InF-HH", "UMi-StreetCanyon", "UMa", "RMa"] = "InF-DH"
    obstacle_aware_los: bool = Field(True, description="LOS from the obstacle map; false = all LOS (paper's ns-3 map)")
    carrier_hz: PositiveFloat = 3.5e9
    bs_tx_power_dbm: float = 20.0
    ue_tx_power_dbm: float = 16.0
    bs_antenna_gain_dbi: float = 0.0
    ue_antenna_gain_dbi: float = 0.0
    bs_noise_figure_db: float = Field(5.0, ge=0.0)
    ue_noise_figure_db: float = Field(9.0, ge=0.0)
    bandwidth_hz: PositiveFloat = 20e6
    packet_bytes: PositiveInt = 64
    modulation: Literal["bpsk", "qpsk", "16qam"] = "qpsk"
    shadowing: bool = True
    shadowing_corr_m: PositiveFloat = Field(10.0, description="SF correlation distance (38.901 Table 7.5-6: 10 m InF)")
    shadowing_seed: int = 1


class LatencyDirection(_Frozen):
    fixed_s: float = Field(0.005, ge=0.0)
    jitter_s: float = Field(0.002, ge=0.0, description="uniform jitter U[0, jitter_s] added per packet")


class Latency(_Frozen):
    uplink: LatencyDirection = LatencyDirection()
    downlink: LatencyDirection = LatencyDirection()
    reorder: bool = False


class MissionConfig(_Frozen):
    mission: MissionMeta
    map: MapRef
    geodetic_origin: GeodeticOrigin
    leak: Leak
    base_station: BaseStation
    spawn: Spawn
    motion: Motion = Motion()
    sensor: Sensor = Sensor()
    pso: Pso = Pso()
    convergence: Convergence = Convergence()
    twin: Twin = Twin()
    planner: Planner = Planner()
    link: LinkBudget = LinkBudget()
    latency: Latency = Latency()
