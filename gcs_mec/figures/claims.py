"""The paper's seven claims judged with the paper's statistics (pure: runs table in, results out).

Rules fixed here, before any run (constants below):
- a *mean* is over the runs that reached 90 % convergence (the paper reports its metrics "when
  agent convergence reaches 90 %"), with a bootstrap 95 % interval (``BOOT`` resamples, a seed
  derived from the cell), and the share of runs that reached 90 % is printed beside it; runs
  cut off by ``max_iterations`` are *censored* and counted. A cell where no run reached 90 %
  uses all runs: a lower bound (printed with ">=").
- two columns of one setting (DL / UL) share their resamples (a paired ratio);
- a comparison "A below B" holds at a size when the bootstrap interval of mean(A) / mean(B)
  lies below the threshold; a claim holds when it holds at every size, partly at >= half.
- Fig. 6's ratio: rw uplink (all runs, a lower bound when censored) / dt1 uplink to 90 %.
- "convergence rate" both ways: share of runs that reached 90 %, share of agents converged at
  the end (``conv_fraction``); the random-walk verdict uses the agents' share (the paper's
  "less than 20 % convergence rate" of a walk that rarely reaches 90 %).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .stats import FAILS, HOLDS, NO_DATA, PARTLY, _cols, sizes, taus, values

BOOT = 2000
FAR_BELOW = 0.5  # "far below" / "significantly lower": mean ratio at most 0.5
RW_REF_SIZE = 40
RW_RATIO_BAND = (5.5, 22.0)  # "approximately 11 times": within a factor 2
RW_CONV_MAX = 0.20
TAU_MEAN_ABS_PCT = 10.0  # "relatively stable": mean |change| <= 10 % ...
TAU_CELL_PCT = 25.0  # ... and no (n, tau) whose interval lies wholly beyond +-25 %
SLOPE_DT = (0.5, 1.5)  # O(n): log-log slope of transmissions per round vs n
SLOPE_P2P = (1.5, 2.5)  # O(n^2)
PARTLY_SHARE = 0.5


@dataclass(frozen=True)
class Cell:
    """A mean with its bootstrap 95 % interval and how it was obtained."""

    mean: float
    lo: float
    hi: float
    used: int  # runs averaged
    runs: int  # all runs of the setting
    reached: float  # share of runs that reached 90 %
    censored: int  # runs cut off by max_iterations
    bound: bool = False  # no run reached 90 %: mean over all runs, a lower bound
    boot: np.ndarray = field(default=None, repr=False, compare=False)

    def fmt(self, digits: int = 3) -> str:
        if not np.isfinite(self.mean):
            return "no runs"
        ge = ">=" if self.bound else ""
        cens = f", {self.censored} censored" if self.censored else ""
        return f"{ge}{_g(self.mean, digits)} [{_g(self.lo, digits)}, {_g(self.hi, digits)}] (reached {self.reached:.0%}{cens})"


@dataclass(frozen=True)
class ClaimResult:
    key: str
    words: str  # the paper's words
    statistic: str  # the paper's statistic, and ours
    measured: str
    verdict: str
    details: tuple[str, ...] = ()  # markdown lines (per-size tables)


def _g(v: float, digits: int = 3) -> str:
    if not np.isfinite(v):
        return "-"
    return f"{v:.0f}" if abs(v) >= 10 ** digits else f"{v:.{digits}g}"


def _boot(x: np.ndarray, key: str) -> np.ndarray:
    """BOOT resampled means of x (seeded by the cell key: reproducible, independent per cell)."""
    rng = np.random.default_rng(zlib.crc32(key.encode()))
    if x.size == 0:
        return np.full(BOOT, np.nan)
    return x[rng.integers(0, x.size, size=(BOOT, x.size))].mean(axis=1)


def cell(runs: Any, mode: str, n: int, column: str, tau: int = 0, per_round: bool = False) -> Cell:
    """Mean of ``column`` over the runs that reached 90 % (all runs as a lower bound if none did)."""
    c = _cols(runs)
    m = (c["mode"] == mode) & (c["n_agents"] == n) & (c["tau"] == tau)
    conv = c["converged"][m]
    x = c[column][m].astype(float)
    if per_round:
        x = x / np.maximum(c["iterations"][m], 1)
    if m.sum() == 0:
        return Cell(np.nan, np.nan, np.nan, 0, 0, np.nan, 0)
    bound = not conv.any()
    use = x if bound else x[conv]
    b = _boot(use, f"{mode}/{n}/{tau}/{bound}")  # same resamples for every column of a setting: paired ratios
    lo, hi = np.percentile(b, [2.5, 97.5])
    return Cell(float(use.mean()), float(lo), float(hi), int(use.size), int(m.sum()), float(conv.mean()),
                int((~conv).sum()), bound, b)


def agents_converged(runs: Any, mode: str, n: int, tau: int = 0) -> Cell:
    """Mean share of agents converged at the end of the run (all runs)."""
    c = _cols(runs)
    m = (c["mode"] == mode) & (c["n_agents"] == n) & (c["tau"] == tau)
    x = c["conv_fraction"][m].astype(float)
    if x.size == 0:
        return Cell(np.nan, np.nan, np.nan, 0, 0, np.nan, 0)
    b = _boot(x, f"{mode}/{n}/{tau}/agents")
    lo, hi = np.percentile(b, [2.5, 97.5])
    return Cell(float(x.mean()), float(lo), float(hi), x.size, x.size, float(c["converged"][m].mean()),
                int((~c["converged"][m]).sum()), False, b)


def ratio(a: Cell, b: Cell) -> tuple[float, float, float]:
    """mean(a) / mean(b) with the 95 % interval of the bootstrap ratio."""
    if not (np.isfinite(a.mean) and np.isfinite(b.mean)) or b.mean <= 0:
        return (np.nan,) * 3
    r = a.boot / np.where(b.boot > 0, b.boot, np.nan)
    lo, hi = np.nanpercentile(r, [2.5, 97.5])
    return float(a.mean / b.mean), float(lo), float(hi)


def _verdict(flags: list[bool]) -> str:
    if not flags:
        return NO_DATA
    share = sum(flags) / len(flags)
    return HOLDS if share == 1 else PARTLY if share >= PARTLY_SHARE else FAILS


def _span(vals: dict[int, tuple[float, float, float]], unit: str = "x") -> str:
    if not vals:
        return "no data"
    v = np.array([x[0] for x in vals.values()])
    ns = list(vals)
    where = f"n={ns[0]}..{ns[-1]}" if len(ns) > 2 else f"n={','.join(map(str, ns))}"
    return f"{v.min():.2f}-{v.max():.2f}{unit} ({where})" if len(v) > 1 else f"{v[0]:.2f}{unit} ({where})"


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"] + [
        "| " + " | ".join(r) + " |" for r in rows]


def _rfmt(r: tuple[float, float, float], bound: str = "") -> str:
    return "-" if not np.isfinite(r[0]) else f"{bound}{r[0]:.2f} [{r[1]:.2f}, {r[2]:.2f}]"


def _compare(c, modes: tuple[str, ...], ref: str, column: str, ok, ns: list[int]):
    """Per size and mode: (ratio to ref, flag, detail row)."""
    flags, spans, rows = [], {m: {} for m in modes}, []
    never: dict[str, list[int]] = {}
    for n in ns:
        rc = cell(c, ref, n, column)
        row = [str(n), rc.fmt()]
        if rc.bound:
            never.setdefault(ref, []).append(n)
        for m in modes:
            mc = cell(c, m, n, column)
            r = ratio(mc, rc)
            bound = "<=" if rc.bound and not mc.bound else ""  # ref is a lower bound: ratio an upper bound
            if mc.bound:
                never.setdefault(m, []).append(n)
            if np.isfinite(r[0]):
                spans[m][n] = r
                flags.append(bool(ok(r[2] if not bound else r[0])) and not mc.bound)
            row += [mc.fmt(), _rfmt(r, bound)]
        rows.append(row)
    head = ["n", f"{ref} mean"] + [h for m in modes for h in (f"{m} mean", f"{m}/{ref}")]
    spans["_never"] = never
    return flags, spans, _table(head, rows)


def _never_note(*span_dicts) -> str:
    """'; no run reached 90 %: dt1 at n=20,40 (its mean is a lower bound: cannot confirm "below")'."""
    never: dict[str, set] = {}
    for sp in span_dicts:
        for m, ns in sp.get("_never", {}).items():
            never.setdefault(m, set()).update(ns)
    if not never:
        return ""
    parts = [f"{m} at n={','.join(map(str, sorted(v)))}" for m, v in never.items()]
    return "; no run reached 90 %: " + ", ".join(parts) + " (means over all runs: lower bounds, '>=')"


def claim_moves(c) -> ClaimResult:
    ns = sizes(c, ("dt1", "dt2", "p2p"))
    flags, spans, tab = _compare(c, ("dt1", "dt2"), "p2p", "moves", lambda hi: hi < 1, ns)
    measured = "; ".join(f"{m}/p2p mean moves {_span(spans[m])}" for m in ("dt1", "dt2")) + _never_note(spans)
    return ClaimResult(
        "moves", "\"achieving equivalent 90% convergence requires significantly more movement operations across all "
        "agents in P2P mode compared to DT modes\" (Fig. 4)",
        "Fig. 4: violins of total moves to 90 % per size, 300 runs. Ours: mean over runs that reached 90 %, "
        "bootstrap 95 % CI; holds at n if CI(DT/P2P) < 1",
        measured, _verdict(flags), tuple(["Moves to 90 % (mean [95 % CI]):", ""] + tab))


def claim_traffic(c) -> ClaimResult:
    ns = sizes(c, ("dt1", "dt2", "p2p"))
    flags, below, parts, details = [], [], [], []
    for col, name in (("ul_tx", "UL"), ("dl_tx", "DL")):
        f, spans, tab = _compare(c, ("dt1", "dt2"), "p2p", col, lambda hi: hi <= FAR_BELOW, ns)
        fb, _, _ = _compare(c, ("dt1", "dt2"), "p2p", col, lambda hi: hi < 1, ns)
        flags += f
        below += fb
        parts += [f"{m}/p2p {name} {_span(spans[m])}" for m in ("dt1", "dt2")]
        never = _never_note(spans)
        details += [f"{name} transmissions per run (mean [95 % CI]):", ""] + tab + [""]
    v = _verdict(flags)
    if v == FAILS and _verdict(below) != FAILS:
        v = PARTLY
    return ClaimResult(
        "traffic", "\"the consumption of communication resources in both DT mode 1 and DT mode 2 is significantly "
        "lower than that in the P2P mode\" (Fig. 5)",
        f"Fig. 5: violins of UL and DL transmissions per run. Ours: ratio of means; holds at n if CI <= {FAR_BELOW:g}",
        "; ".join(parts) + never, v, tuple(details))


def claim_dl_below_ul(c) -> ClaimResult:
    ns = sizes(c, ("dt1", "dt2"))
    flags, parts, rows = [], [], []
    for n in ns:
        row = [str(n)]
        for m in ("dt1", "dt2"):
            r = ratio(cell(c, m, n, "dl_tx"), cell(c, m, n, "ul_tx"))
            if np.isfinite(r[0]):
                flags.append(r[2] < 1)
            row.append(_rfmt(r))
        rows.append(row)
    for j, m in enumerate(("dt1", "dt2")):
        vals = {n: ratio(cell(c, m, n, "dl_tx"), cell(c, m, n, "ul_tx")) for n in ns}
        parts.append(f"{m} DL/UL {_span({k: v for k, v in vals.items() if np.isfinite(v[0])})}")
    return ClaimResult(
        "dl_below_ul", "\"In DT mode, the transmissions in the downlink are less than in the uplink\" (Fig. 5)",
        "Fig. 5 (violins). Ours: mean DL / mean UL of runs that reached 90 %; holds at n if CI < 1",
        "; ".join(parts), _verdict(flags), tuple(["DL/UL (mean ratio [95 % CI]):", ""] + _table(["n", "dt1", "dt2"], rows)))


def claim_dt2_vs_dt1(c) -> ClaimResult:
    ns = sizes(c, ("dt1", "dt2"))
    fu, su, tu = _compare(c, ("dt2",), "dt1", "ul_tx", lambda hi: True, ns)
    fd, sd, td = _compare(c, ("dt2",), "dt1", "dl_tx", lambda hi: hi < 1, ns)
    flags = [r[1] > 1 for r in su["dt2"].values()] + fd
    return ClaimResult(
        "dt2_vs_dt1", "\"transmissions in the uplink in DT mode 2 are higher than those in DT mode 1, while "
        "transmissions in the downlink are lower\" (Fig. 5)",
        "Fig. 5 (violins). Ours: ratio of means; holds at n if CI(UL) > 1 and CI(DL) < 1",
        f"dt2/dt1 UL {_span(su['dt2'])}; DL {_span(sd['dt2'])}" + _never_note(su), _verdict(flags),
        tuple(["UL per run:", ""] + tu + ["", "DL per run:", ""] + td))


def claim_dt2_rounds(c) -> ClaimResult:
    ns = sizes(c, ("dt1", "dt2"))
    flags, it_s, rows = [], {}, []
    for n in ns:
        a, b = cell(c, "dt2", n, "iterations"), cell(c, "dt1", n, "iterations")
        r = ratio(a, b)
        if np.isfinite(r[0]):
            it_s[n] = r
            flags.append(r[2] < 1)
        d2, d1 = cell(c, "dt2", n, "dl_tx", per_round=True), cell(c, "dt1", n, "dl_tx", per_round=True)
        rows.append([str(n), b.fmt(), a.fmt(), _rfmt(r), d1.fmt(), d2.fmt(), cell(c, "dt1", n, "dl_tx").fmt(),
                     cell(c, "dt2", n, "dl_tx").fmt()])
    pr = {n: ratio(cell(c, "dt2", n, "dl_tx", per_round=True), cell(c, "dt1", n, "dl_tx", per_round=True)) for n in ns}
    pr = {k: v for k, v in pr.items() if np.isfinite(v[0])}
    return ClaimResult(
        "dt2_rounds", "\"the swarm reaches convergence with fewer coordination rounds. Therefore, even though the "
        "downlink opportunity per coordination round may increase, the cumulative downlink count can decrease\"",
        "none published (the paper's explanation of claim 4). Ours: mean rounds to 90 %; holds at n if CI(dt2/dt1) < 1",
        f"dt2/dt1 rounds {_span(it_s)}; DL per round dt2/dt1 {_span(pr)}", _verdict(flags),
        tuple(["Rounds and downlinks (means of runs that reached 90 %):", ""] + _table(
            ["n", "dt1 rounds", "dt2 rounds", "dt2/dt1 rounds", "dt1 DL/round", "dt2 DL/round", "dt1 DL total",
             "dt2 DL total"], rows)))


def _rw_line(c, m: str, n: int) -> tuple[tuple[float, float, float], Cell, Cell, str]:
    ref = cell(c, "dt1", n, "ul_tx")
    allruns = Cell(*[np.nan] * 3, 0, 0, np.nan, 0)
    cc = _cols(c)
    mm = (cc["mode"] == m) & (cc["n_agents"] == n) & (cc["tau"] == 0)
    x = cc["ul_tx"][mm].astype(float)
    if x.size:  # Fig. 6: rw uplink over all runs (censored ones to the cap: a lower bound)
        b = _boot(x, f"{m}/{n}/ul_all")
        allruns = Cell(float(x.mean()), *np.percentile(b, [2.5, 97.5]), x.size, x.size,
                       float(cc["converged"][mm].mean()), int((~cc["converged"][mm]).sum()), False, b)
    r = ratio(allruns, ref) if not ref.bound else (np.nan,) * 3
    ag = agents_converged(c, m, n)
    ge = ">=" if allruns.censored else ""
    txt = f"{ge}{r[0]:.1f}x dt1 UL [{r[1]:.1f}, {r[2]:.1f}]" if np.isfinite(r[0]) else "UL ratio n/a (no dt1 run reached 90 %)"
    return r, allruns, ag, f"{m}: {txt}, runs reached 90 %: {allruns.reached:.0%}, agents converged at the end: {ag.mean:.0%}"


def rw_ratio(runs: Any, mode: str, n: int) -> float:
    """Fig. 6's normalisation: mean ``mode`` uplink (all runs) / mean dt1 uplink to 90 %."""
    return _rw_line(_cols(runs), mode, n)[0][0]


