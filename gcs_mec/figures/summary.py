"""summary.md: medians (IQR) per mode x size and the paper's claims beside our numbers."""

from __future__ import annotations

from typing import Any, Iterable, Mapping

import numpy as np

from . import claims as claims_mod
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


def _study_line(meta: Mapping | None) -> list[str]:
    st = (meta or {}).get("study")
    if not st:
        return []
    frm = "from an empty folder" if st.get("from_empty") else "resumed (wall time of the last session)"
    return [f"Study wall time {st['wall_s']:.0f} s {frm}; {st['agent_iterations'] / 1e6:.1f} M agent-iterations, "
            f"{st['agent_iterations_per_s'] / 1e6:.2f} M agent-iterations/s; parts: "
            + ", ".join(f"{k} {v['wall_s']:.0f} s" for k, v in st["parts"].items()), ""]


def _claims_section(results: Mapping[str, list]) -> list[str]:
    out = ["## Paper claims (the paper's statistics)", "",
           "Verdict rules are fixed in `gcs_mec/figures/claims.py`. Means are over runs that reached 90 % "
           "(bootstrap 95 % CI), with the share that reached 90 % beside them; runs cut off by the cap are "
           "censored (a metric over them is a lower bound, '>=').", "",
           claims_mod.claims_markdown(results), ""]
    for name, res in results.items():
        out += [f"### Claim details ({name})", ""]
        for r in res:
            if r.details:
                out += [f"**{r.key}**", "", *r.details, ""]
    return out


def render_combined(tables: Mapping[str, tuple]) -> str:
    """Claims of several profiles side by side: name -> (runs, sensitivity runs or None, meta)."""
    out = ["# The paper's claims under each profile", ""]
    for name, (runs, _, meta) in tables.items():
        out += [f"- **{name}**: {len(stats._cols(runs)['mode'])} runs, seed {meta.get('seed')}, "
                f"mission {meta.get('mission')}"] + [f"  {x}" for x in _study_line(meta) if x]
    out.append("")
    results = {name: claims_mod.evaluate(runs, sens) for name, (runs, sens, _) in tables.items()}
    return "\n".join(out + _claims_section(results))


def render_summary(runs: Any, made: Mapping[str, list] | None = None, skipped: Mapping[str, str] | None = None,
                   meta: Mapping | None = None, sensitivity: Any = None) -> str:
    """The whole summary.md text for a runs table (pure: no I/O)."""
    c = stats._cols(runs)
    rows = stats.summary_rows(c)
    base = [r for r in rows if r["tau"] == 0]
    delayed = [r for r in rows if r["tau"] != 0]
    out = ["# Monte Carlo summary", ""]
    if meta:
        keep = {k: meta[k] for k in ("mission", "seed", "profile") if k in meta}  # the rest comes from the table
        if keep:
            out += ["Sweep: " + ", ".join(f"{k}={v}" for k, v in keep.items()), ""]
        out += _study_line(meta)
    ns = sorted({int(n) for n in c["n_agents"]})
    ts = sorted({int(t) for t in c["tau"]})
    out += [f"{len(c['mode'])} runs; modes {', '.join(stats.modes_present(c))}; swarm sizes {', '.join(map(str, ns))}; "
            f"tau {', '.join(map(str, ts))}.", "",
            "Medians with [25th-75th percentile]. Moves, traffic, iterations and estimate error are over "
            "**converged runs only** (runs reaching 90 % of agents within the convergence radius); "
            "the convergence rate is over all runs.", ""]
    profile = str((meta or {}).get("profile") or "this sweep")
    out += _claims_section({profile: claims_mod.evaluate(c, sensitivity)})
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
