"""Pure statistics over a runs table: medians/IQR per mode x size, rates (claims: claims.py).

"Moves to 90 %" and the traffic of Figs. 4-5 use converged runs only (the paper reports
them "when agent convergence reaches 90 %"); convergence rates use all runs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .runs import Columns, as_columns

MODES = ("dt1", "dt2", "p2p", "rw1", "rw2")
HOLDS, PARTLY, FAILS, NO_DATA = "holds", "partly", "does not hold", "no data"
SUMMARY_METRICS = ("iterations", "moves", "ul_tx", "dl_tx", "estimate_error_m")


def _cols(runs: Any) -> Columns:
    return runs if isinstance(runs, dict) and "mode" in runs and isinstance(runs["mode"], np.ndarray) else as_columns(runs)


def values(runs: Any, mode: str, n: int, column: str, tau: int = 0, converged_only: bool = False) -> np.ndarray:
    """The column's values for one (mode, size, tau) cell, NaNs dropped."""
    c = _cols(runs)
    m = (c["mode"] == mode) & (c["n_agents"] == n) & (c["tau"] == tau)
    if converged_only:
        m &= c["converged"]
    v = c[column][m].astype(float)
    return v[~np.isnan(v)]


def sizes(runs: Any, modes: tuple[str, ...] | list[str] = MODES, tau: int | None = 0) -> list[int]:
    """Swarm sizes present for any of ``modes`` (at ``tau``; any tau when None)."""
    c = _cols(runs)
    m = np.isin(c["mode"], list(modes))
    if tau is not None:
        m &= c["tau"] == tau
    return sorted({int(x) for x in c["n_agents"][m]})

def taus(runs: Any, mode: str = "dt1") -> list[int]:
    c = _cols(runs)
    return sorted({int(x) for x in c["tau"][c["mode"] == mode]})


def modes_present(runs: Any) -> list[str]:
    c = _cols(runs)
    have = set(c["mode"].tolist())
    return [m for m in MODES if m in have] + sorted(have - set(MODES))


def conv_rate(runs: Any, mode: str, n: int, tau: int = 0) -> float:
    """Share of runs that reached 90 % convergence (NaN when there are no runs)."""
    c = _cols(runs)
    m = (c["mode"] == mode) & (c["n_agents"] == n) & (c["tau"] == tau)
    return float(c["converged"][m].mean()) if m.any() else float("nan")


def median_iqr(x: np.ndarray) -> tuple[float, float, float]:
    """(median, 25th, 75th percentile); NaNs when empty."""
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return (float("nan"),) * 3
    q1, med, q3 = np.percentile(x, [25, 50, 75])
    return float(med), float(q1), float(q3)


def median_of(runs: Any, mode: str, n: int, column: str, tau: int = 0, converged_only: bool = True) -> float:
    return median_iqr(values(runs, mode, n, column, tau, converged_only))[0]


def summary_rows(runs: Any) -> list[dict]:
    """One row per (mode, size, tau): run count, conv rate, median/IQR of each metric.

    Metrics are over converged runs (the figures' convention), except ``iterations_all``.
    """
    c = _cols(runs)
    keys = sorted({(str(m), int(n), int(t)) for m, n, t in zip(c["mode"], c["n_agents"], c["tau"])},
                  key=lambda k: (MODES.index(k[0]) if k[0] in MODES else 99, k[0], k[2], k[1]))
    out = []
    for mode, n, tau in keys:
        row = {"mode": mode, "n_agents": n, "tau": tau,
               "runs": int(((c["mode"] == mode) & (c["n_agents"] == n) & (c["tau"] == tau)).sum()),
               "conv_rate": conv_rate(c, mode, n, tau)}
        for metric in SUMMARY_METRICS:
            row[metric] = median_iqr(values(c, mode, n, metric, tau, converged_only=True))
        out.append(row)
    return out


def tau_changes(c: Columns) -> dict[tuple[int, int], float]:
    """Median dt1 moves change in % vs tau=0, keyed by (n, tau) for tau > 0."""
    out = {}
    for n in sizes(c, ("dt1",), tau=None):
        base = median_of(c, "dt1", n, "moves", tau=0)
        if not (np.isfinite(base) and base > 0):
            continue
        for t in taus(c):
            if t == 0:
                continue
            v = median_of(c, "dt1", n, "moves", tau=t)
            if np.isfinite(v):
                out[(n, t)] = 100.0 * (v - base) / base
    return out


