"""`workbench bench first-solutions`: how fast G-RRT* finds a first solution, with the compiled greedy phase
(`kernels.greedy`) and with the Python loop alone.

Each case is one (problem, seed) of a representation under the Euclidean metric, planned with `stop_at_first` in
this process; it reports process CPU seconds (less sensitive to other processes on the machine than wall time),
wall seconds and iterations, then medians and 95th percentiles per representation and mode.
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


def run(ws: Workspace, seeds: int, first_seed: int = 1000) -> dict:
    """{representation: {mode: {cases, solved, median/p95 cpu_s, median wall_s, median/p95 iterations}}} over every
    problem of the scene and `seeds` seeds."""
    os.environ.update(SINGLE_THREAD_BLAS)
    out: dict = {"seeds": seeds, "first_seed": first_seed, "problems": [f"{a}->{b}" for a, b in ws.scene.problems]}
    for rep in REPRESENTATIONS:
        out[rep] = {}
        for mode, compiled in MODES.items():
            cpu, wall, its, solved = [], [], [], 0
            for a, b in ws.scene.problems:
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
            out[rep][mode] = {"cases": len(cpu), "solved": solved,
                              "median_cpu_s": float(np.median(cpu)), "p95_cpu_s": float(np.percentile(cpu, 95)),
                              "median_wall_s": float(np.median(wall)), "median_iterations": float(np.median(its)),
                              "p95_iterations": float(np.percentile(its, 95))}
    return out


def format_table(result: dict) -> str:
    lines = ["| representation | mode | solved | median CPU s | p95 CPU s | median wall s | median iterations |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for rep in REPRESENTATIONS:
        for mode, r in result[rep].items():
            lines.append(f"| {rep} | {mode} | {r['solved']}/{r['cases']} | {r['median_cpu_s']:.3f} | "
                         f"{r['p95_cpu_s']:.3f} | {r['median_wall_s']:.3f} | {r['median_iterations']:.0f} |")
    return "\n".join(lines)