def claim_random_walk(c, sensitivity: Any = None, ref_size: int = RW_REF_SIZE) -> ClaimResult:
    words = ("\"with 40 agents, random walk mode consumes approximately 11 times the uplink resources required by "
             "DT mode 1 to achieve 90% convergence, yet achieves less than 20% convergence rate\" (Fig. 6)")
    stat = (f"Fig. 6: rw uplink / dt1 uplink to 90 % (bars), convergence rate (line). Ours: mean rw UL (all runs) / "
            f"mean dt1 UL (runs that reached 90 %); holds if in {RW_RATIO_BAND[0]:g}-{RW_RATIO_BAND[1]:g}x and "
            f"agents converged < {RW_CONV_MAX:.0%}")
    ns = sizes(c, ("rw1", "rw2", "dt1"))
    rw = [m for m in ("rw1", "rw2") if m in set(c["mode"].tolist())]
    if not ns or not rw:
        return ClaimResult("random_walk", words, stat, "no rw runs", NO_DATA)
    n = min(ns, key=lambda s: (abs(s - ref_size), s))
    flags, parts, details = [], [], []
    for m in rw:
        r, allruns, ag, line = _rw_line(c, m, n)
        flags += [bool(np.isfinite(r[0]) and RW_RATIO_BAND[0] <= r[0] <= RW_RATIO_BAND[1]), ag.mean < RW_CONV_MAX]
        parts.append(line)
        if allruns.censored and sensitivity is not None and len(values(sensitivity, m, n, "ul_tx")):
            sc = _cols(sensitivity)
            cap = int(sc["iterations"][(sc["mode"] == m) & (sc["n_agents"] == n)].max())
            s_line = _rw_line(_merge_ref(sc, c, n), m, n)[3]
            parts.append(f"sensitivity, cap {cap}: {s_line}")
    where = f"n={n}" + ("" if n == ref_size else f" (nearest to {ref_size})")
    rows = []
    for k in ns:
        row = [str(k)]
        for m in rw:
            r, allruns, ag, _ = _rw_line(c, m, k)
            row += [_rfmt(r, ">=" if allruns.censored else ""), f"{allruns.reached:.0%}", f"{ag.mean:.0%}"]
        rows.append(row)
    head = ["n"] + [h for m in rw for h in (f"{m} UL / dt1 UL", f"{m} runs reached 90 %", f"{m} agents converged")]
    details = ["Random walk vs dt1 (mean ratio [95 % CI]; '>=': censored runs counted to the cap):", ""] + _table(head, rows)
    return ClaimResult("random_walk", words, stat, f"{where}: " + "; ".join(parts), _verdict(flags), tuple(details))


