"""What ``run.rrd`` holds (``ENTITY_PATHS``), its default layout (:func:`blueprint`) and the
legend shown beside the map.

One place for the entity names: the recorder writes them, the blueprint shows them, the
report and the tests read them back, docs/review.md lists them.
"""

from __future__ import annotations

import rerun.blueprint as rrb

ENTITY_PATHS = {
    "world/map": "occupancy map, free space (static image, bottom layer)",
    "world/per": "uplink PER map (static RGBA image over free space; yellow low, red high PER)",
    "world/obstacles": "obstacles (static image, opaque, drawn over the PER layer)",
    "world/scale": "scale bar in metres (static)",
    "world/leak": "true leak source (static)",
    "world/base_station": "base station (static)",
    "world/vehicles": "vehicle positions (ground truth), labelled by sysid, per round; green = within the radius",
    "world/trails": "each vehicle's trail (line strips, last 200 rounds)",
    "world/gbest": "MEC gbest per round",
    "world/leak_estimate": "MEC multilateration estimate per round",
    "world/detours/<sysid>": "the detour a vehicle is flying; cleared when flown",
    "world/drops": "position of the vehicle at each dropped datagram (points, one row per drop)",
    "link/packets": "one text line per datagram through the emulator (dir, sysid, msg, ok/DROPPED, latency)",
    "plots/converged/share_pct": "share of vehicles within the convergence radius, % (per round)",
    "plots/leak_error/estimate_m": "distance of the leak estimate from the true leak, m (per round)",
    "plots/leak_error/gbest_m": "distance of the gbest cell from the true leak, m (per round)",
    "plots/delivery/ul_pct": "uplink SWARM_STATE delivered this round, % of sent",
    "plots/delivery/dl_pct": "downlink SWARM_GBEST delivered this round, % of sent",
    "plots/latency/ul_ms": "mean one-way latency of the uplink datagrams delivered this round, ms",
    "plots/latency/dl_ms": "mean one-way latency of the downlink datagrams delivered this round, ms",
    "counters/<name>": "cumulative totals: ul_tx, ul_ok, dl_tx, dl_ok, drops, detours, datagrams",
    "mec/events": "MEC events: joins, timeouts, assistance requests, upload outcomes",
    "legend": "what the colours mean (static markdown)",
}

# Series of the per-round plots: entity -> (name, RGB).
SERIES = {
    "plots/converged/share_pct": ("converged %", (30, 160, 60)),
    "plots/leak_error/estimate_m": ("estimate error (m)", (200, 0, 200)),
    "plots/leak_error/gbest_m": ("gbest error (m)", (255, 140, 0)),
    "plots/delivery/ul_pct": ("UL delivered %", (20, 90, 220)),
    "plots/delivery/dl_pct": ("DL delivered %", (220, 60, 20)),
    "plots/latency/ul_ms": ("UL latency (ms)", (20, 90, 220)),
    "plots/latency/dl_ms": ("DL latency (ms)", (220, 60, 20)),
}

COLORS = {
    "free": (238, 238, 238), "obstacle": (70, 70, 80), "leak": (230, 0, 0), "base_station": (0, 90, 255),
    "vehicle": (20, 20, 220), "vehicle_converged": (30, 180, 60), "trail": (90, 90, 210),
    "gbest": (255, 140, 0), "estimate": (200, 0, 200), "detour": (255, 0, 200), "drop": (200, 0, 0),
    "scale": (0, 0, 0),
}

DROPS_SHOWN_ROUNDS = 10  # the map shows the drops of the last rounds up to the time cursor

# Draw order of the map layers (higher is on top): free space < PER < obstacles < lines < points.
DRAW_ORDER = {"map": -30.0, "per": -20.0, "obstacles": -10.0, "drops": 5.0, "trails": 10.0, "detours": 15.0,
              "points": 30.0}


def legend_markdown(scale_m: float, iteration_s: float) -> str:
    """The legend beside the map (colours, scale, timelines)."""
    return f"""**Map** (metres, north up; the black bar is {scale_m:g} m).
Grey: obstacles, light: free space, yellow→red tint: uplink PER (red = most packets lost).
Red dot: **leak**; blue dot: **base station**; small blue / green dots: **vehicles**
(green = within the convergence radius; hover for the sysid), blue lines: **trails**;
orange: **gbest**; purple: **leak estimate**; magenta lines: **detours** being flown;
dark red dots: **dropped datagrams** of the last 10 rounds (where the vehicle was).

**Time**: timeline `round` (one round = {iteration_s:g} s of sim time); `sim_time` is the
same clock in sim seconds. Drag the time cursor, or press play from round 0.
"""


def blueprint(map_bounds_m: tuple[tuple[float, float], tuple[float, float]] | None = None) -> rrb.Blueprint:
    """Default layout: map + legend on the left; the per-round plots and the logs on the right.

    ``map_bounds_m`` = ((u_min, u_max), (v_min, v_max)) in map-screen metres: the map view opens
    framed on the whole map.
    """
    bounds = rrb.VisualBounds2D(x_range=map_bounds_m[0], y_range=map_bounds_m[1]) if map_bounds_m else None
    recent = [rrb.VisibleTimeRange(tl, start=rrb.TimeRangeBoundary.cursor_relative(**back),
                                   end=rrb.TimeRangeBoundary.cursor_relative())
              for tl, back in (("round", {"seq": -DROPS_SHOWN_ROUNDS}), ("sim_time", {"seconds": -float(DROPS_SHOWN_ROUNDS)}))]
    map_view = rrb.Spatial2DView(origin="/world", name="map (metres)", visual_bounds=bounds,
                                 overrides={"/world/drops": rrb.VisibleTimeRanges(recent)})
    plots = [
        rrb.TimeSeriesView(origin="/plots/converged", name="converged share (%)",
                           axis_y=rrb.ScalarAxis(range=(0.0, 100.0)), plot_legend=rrb.PlotLegend(visible=False)),
        rrb.TimeSeriesView(origin="/plots/leak_error", name="leak estimate error (m)",
                           plot_legend=rrb.PlotLegend(corner="RightTop")),
        rrb.TimeSeriesView(origin="/plots/delivery", name="UL / DL delivered per round (%)",
                           axis_y=rrb.ScalarAxis(range=(0.0, 105.0)), plot_legend=rrb.PlotLegend(corner="RightBottom")),
        rrb.TimeSeriesView(origin="/plots/latency", name="UL / DL mean latency per round (ms)",
                           plot_legend=rrb.PlotLegend(corner="RightTop")),
    ]
    logs = rrb.Tabs(
        rrb.TextLogView(origin="/link/packets", name="datagrams"),
        rrb.TextLogView(origin="/mec/events", name="MEC events"),
        rrb.TimeSeriesView(origin="/counters", name="totals"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(map_view, rrb.TextDocumentView(origin="/legend", name="legend"), row_shares=[5, 1]),
            rrb.Vertical(*plots, logs, row_shares=[1, 1, 1, 1, 1.4]),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(state="collapsed", timeline="round"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def nice_scale_m(width_m: float) -> float:
    """A round scale-bar length near a fifth of the map width (1, 2, 5 x 10^k metres)."""
    import math

    target = max(width_m / 5.0, 1e-3)
    base = 10.0 ** math.floor(math.log10(target))
    return max(m * base for m in (1.0, 2.0, 5.0) if m * base <= target)
