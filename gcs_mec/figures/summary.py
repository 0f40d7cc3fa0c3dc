"""summary.md: medians (IQR) per mode x size and the paper's claims beside our numbers."""

from __future__ import annotations

from typing import Any, Iterable, Mapping

import numpy as np

from . import stats

FEW_CONVERGED = 5
_METRIC_HEAD = {"iterations": "iterations", "moves": "moves to 90 %", "ul_tx": "UL tx", "dl_tx": "DL tx",
                "estimate_error_m": "estimate error [m]"}


def _fmt(v: float) -> str:
    if not np.isfinite(v):
        return "-"
    if abs(v) >= 100:
        return f"{v:.0f}"
    return f"{v:.3g}"


def _cell(m: tuple[float, float, float]) -> str:
    med, q1, q3 = m
    return "-" if not np.isfinite(med) else f"{_fmt(med)} [{_fmt(q1)}-{_fmt(q3)}]"


def medians_table(rows: Iterable[Mapping]) -> str:
    """Markdown table of one summary row per (mode, size, tau)."""
    head = ["mode", "n", "tau", "runs", "conv rate"] + [_METRIC_HEAD[m] for m in stats.SUMMARY_METRICS]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for r in rows:
        vals = [r["mode"], str(r["n_agents"]), str(r["tau"]), str(r["runs"]),
                "-" if not np.isfinite(r["conv_rate"]) else f"{100 * r['conv_rate']:.0f} %"]
        vals += [_cell(r[m]) for m in stats.SUMMARY_METRICS]
        lines.append("| " + " | ".join(vals) + " |")
    return "\n".join(lines)


def claims_table(claims: Iterable[stats.Claim]) -> str:
    lines = ["| # | paper's claim | measured here | verdict |", "|---|---|---|---|"]
    for i, c in enumerate(claims, 1):
        lines.append(f"| {i} | {c.statement} | {c.measured} | **{c.verdict}** |")
    return "\n".join(lines)


def render_summary(runs: Any, made: Mapping[str, list] | None = None, skipped: Mapping[str, str] | None = None,
                   meta: Mapping | None = None) -> str:
    """The whole summary.md text for a runs table (pure: no I/O)."""
    c = stats._cols(runs)
    rows = stats.summary_rows(c)
    base = [r for r in rows if r["tau"] == 0]
    delayed = [r for r in rows if r["tau"] != 0]
    out = ["# Monte Carlo summary", ""]
    if meta:
        keep = {k: meta[k] for k in ("mission", "seed") if k in meta}  # the rest comes from the table (sweeps may append)
        if keep:
            out += ["Sweep: " + ", ".join(f"{k}={v}" for k, v in keep.items()), ""]
    ns = sorted({int(n) for n in c["n_agents"]})
    ts = sorted({int(t) for t in c["tau"]})
    out += [f"{len(c['mode'])} runs; modes {', '.join(stats.modes_present(c))}; swarm sizes {', '.join(map(str, ns))}; "
            f"tau {', '.join(map(str, ts))}.", "",
            "Medians with [25th-75th percentile]. Moves, traffic, iterations and estimate error are over "
            "**converged runs only** (runs reaching 90 % of agents within the convergence radius); "
            "the convergence rate is over all runs.", "",
            "## Paper claims", "", claims_table(stats.evaluate_claims(c)), ""]
    few = [f"{r['mode']}/{r['n_agents']}" + (f"/tau{r['tau']}" if r["tau"] else "") for r in rows
           if round(r["conv_rate"] * r["runs"]) < FEW_CONVERGED]
    if few:
        out += [f"Caution: fewer than {FEW_CONVERGED} converged runs (medians noisy or missing) in {len(few)} of "
                f"{len(rows)} settings: {', '.join(few)}.", ""]
    out += ["## Medians per mode and swarm size (tau = 0)", "", medians_table(base), ""]
    if delayed:
        out += ["## DT sync delay (tau > 0)", "", medians_table(delayed), ""]
        ch = stats.tau_changes(c)
        if ch:
            ts = sorted({t for _, t in ch})
            ns = sorted({n for n, _ in ch})
            head = ["n"] + [f"tau={t}" for t in ts]
            out += ["Median dt1 moves change vs tau = 0 [%]:", "",
                    "| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
            for n in ns:
                out.append("| " + " | ".join([str(n)] + [f"{ch[(n, t)]:+.1f}" if (n, t) in ch else "-" for t in ts]) + " |")
            out.append("")
    if made or skipped:
        out += ["## Figures", ""]
        for name, paths in (made or {}).items():
            out.append(f"- {name}: " + ", ".join(p.name if hasattr(p, "name") else str(p) for p in paths))
        for name, why in (skipped or {}).items():
            out.append(f"- {name}: **skipped** ({why})")
        out.append("")
    return "\n".join(out)