def _merge_ref(sens: dict, main: dict, n: int) -> dict:
    """Sensitivity rows plus the main table's dt1 rows at n (dt1's runs do not depend on the cap)."""
    m = (main["mode"] == "dt1") & (main["n_agents"] == n) & (main["tau"] == 0)
    keys = [k for k in sens if k in main]
    return {k: np.concatenate([sens[k], main[k][m]]) for k in keys}


def claim_delay(c) -> ClaimResult:
    words = ("\"the average coverage moves remain relatively stable across all tested delay values and swarm sizes\" "
             "(Fig. 7)")
    stat = (f"Fig. 7: average moves to 90 % per size and tau = 0..5. Ours: mean change vs tau = 0 with 95 % CI; holds "
            f"if mean abs. change <= {TAU_MEAN_ABS_PCT:g} % and no CI wholly beyond +-{TAU_CELL_PCT:g} %")
    ts = [t for t in taus(c) if t > 0]
    if not ts:
        return ClaimResult("delay", words, stat, "no dt1 runs with tau > 0", NO_DATA)
    changes, far, rows = [], [], []
    for n in sizes(c, ("dt1",), tau=None):
        base = cell(c, "dt1", n, "moves", 0)
        row = [str(n), base.fmt()]
        for t in ts:
            ct = cell(c, "dt1", n, "moves", t)
            r = ratio(ct, base) if not (ct.bound or base.bound) else (np.nan,) * 3  # lower bounds say nothing here
            if np.isfinite(r[0]):
                pct = [100 * (v - 1) for v in r]
                changes.append(pct[0])
                far.append(pct[1] > TAU_CELL_PCT or pct[2] < -TAU_CELL_PCT)
                row.append(f"{pct[0]:+.1f} [{pct[1]:+.1f}, {pct[2]:+.1f}]")
            else:
                row.append("-")
        rows.append(row)
    if not changes:
        return ClaimResult("delay", words, stat, "no (n, tau) where dt1 runs reached 90 % at both tau and 0", NO_DATA)
    mean_abs = float(np.mean(np.abs(changes)))
    v = HOLDS if mean_abs <= TAU_MEAN_ABS_PCT and not any(far) else PARTLY if mean_abs <= TAU_CELL_PCT else FAILS
    measured = (f"mean abs. change {mean_abs:.1f} % over {len(changes)} (n, tau) cells, largest {max(changes, key=abs):+.1f} %; "
                f"{sum(far)} cell(s) with the CI beyond +-{TAU_CELL_PCT:g} %")
    return ClaimResult("delay", words, stat, measured, v, tuple(
        ["dt1 mean moves change vs tau = 0 [%] (95 % CI):", ""] + _table(["n", "tau=0 mean"] + [f"tau={t}" for t in ts], rows)))


