"""The paper's Figs. 4-7 from a runs table (each: table in, PNG + PDF out).

Every function raises :class:`NoData` when the table lacks what its figure needs.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from . import style as _style  # noqa: F401  (selects the Agg backend before pyplot)
import matplotlib.patheffects as pe
import matplotlib.pyplot as plt
from matplotlib.patches import Patch
from matplotlib.ticker import FixedLocator, FuncFormatter, LogLocator, MaxNLocator, NullLocator

from . import stats
from .claims import cell, rw_ratio
from .style import DOUBLE_IN, TAU_CMAP, colour, label, paper_style, save

log = logging.getLogger(__name__)
COMPARE_MODES = ("dt1", "dt2", "p2p")
RW_MODES = ("rw1", "rw2")
LOG_SPAN = 20.0  # use a log axis when max/min of the data exceeds this


class NoData(Exception):
    """The runs table has nothing for this figure; ``str()`` says what is missing."""


def _log_axis(ax, lo: float, hi: float) -> None:
    """Label a log10-valued y axis with plain numbers (1, 2, 5 x 10^k)."""
    lo_v, hi_v = 10 ** lo, 10 ** hi
    major = [t for t in LogLocator(base=10, subs=(1.0,)).tick_values(lo_v, hi_v) if lo_v <= t <= hi_v]
    if len(major) < 2:
        major = [t for t in LogLocator(base=10, subs=(1.0, 2.0, 5.0)).tick_values(lo_v, hi_v) if lo_v <= t <= hi_v]
    minor = [t for t in LogLocator(base=10, subs=np.arange(2, 10)).tick_values(lo_v, hi_v) if lo_v <= t <= hi_v]
    ax.yaxis.set_major_locator(FixedLocator(np.log10(major)))
    ax.yaxis.set_minor_locator(FixedLocator(np.log10(minor)) if minor else NullLocator())
    ax.yaxis.set_major_formatter(FuncFormatter(lambda y, _: _num(10 ** y)))


def _num(v: float) -> str:
    if v >= 1e4:
        k = int(np.floor(np.log10(v) + 1e-9))
        m = v / 10 ** k
        return f"$10^{{{k}}}$" if abs(m - 1) < 1e-6 else f"${m:g}\\times10^{{{k}}}$"
    return f"{v:g}"


def _violins(ax, groups: list[tuple], width: float, log_y: bool) -> None:
    """Violins (KDE over the runs) with median bars; constant groups drawn as a marker only.

    A group ``(x, data, colour, hollow)`` with ``hollow`` is drawn as an outline only (a
    lower bound: runs that never converged, counted to max_iterations).
    """
    for x, data, col, *rest in groups:
        hollow = bool(rest and rest[0])
        d = np.log10(np.maximum(data, 1e-9)) if log_y else np.asarray(data, float)
        if d.size == 0:
            continue
        if d.size >= 2 and np.ptp(d) > 0:
            parts = ax.violinplot([d], positions=[x], widths=width, showextrema=False)
            for body in parts["bodies"]:
                body.set_facecolor("none" if hollow else col)
                body.set_edgecolor(col)
                body.set_linewidth(0.9 if hollow else 0.5)
                body.set_alpha(1.0 if hollow else 0.55)
                if hollow:
                    body.set_linestyle((0, (2, 1)))
            q1, q3 = np.percentile(d, [25, 75])
            ax.vlines(x, q1, q3, color=col if hollow else "k", lw=1.6, zorder=3)
        med = float(np.median(d))
        if d.size >= 2:
            ax.hlines(med, x - width * 0.32, x + width * 0.32, color=col if hollow else "k", lw=1.0, zorder=4)
            ax.scatter([x], [med], s=5, color="white", zorder=5, linewidths=0)
        else:
            ax.scatter([x], [med], s=14, marker="D", color="white" if hollow else col, edgecolors=col if hollow else "k",
                       linewidths=0.6, zorder=5)


def _grouped_violins(ax, runs, modes: Sequence[str], ns: list[int], column: str) -> bool:
    """Violins per size and mode; returns True when some group is a hollow lower bound."""
    k = len(modes)
    width = 0.8 / k
    groups, counts = [], []
    for i, n in enumerate(ns):
        for j, m in enumerate(modes):
            x = i + (j - (k - 1) / 2) * width
            conv = stats.values(runs, m, n, column, converged_only=True)
            hollow = conv.size == 0
            groups.append((x, stats.values(runs, m, n, column) if hollow else conv, colour(m), hollow))
            total = int(((runs["mode"] == m) & (runs["n_agents"] == n) & (runs["tau"] == 0)).sum())
            counts.append((x, int(conv.size), total, colour(m)))
    alld = np.concatenate([g[1] for g in groups if g[1].size] or [np.zeros(0)])
    pos = alld[alld > 0]
    log_y = bool(pos.size and pos.max() / max(pos.min(), 1e-9) > LOG_SPAN and (alld > 0).all())
    _violins(ax, groups, width * 0.92, log_y)
    if log_y:
        lo, hi = np.log10(pos.min()), np.log10(pos.max())
        pad = 0.06 * (hi - lo)
        ax.set_ylim(lo - pad, hi + pad)
        _log_axis(ax, lo - pad, hi + pad)
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo - 0.09 * (hi - lo), hi)
    for x, c, tot, col in counts:  # converged / all runs under each violin
        ax.text(x, 0.012, f"{c}/{tot}" if tot else "", transform=ax.get_xaxis_transform(), ha="center", va="bottom",
                fontsize=4.8 if len(counts) > 12 else 5.5, rotation=90 if len(counts) > 12 else 0,
                color=col if c else "0.45")
    ax.set_xticks(range(len(ns)), [str(n) for n in ns])
    ax.set_xlim(-0.6, len(ns) - 0.4)
    ax.set_xlabel("Swarm size [agents]")
    ax.grid(axis="x", visible=False)
    return any(g[3] and g[1].size for g in groups)


def _need(runs, modes: Sequence[str], converged: bool = True) -> list[int]:
    c = stats._cols(runs)
    have = [m for m in modes if m in set(c["mode"].tolist())]
    if not have:
        raise NoData(f"no runs of mode(s) {', '.join(modes)}")
    ns = stats.sizes(c, have)
    if converged and not any(stats.values(c, m, n, "moves", converged_only=True).size for m in have for n in ns):
        raise NoData(f"no converged runs of mode(s) {', '.join(have)}")
    return ns


def _mode_legend(modes, hollow: bool = False):
    h = [Patch(facecolor=colour(m), edgecolor=colour(m), alpha=0.55, label=label(m)) for m in modes]
    if hollow:
        h.append(Patch(facecolor="none", edgecolor="0.3", linestyle=(0, (2, 1)),
                       label="outline: no converged run, all runs to max. iterations (lower bound)"))
    return h


def _runs_note(runs, modes, ns) -> str:
    counts = [int(((runs["mode"] == m) & (runs["n_agents"] == n) & (runs["tau"] == 0)).sum()) for m in modes for n in ns]
    counts = [x for x in counts if x]
    lo, hi = (min(counts), max(counts)) if counts else (0, 0)
    return f"{lo} runs per setting" if lo == hi else f"{lo}-{hi} runs per setting"


def fig_moves(runs: Any, out_base: Path, modes: Sequence[str] = COMPARE_MODES) -> list[Path]:
    """Fig. 4: violins of total moves until 90 % convergence per swarm size and mode."""
    runs = stats._cols(runs)
    ns = _need(runs, modes)
    modes = [m for m in modes if m in set(runs["mode"].tolist())]
    with paper_style():
        fig, ax = plt.subplots(figsize=(DOUBLE_IN, 2.5), layout="constrained")
        hollow = _grouped_violins(ax, runs, modes, ns, "moves")
        ax.set_ylabel("Total moves to 90 % convergence")
        leg = fig.legend(handles=_mode_legend(modes, hollow), loc="outside upper center", ncol=len(modes) + hollow,
                         title="Converged runs only (converged/all runs under each violin); bar: median, thick line: IQR",
                         title_fontsize=6.5)
        leg.get_title().set_color("0.3")
        return save(fig, out_base)


def fig_traffic(runs: Any, out_base: Path, modes: Sequence[str] = COMPARE_MODES) -> list[Path]:
    """Fig. 5: uplink and downlink transmissions per run (two panels)."""
    runs = stats._cols(runs)
    ns = _need(runs, modes)
    modes = [m for m in modes if m in set(runs["mode"].tolist())]
    with paper_style():
        fig, axes = plt.subplots(1, 2, figsize=(DOUBLE_IN, 2.5), layout="constrained", sharey=False)
        hollow = False
        for ax, col, name in zip(axes, ("ul_tx", "dl_tx"), ("Uplink", "Downlink")):
            hollow |= _grouped_violins(ax, runs, modes, ns, col)
            ax.set_ylabel(f"{name} transmissions per run")
            ax.set_title(f"({'ab'[col == 'dl_tx']}) {name}", loc="left")
        lo = min(a.get_ylim()[0] for a in axes)
        hi = max(a.get_ylim()[1] for a in axes)
        if all(isinstance(a.yaxis.get_major_locator(), FixedLocator) for a in axes):
            for a in axes:
                a.set_ylim(lo, hi)
                _log_axis(a, lo, hi)
        leg = fig.legend(handles=_mode_legend(modes, hollow), loc="outside upper center", ncol=len(modes) + hollow,
                         title="Converged runs only (converged/all runs under each violin); bar: median, thick line: IQR",
                         title_fontsize=6.5)
        leg.get_title().set_color("0.3")
        return save(fig, out_base)


def fig_random_walk(runs: Any, out_base: Path, modes: Sequence[str] = RW_MODES, ref: str = "dt1") -> list[Path]:
    """Fig. 6: bars of rw uplink / dt1 uplink per size; line: convergence rate in %."""
    runs = stats._cols(runs)
    present = set(runs["mode"].tolist())
    modes = [m for m in modes if m in present]
    if not modes:
        raise NoData("no random-walk (rw1/rw2) runs")
    if ref not in present:
        raise NoData(f"no {ref} runs to normalise the uplink by")
    ns = stats.sizes(runs, list(modes) + [ref])
    k = len(modes)
    width = 0.7 / k
    with paper_style():
        fig, ax = plt.subplots(figsize=(DOUBLE_IN, 2.5), layout="constrained")
        ax2 = ax.twinx()
        for j, m in enumerate(modes):
            ratio = np.array([rw_ratio(runs, m, n) for n in ns])
            x = np.arange(len(ns)) + (j - (k - 1) / 2) * width
            ax.bar(x, ratio, width * 0.95, color=colour(m), alpha=0.8, label=f"{label(m)}: uplink / {label(ref)}")
            for xi, r in zip(x, ratio):
                ax.text(xi, r if np.isfinite(r) else 0.0, f"{r:.1f}" if np.isfinite(r) else "n/a", ha="center",
                        va="bottom", fontsize=5.5, color="k" if np.isfinite(r) else "0.45")
        offsets = {m: (j - (k - 1) / 2) * width for j, m in enumerate(modes)}
        for m, mk, ls in zip(list(modes) + [ref], ("o", "s", "^"), ("-", "--", "-")):
            rate = 100 * np.array([stats.conv_rate(runs, m, n) for n in ns])
            ax2.plot(np.arange(len(ns)) + offsets.get(m, 0.0), rate, marker=mk, color=colour(m), mec="k", mew=0.4,
                     lw=1.1, ls=ls, clip_on=False, label=f"{label(m)}: convergence rate", zorder=3,
                     path_effects=[pe.Stroke(linewidth=2.2, foreground="white"), pe.Normal()])
        ax.axhline(1.0, color=colour(ref), lw=0.8, ls="--")
        ax.set_xticks(range(len(ns)), [str(n) for n in ns])
        ax.set_xlim(-0.6, len(ns) - 0.4)
        ax.set_xlabel("Swarm size [agents]")
        ax.set_ylabel(f"Uplink relative to {label(ref)} [x]")
        top = max(1.5, np.nanmax([rw_ratio(runs, m, n) for m in modes for n in ns] + [1.0]) * 1.15)
        ax.set_ylim(-0.12 * top, top)  # a strip under the bars' baseline where 0 % rates stay visible
        ax.axhline(0.0, color="k", lw=0.6)
        ax.yaxis.set_major_locator(MaxNLocator(6, min_n_ticks=3))
        ax.set_yticks([t for t in ax.get_yticks() if 0 <= t <= top])
        ax2.set_ylabel("Convergence rate [%]")
        ax2.set_ylim(-3.5, 104)
        ax2.set_yticks([0, 20, 40, 60, 80, 100])
        ax2.grid(False)
        ax.grid(axis="x", visible=False)
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        fig.legend(h1 + h2, l1 + l2, loc="outside upper center", ncol=3, fontsize=6.5)
        ax.set_title(f"Bars: mean uplink (all runs) / {label(ref)} mean uplink to 90 %; lines: share of runs "
                     f"that reached 90 %; n/a: no {label(ref)} run reached 90 %", loc="right", fontsize=6.5, color="0.3")
        return save(fig, out_base)


def fig_delay(runs: Any, out_base: Path, mode: str = "dt1") -> list[Path]:
    """Fig. 7 on the paper's axes: mean dt1 moves to 90 % convergence against the sync delay tau,
    one line per swarm size (error bars: bootstrap 95 % CI of the mean; runs that reached 90 %)."""
    runs = stats._cols(runs)
    ts = stats.taus(runs, mode)
    if not ts or ts == [0]:
        raise NoData(f"no {mode} runs with a sync delay tau > 0")
    ns = stats.sizes(runs, (mode,), tau=None)
    cmap = plt.get_cmap(TAU_CMAP)
    with paper_style():
        fig, ax = plt.subplots(figsize=(0.75 * DOUBLE_IN, 2.4), layout="constrained")
        for j, n in enumerate(ns):
            cells = [cell(runs, mode, n, "moves", t) for t in ts]
            y = np.array([c_.mean if not c_.bound else np.nan for c_ in cells])
            lo = np.array([c_.lo for c_ in cells])
            hi = np.array([c_.hi for c_ in cells])
            err = np.vstack([np.nan_to_num(y - lo), np.nan_to_num(hi - y)])
            ax.errorbar(ts, y, yerr=err, color=cmap(0.9 * j / max(len(ns) - 1, 1)), marker="o", ms=2.5, lw=0.9,
                        elinewidth=0.5, capsize=1.2, label=f"n = {n}")
        ax.set_xticks(ts)
        ax.set_xlabel("DT synchronisation delay τ [iterations]")
        ax.set_ylabel("Mean moves to 90 % convergence")
        fig.legend(*ax.get_legend_handles_labels(), title="Swarm size", ncol=min(len(ns), 5), loc="outside upper center",
                   fontsize=6.5, title_fontsize=7)
        ax.set_title(f"{label(mode)}, runs that reached 90 % only; error bars: bootstrap 95 % CI of the mean",
                     fontsize=6.5, loc="right", color="0.3")
        return save(fig, out_base)
