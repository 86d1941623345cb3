"""`workbench bench first-solutions`: how fast G-RRT* finds a first solution, with the compiled greedy phase
(`kernels.greedy`) and with the Python loop alone.

Each case is one (problem, seed) of a representation under the Euclidean metric, planned with `stop_at_first` in
this process; it reports process CPU seconds (less sensitive to other processes on the machine than wall time),
wall seconds and iterations, then medians and 95th percentiles per representation and mode, over all problems and
per problem (`per_problem`, with the largest ratio of a problem's 95th percentile to its median: the issue's "p95
within 4x the median" is per problem; the iterations' ratio tells the planner's own spread from the machine's).
"""

from __future__ import annotations

import os
import time

import numpy as np

from workbench.bench.sweep import SINGLE_THREAD_BLAS
from workbench.geometry.names import REPRESENTATIONS
from workbench.planning.grrt import GRRTStar, PlannerSettings
from workbench.planning.space import make_space
from workbench.workspace import Workspace

MODES = {"compiled": PlannerSettings().compiled_greedy_iterations, "python": 0}
MAX_ITERATIONS = 40_000


def _spread(cpu: list[float], its: list[int]) -> dict:
    """Median and 95th percentile of CPU seconds and iterations."""
    return {"median_cpu_s": float(np.median(cpu)), "p95_cpu_s": float(np.percentile(cpu, 95)),
            "median_iterations": float(np.median(its)), "p95_iterations": float(np.percentile(its, 95))}


def run(ws: Workspace, seeds: int, first_seed: int = 1000) -> dict:
    """{representation: {mode: {cases, solved, median/p95 cpu_s, median wall_s, median/p95 iterations, per_problem
    {problem: the same four spreads}, max_p95_ratio_cpu, max_p95_ratio_iterations}}} over every problem of the
    scene and `seeds` seeds."""
    os.environ.update(SINGLE_THREAD_BLAS)
    out: dict = {"seeds": seeds, "first_seed": first_seed, "problems": [f"{a}->{b}" for a, b in ws.scene.problems]}
    for rep in REPRESENTATIONS:
        out[rep] = {}
        for mode, compiled in MODES.items():
            cpu, wall, its, solved, per_problem = [], [], [], 0, {}
            for a, b in ws.scene.problems:
                start = len(cpu)
                space = make_space(ws.geometry(rep, "euclidean"), ws.collision, seed=0)
                x0, x1 = (space.point_of(ws.scene.compartments[c].q) for c in (a, b))
                settings = PlannerSettings(budget=600.0, stop_at_first=True, compiled_greedy_iterations=compiled)
                GRRTStar(space, settings).solve(x0, x1, np.random.default_rng(0), max_iterations=30)  # warm
                for seed in range(first_seed, first_seed + seeds):
                    t, w = time.process_time(), time.perf_counter()
                    r = GRRTStar(space, settings).solve(x0, x1, np.random.default_rng(seed),
                                                        max_iterations=MAX_ITERATIONS)
                    cpu.append(time.process_time() - t)
                    wall.append(time.perf_counter() - w)
                    its.append(r.iterations)
                    solved += bool(r.success)
                per_problem[f"{a}->{b}"] = _spread(cpu[start:], its[start:])
            out[rep][mode] = {"cases": len(cpu), "solved": solved, **_spread(cpu, its),
                              "median_wall_s": float(np.median(wall)), "per_problem": per_problem,
                              "max_p95_ratio_cpu": max(c["p95_cpu_s"] / c["median_cpu_s"]
                                                       for c in per_problem.values()),
                              "max_p95_ratio_iterations": max(c["p95_iterations"] / c["median_iterations"]
                                                              for c in per_problem.values())}
    return out


def format_table(result: dict) -> str:
    lines = ["| representation | mode | solved | median CPU s | p95 CPU s | median wall s | median iterations | "
             "largest p95 / median of a problem, CPU s \\| iterations |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for rep in REPRESENTATIONS:
        for mode, r in result[rep].items():
            lines.append(f"| {rep} | {mode} | {r['solved']}/{r['cases']} | {r['median_cpu_s']:.3f} | "
                         f"{r['p95_cpu_s']:.3f} | {r['median_wall_s']:.3f} | {r['median_iterations']:.0f} | "
                         f"{r['max_p95_ratio_cpu']:.1f} \\| {r['max_p95_ratio_iterations']:.1f} |")
    return "\n".join(lines)