def _slope(c, mode: str, ns: list[int]) -> float:
    pts = [(n, cell(c, mode, n, "ul_tx", per_round=True).mean + cell(c, mode, n, "dl_tx", per_round=True).mean)
           for n in ns]
    pts = [(n, y) for n, y in pts if np.isfinite(y) and y > 0]
    if len(pts) < 2:
        return float("nan")
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])


def claim_complexity(c) -> ClaimResult:
    ns = sizes(c, ("dt1", "dt2", "p2p"))
    s = {m: _slope(c, m, ns) for m in ("dt1", "dt2", "p2p")}
    flags = []
    if np.isfinite(s["dt1"]):
        flags.append(SLOPE_DT[0] <= s["dt1"] <= SLOPE_DT[1])
    if np.isfinite(s["p2p"]):
        flags.append(SLOPE_P2P[0] <= s["p2p"] <= SLOPE_P2P[1])
    measured = ", ".join(f"{m} {v:.2f}" for m, v in s.items() if np.isfinite(v)) or "no data"
    return ClaimResult(
        "complexity", "\"C_DT = 2n ... C_DT = O(n)\" against \"C_P2P = n(n-1) ... O(n^2)\" (Communication Complexity "
        "Analysis)", f"per-iteration transmissions (analysis). Ours: log-log slope of mean (UL + DL) per round vs n; "
        f"holds if dt1 in {SLOPE_DT[0]:g}-{SLOPE_DT[1]:g} and p2p in {SLOPE_P2P[0]:g}-{SLOPE_P2P[1]:g}",
        f"slopes: {measured}", _verdict(flags) if len(flags) == 2 else NO_DATA)


