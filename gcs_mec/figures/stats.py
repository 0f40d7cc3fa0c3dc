"""Pure statistics over a runs table: medians/IQR per mode x size, rates, the paper's claims.

"Moves to 90 %" and the traffic of Figs. 4-5 use converged runs only (the paper reports
them "when agent convergence reaches 90 %"); convergence rates use all runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .runs import Columns, as_columns

MODES = ("dt1", "dt2", "p2p", "rw1", "rw2")
HOLDS, PARTLY, FAILS, NO_DATA = "holds", "partly", "does not hold", "no data"
FAR_BELOW = 0.5  # "far below": the DT median is at most half the P2P median
RW_REF_SIZE = 40
RW_RATIO_PAPER = 11.0
RW_RATIO_BAND = (RW_RATIO_PAPER / 2, RW_RATIO_PAPER * 2)  # "about 11x": within a factor 2
RW_CONV_MAX = 0.20
TAU_SMALL_PCT = 10.0  # "only a little": |median change| <= 10 % holds, <= 25 % partly
TAU_PARTLY_PCT = 25.0
_CENSOR_NOTE = "'<': P2P never converged at that size; its all-runs median (to max_iterations) is used, a lower bound"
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


def uplink_ratio(runs: Any, mode: str, n: int, ref: str = "dt1") -> float:
    """Median uplink of ``mode`` (all runs) / median uplink of converged ``ref`` runs (Fig. 6)."""
    num = median_iqr(values(runs, mode, n, "ul_tx"))[0]
    den = median_iqr(values(runs, ref, n, "ul_tx", converged_only=True))[0]
    return float(num / den) if den and np.isfinite(den) and den > 0 else float("nan")


@dataclass(frozen=True)
class Claim:
    """One statement of the paper beside what we measured."""

    key: str
    statement: str
    measured: str
    verdict: str


def _verdict(flags: list[bool]) -> str:
    if not flags:
        return NO_DATA
    if all(flags):
        return HOLDS
    return PARTLY if any(flags) else FAILS


def _ratios(c: Columns, num_mode: str, den_mode: str, column: str, ns: list[int],
            censor_den: bool = False) -> dict[int, tuple[float, bool]]:
    """Per size: (median num / median den, censored) over converged runs.

    With ``censor_den``, a size where ``den_mode`` never converged uses its median over all
    runs (they ran to max_iterations: a lower bound of its value at convergence), so the
    ratio is an upper bound (``censored`` True).
    """
    out = {}
    for n in ns:
        a, b = median_of(c, num_mode, n, column), median_of(c, den_mode, n, column)
        cens = False
        if censor_den and not np.isfinite(b) and values(c, den_mode, n, column).size:
            b, cens = median_iqr(values(c, den_mode, n, column))[0], True
        if np.isfinite(a) and np.isfinite(b) and b > 0:
            out[n] = (a / b, cens)
    return out


def _fmt_range(r: dict[int, tuple[float, bool] | float], unit: str = "x") -> str:
    if not r:
        return "no data"
    r = {k: (v if isinstance(v, tuple) else (v, False)) for k, v in r.items()}
    parts = []
    for cens in (False, True):
        sub = {k: v for k, (v, c) in r.items() if c == cens}
        if not sub:
            continue
        v = np.array(list(sub.values()))
        lo, hi = float(v.min()), float(v.max())
        pre = "<" if cens else ""
        span = f"{pre}{lo:.2f}{unit}" if np.isclose(lo, hi) else f"{pre}{lo:.2f}-{pre}{hi:.2f}{unit}"
        parts.append(f"{span} over n={','.join(str(k) for k in sub)}")
    return " and ".join(parts)


def _flags(r: dict[int, tuple[float, bool]], ok) -> list[bool]:
    return [bool(ok(v)) for v, _ in r.values()]


def claim_moves(c: Columns) -> Claim:
    ns = sizes(c, ("dt1", "dt2", "p2p"))
    parts, flags = [], []
    for dt in ("dt1", "dt2"):
        r = _ratios(c, dt, "p2p", "moves", ns, censor_den=True)
        flags += _flags(r, lambda v: v < 1)
        parts.append(f"{dt}/p2p median moves {_fmt_range(r)}")
    if any(cens for dt in ("dt1", "dt2") for _, cens in _ratios(c, dt, "p2p", "moves", ns, True).values()):
        parts.append(_CENSOR_NOTE)
    return Claim("moves", "DT needs fewer moves than P2P to reach 90 % convergence (Fig. 4)",
                 "; ".join(parts), _verdict(flags))


def claim_traffic(c: Columns) -> Claim:
    ns = sizes(c, ("dt1", "dt2", "p2p"))
    parts, strict, below, cens = [], [], [], False
    for dt in ("dt1", "dt2"):
        for col, name in (("ul_tx", "UL"), ("dl_tx", "DL")):
            r = _ratios(c, dt, "p2p", col, ns, censor_den=True)
            strict += _flags(r, lambda v: v <= FAR_BELOW)
            below += _flags(r, lambda v: v < 1)
            parts.append(f"{dt}/p2p {name} {_fmt_range(r)}")
            cens = cens or any(cz for _, cz in r.values())
    if cens:
        parts.append(_CENSOR_NOTE)
    verdict = _verdict(strict)
    if verdict == FAILS and any(below):
        verdict = PARTLY
    return Claim("traffic", f"DT uplink and downlink far below P2P (Fig. 5; 'far' = at most {FAR_BELOW:g}x)",
                 "; ".join(parts), verdict)


def claim_dl_below_ul(c: Columns) -> Claim:
    ns = sizes(c, ("dt1", "dt2"))
    parts, flags = [], []
    for dt in ("dt1", "dt2"):
        r = {}
        for n in ns:
            ul, dl = median_of(c, dt, n, "ul_tx"), median_of(c, dt, n, "dl_tx")
            if np.isfinite(ul) and np.isfinite(dl) and ul > 0:
                r[n] = (dl / ul, False)
        flags += _flags(r, lambda v: v < 1)
        parts.append(f"{dt} DL/UL {_fmt_range(r)}")
    return Claim("dl_below_ul", "In DT modes the downlink count is below the uplink count (Fig. 5)",
                 "; ".join(parts), _verdict(flags))


def claim_dt2_vs_dt1(c: Columns) -> Claim:
    ns = sizes(c, ("dt1", "dt2"))
    ul = _ratios(c, "dt2", "dt1", "ul_tx", ns)
    dl = _ratios(c, "dt2", "dt1", "dl_tx", ns)
    flags = _flags(ul, lambda v: v > 1) + _flags(dl, lambda v: v < 1)
    return Claim("dt2_vs_dt1", "DT2 uplink above DT1 uplink while DT2 downlink below DT1 downlink (Fig. 5)",
                 f"dt2/dt1 UL {_fmt_range(ul)}; dt2/dt1 DL {_fmt_range(dl)}", _verdict(flags))


def claim_random_walk(c: Columns, ref_size: int = RW_REF_SIZE) -> Claim:
    ns = sizes(c, ("rw1", "rw2", "dt1"))
    statement = (f"Random walk at {ref_size} agents uses about {RW_RATIO_PAPER:g}x DT1's uplink and converges "
                 f"in under {RW_CONV_MAX:.0%} of runs (Fig. 6; 'about' = {RW_RATIO_BAND[0]:g}-{RW_RATIO_BAND[1]:g}x)")
    rw_modes = [m for m in ("rw1", "rw2") if m in set(c["mode"].tolist())]
    if not ns or not rw_modes:
        return Claim("random_walk", statement, "no rw runs", NO_DATA)
    n = min(ns, key=lambda s: (abs(s - ref_size), s))
    parts, flags = [], []
    for m in rw_modes:
        ratio, rate = uplink_ratio(c, m, n), conv_rate(c, m, n)
        ok_ratio = bool(np.isfinite(ratio) and RW_RATIO_BAND[0] <= ratio <= RW_RATIO_BAND[1])
        ok_rate = bool(np.isfinite(rate) and rate < RW_CONV_MAX)
        flags += [ok_ratio, ok_rate]
        parts.append(f"{m}: {ratio:.1f}x dt1 UL, converged {rate:.0%}")
    where = f"n={n}" + ("" if n == ref_size else f" (nearest to {ref_size})")
    return Claim("random_walk", statement, f"{where}: " + "; ".join(parts), _verdict(flags))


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


def claim_delay(c: Columns) -> Claim:
    statement = (f"A DT sync delay tau up to 5 changes DT1's moves only a little (Fig. 7; 'a little' = "
                 f"abs. median change <= {TAU_SMALL_PCT:g} %, partly <= {TAU_PARTLY_PCT:g} %)")
    ch = tau_changes(c)
    if not ch:
        return Claim("delay", statement, "no dt1 runs with tau > 0", NO_DATA)
    (n_w, t_w), worst = max(ch.items(), key=lambda kv: abs(kv[1]))
    mean_abs = float(np.mean(np.abs(list(ch.values()))))
    measured = (f"median dt1 moves change vs tau=0: mean abs. change {mean_abs:.1f} %, "
                f"largest {worst:+.1f} % (n={n_w}, tau={t_w}); taus {','.join(map(str, sorted({t for _, t in ch})))}")
    a = abs(worst)
    verdict = HOLDS if a <= TAU_SMALL_PCT else PARTLY if a <= TAU_PARTLY_PCT else FAILS
    return Claim("delay", statement, measured, verdict)


def evaluate_claims(runs: Any) -> list[Claim]:
    """Every claim of the paper's numerical results, in the paper's order."""
    c = _cols(runs)
    return [claim_moves(c), claim_traffic(c), claim_dl_below_ul(c), claim_dt2_vs_dt1(c),
            claim_random_walk(c), claim_delay(c)]
