"""Batch engine speed: agent-iterations/s, s per 300-run configuration, the plain-loop ratio,
an extrapolation of the whole paper study and peak memory.

    python benchmarks/bench_batch.py [--profile ours|paper] [--runs R] [--sizes 10,40,100] [--workers W] [--quick] [--no-loop]

Prints its figures: per configuration and over the measured mix (agent-iterations per wall and
per CPU second), where each configuration's CPU time goes (draws, sensing + observe, the
mode's round, detour planning, onboard transition, the rest of the engine), per mode and
size the study's share of CPU time, and the study extrapolation with its agent-iterations/s;
asserts nothing (targets:
>= 2 M agent-iterations/s over the study, full study <= 10 min on 2 cores, peak memory < 2 GB,
>= 30x the loop).
"""

from __future__ import annotations

import argparse
import inspect
import os
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from missions import builtin_mission, load_mission  # noqa: E402

MODES = ("p2p", "dt1", "dt2", "rw1", "rw2")
PAPER_SIZES = tuple(range(10, 101, 10))
PAPER_RUNS = 300
PAPER_TAUS = (1, 2, 3, 4, 5)


def _csv_ints(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def _peak_mb() -> float:
    self_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    child_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return (self_kb + child_kb) / 1024.0


_CPU: dict = {}


def _fresh_results(mission) -> None:
    """Forget the planner's (start, goal) result cache: repeating the same runs would
    otherwise answer every detour from it, which a sweep (new runs every chunk) never sees.
    The per-map caches (roadmap, vertex-pair visibility, goal links) stay warm, as in a
    sweep worker that has run a few chunks."""
    from gcs_mec.batch import engine

    if hasattr(engine, "_planner_for") and engine._planner_for.cache_info().currsize:
        engine._planner_for(mission)._cache.clear()


def _timed(fn, reps: int, mission=None, key=None):
    """Median wall time of ``reps`` calls and the last result (median CPU time of this
    process in ``_CPU[key]``: the machine is shared, CPU time is what a free core would take)."""
    times, cpus, res = [], [], None
    for _ in range(reps):
        if mission is not None:
            _fresh_results(mission)
        t0, c0 = time.perf_counter(), time.process_time()
        res = fn()
        times.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    if key is not None:
        _CPU[key] = statistics.median(cpus)
    return statistics.median(times), res


def _agent_iters(rows, n: int) -> int:
    return int(sum(int(r["iterations"]) for r in rows)) * n


def _fit(sizes: list[int], secs: list[float]):
    """Per-config seconds as a function of n: power law through the measured points."""
    if len(sizes) == 1:
        s0, t0 = sizes[0], secs[0]
        return lambda n: t0 * n / s0
    b, a = np.polyfit(np.log(sizes), np.log(np.maximum(secs, 1e-9)), 1)
    return lambda n: float(np.exp(a + b * np.log(n)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", default=str(builtin_mission("paper_plant")))
    ap.add_argument("--runs", type=int, default=None, help="runs per measured configuration (default 300 = one study chunk; quick 10)")
    ap.add_argument("--sizes", type=_csv_ints, default=None, help="measured swarm sizes (default 10,40,100; quick 10,40)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="workers for the extrapolation")
    ap.add_argument("--reps", type=int, default=1, help="repetitions per measurement (median)")
    ap.add_argument("--baseline-runs", type=int, default=None, help="runs of the plain loop (default 2; quick 1)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="a fast smoke run (fewer runs, sizes, reps)")
    ap.add_argument("--profile", choices=("ours", "paper"), default="ours", help="rule profile (missions.profiles)")
    ap.add_argument("--no-loop", action="store_true", help="skip the plain-loop comparison")
    a = ap.parse_args(argv)
    runs = a.runs or (10 if a.quick else 300)
    sizes = a.sizes or ([10, 40] if a.quick else [10, 40, 100])
    reps = 1 if a.quick else a.reps
    base_runs = a.baseline_runs or (1 if a.quick else 2)

    from gcs_mec.batch.engine import run_batch
    from missions.profiles import apply_profile

    mission = apply_profile(load_mission(a.mission), a.profile)
    kw = {"workers": 1} if "workers" in inspect.signature(run_batch).parameters else {}
    print(f"mission {mission.name} profile {a.profile}; {runs} runs per config, sizes {sizes}, {reps} reps (median); cores {os.cpu_count()}")
    run_batch(mission, "dt1", sizes[0], 0, range(1), a.seed, **kw)  # warm caches (PER map, planner roadmap)

    per_cfg: dict[tuple[str, int], float] = {}
    per_cpu: dict[tuple[str, int], float] = {}
    per_ai: dict[tuple[str, int], float] = {}  # agent-iterations per 300-run configuration
    mix = np.zeros(3)  # agent-iterations, wall s, CPU s over the measured configurations
    split = _Split(mission)
    print(f"{'mode':<5} {'n':>4} {'tau':>3} {'s/config':>9} {'cpu s':>7} {'s/300 runs':>10} {'agent-it/s':>11} {'cpu ai/s':>9} {'conv':>5}"
          f"  CPU split % ({', '.join(_Split.PARTS)}, rest)")
    for mode in MODES + ("dt1@tau3",):
        m, tau = (mode, 0) if "@" not in mode else ("dt1", 3)
        for n in sizes:
            split.reset()
            sec, rows = _timed(lambda: run_batch(mission, m, n, tau, range(runs), a.seed, **kw), reps, mission, "cfg")
            ai = _agent_iters(rows, n)
            per_cfg[(mode, n)] = sec * PAPER_RUNS / runs
            per_cpu[(mode, n)] = _CPU["cfg"] * PAPER_RUNS / runs
            per_ai[(mode, n)] = ai * PAPER_RUNS / runs
            mix += (ai, sec, _CPU["cfg"])
            conv = np.mean([bool(r["converged"]) for r in rows])
            print(f"{m:<5} {n:>4} {tau:>3} {sec:>9.2f} {_CPU['cfg']:>7.2f} {per_cfg[(mode, n)]:>10.1f} {ai / sec:>11.0f} "
                  f"{ai / max(_CPU['cfg'], 1e-9):>9.0f} {conv:>5.0%}  {split.shares(_CPU['cfg'] * reps)}")
    split.close()

    print(f"measured mix: {mix[0]:.3g} agent-iterations, {mix[0] / mix[1]:.0f} agent-it/s (wall), "
          f"{mix[0] / mix[2]:.0f} agent-it/s (CPU); load average {os.getloadavg()[0]:.1f}")
    if not a.no_loop:
        _loop(a, mission, sizes, runs, reps, base_runs, kw)
    _study(per_cfg, per_cpu, per_ai, sizes, a.workers)
    _study_shares(per_cpu, per_ai, sizes)
    print(f"peak memory (self + children maxrss): {_peak_mb():.0f} MB (target < 2048 MB)")
    return 0


class _Split:
    """CPU time of the engine's parts, by wrapping the functions the engine calls (the
    wrappers add a few microseconds per call; the shares are what a profile would show)."""

    PARTS = ("draws", "sense", "round", "plan", "transition")

    def __init__(self, mission):
        from gcs_mec.batch import engine
        from missions.draws import KeyedDraws

        self._undo = []
        self.cpu = dict.fromkeys(self.PARTS, 0.0)
        for part, owner, name in (("draws", KeyedDraws, "prefetch"), ("sense", engine, "measure_distance_m"),
                                  ("sense", engine, "observe"), ("round", engine, "mec_round"),
                                  ("round", engine, "p2p_round"), ("transition", engine, "onboard_transition")):
            self._wrap(part, owner, name)
        planner = engine._planner_for(mission)
        self._wrap("plan", planner, "plan_arrays" if hasattr(planner, "plan_arrays") else "plan_many")  # the engine's entry

    def _wrap(self, part, owner, name):
        fn = getattr(owner, name)
        cpu = self.cpu

        def timed(*args, **kw):
            c0 = time.process_time()
            try:
                return fn(*args, **kw)
            finally:
                cpu[part] += time.process_time() - c0

        had = name in vars(owner)
        setattr(owner, name, timed)
        self._undo.append((owner, name, fn, had))

    def reset(self):
        for k in self.cpu:
            self.cpu[k] = 0.0

    def shares(self, total: float) -> str:
        rest = total - sum(self.cpu.values())
        return " ".join(f"{100 * v / max(total, 1e-9):3.0f}" for v in [*self.cpu.values(), rest])

    def close(self):
        for owner, name, fn, had in reversed(self._undo):
            if had:
                setattr(owner, name, fn)
            else:
                delattr(owner, name)


def _study_shares(per_cpu, per_ai, sizes) -> None:
    """Where the study's CPU time goes: each mode's share (dt1 at tau 1..5 as "delay"), by size."""
    rows = [(mode, (mode,), 1) for mode in MODES] + [("delay", ("dt1@tau3",), len(PAPER_TAUS))]
    total = {k: sum(w * _fit(sizes, [per_cpu[(m, n)] for n in sizes])(s) for m in ms for s in PAPER_SIZES)
             for k, ms, w in rows}
    all_cpu = sum(total.values())
    print(f"\nstudy CPU by mode (fitted over n = 10..100; {all_cpu / 60:.1f} CPU-min): "
          + ", ".join(f"{k} {100 * v / all_cpu:.0f} %" for k, v in total.items()))
    for k, ms, w in rows:
        f_cpu = _fit(sizes, [per_cpu[(ms[0], n)] for n in sizes])
        f_ai = _fit(sizes, [per_ai[(ms[0], n)] for n in sizes])
        print(f"  {k:<6} " + " ".join(f"n{s}: {f_ai(s) / max(f_cpu(s), 1e-9) / 1e6:.2f}M" for s in PAPER_SIZES)
              + "  (CPU agent-it/s per worker)")


def _loop(a, mission, sizes, runs, reps, base_runs, kw) -> None:
    """The plain per-agent loop of dt1 against the batch engine on the same runs."""
    from gcs_mec.batch.engine import run_batch
    from baseline_loop import _planner, run_dt1_loop

    planner = _planner(mission)
    n0 = sizes[0]
    sec_loop, rows_loop = _timed(lambda: (planner._cache.clear(), run_dt1_loop(mission, n0, base_runs, a.seed, planner=planner))[1],
                                 1 if a.quick else 2)
    ai_loop = _agent_iters(rows_loop, n0) / sec_loop
    sec_b, rows_b = _timed(lambda: run_batch(mission, "dt1", n0, 0, range(base_runs), a.seed, **kw), reps, mission)
    ai_b_same = _agent_iters(rows_b, n0) / sec_b
    sec_e, rows_e = _timed(lambda: run_batch(mission, "dt1", n0, 0, range(runs), a.seed, **kw), reps, mission)
    ai_b = _agent_iters(rows_e, n0) / sec_e
    print(f"\nplain loop dt1 n={n0}: {base_runs} runs in {sec_loop:.2f} s, {ai_loop:.0f} agent-it/s, "
          f"{sec_loop / base_runs * PAPER_RUNS:.0f} s per 300 runs; "
          f"median iterations {np.median([r['iterations'] for r in rows_loop]):.0f}")
    print(f"batch engine dt1 n={n0}: {ai_b_same:.0f} agent-it/s at {base_runs} runs, {ai_b:.0f} at {runs} runs; "
          f"median iterations {np.median([r['iterations'] for r in rows_e]):.0f}")
    print(f"speed-up vs loop: {ai_b_same / ai_loop:.1f}x (same runs), {ai_b / ai_loop:.1f}x ({runs} runs; target >= 30x)")


def _study(per_cfg, per_cpu, per_ai, sizes, workers) -> None:
    """Extrapolate the paper study (5 modes + dt1 at tau 1..5, n = 10..100, 300 runs)."""

    def study(table):
        total = 0.0
        for mode in MODES:
            f = _fit(sizes, [table[(mode, n)] for n in sizes])
            total += sum(f(n) for n in PAPER_SIZES)
        f_tau = _fit(sizes, [table[("dt1@tau3", n)] for n in sizes])
        return total + len(PAPER_TAUS) * sum(f_tau(n) for n in PAPER_SIZES)

    n_cfg = len(MODES) * len(PAPER_SIZES) + len(PAPER_TAUS) * len(PAPER_SIZES)
    total, cpu = study(per_cfg), study(per_cpu)
    ai = study(per_ai)
    w = max(workers, 1)
    print(f"\npaper study: {n_cfg} configs x {PAPER_RUNS} runs: {total / 60:.1f} min of single-process wall time, "
          f"~{total / w / 60:.1f} min on {w} worker(s) (ideal split; target <= 15 min); "
          f"from CPU time (unloaded cores): {cpu / 60:.1f} CPU-min, ~{cpu / w / 60:.1f} min on {w} worker(s); "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"paper study: {ai:.3g} agent-iterations: {ai / total * w / 1e6:.2f} M agent-it/s on {w} worker(s) from wall, "
          f"{ai / cpu * w / 1e6:.2f} M from CPU time (target >= 2 M)")


if __name__ == "__main__":
    raise SystemExit(main())