def evaluate(runs: Any, sensitivity: Any = None) -> list[ClaimResult]:
    """The seven claims (claim 4 with its 'fewer rounds' explanation on its own line), in the paper's order."""
    c = _cols(runs)
    s = _cols(sensitivity) if sensitivity is not None and len(sensitivity["mode"]) else None
    return [claim_moves(c), claim_traffic(c), claim_dl_below_ul(c), claim_dt2_vs_dt1(c), claim_dt2_rounds(c),
            claim_random_walk(c, s), claim_delay(c), claim_complexity(c)]


def claims_markdown(results: dict[str, list[ClaimResult]]) -> str:
    """One table: the paper's words and statistic, then each profile's measurement and verdict."""
    names = list(results)
    head = ["#", "the paper's words", "the paper's statistic; ours"] + [h for p in names for h in (f"{p}: measured", f"{p}: verdict")]
    first = results[names[0]]
    rows = []
    num = {"dt2_rounds": "4b"}
    k = 0
    for i, cl in enumerate(first):
        k += cl.key not in num
        row = [num.get(cl.key, str(k)), cl.words, cl.statistic]
        for p in names:
            r = results[p][i]
            row += [r.measured, f"**{r.verdict}**"]
        rows.append(row)
    return "\n".join(_table(head, rows))
