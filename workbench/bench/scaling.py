"""`workbench bench scaling`: wall time of one fixed sweep with 1 and with N workers, on the local pool and on Ray.

The sweep is a set of `bench paper` trials with a fixed amount of work each: every planner stops at an iteration
cap (its time budget is far away), then post-processing, verification, smoothing and retiming run as in the paper
protocol. Fixed work makes the speedup a property of the executor; a time-budgeted sweep would scale by
construction. Each measurement runs in a fresh results directory (nothing is skipped), and its wall time includes
starting the executor (spawning the pool's processes, or `ray.init`).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from workbench.bench.paper import PaperTrial, run

PROBLEMS = ("M->T", "T->M")


def fixed_trials(tasks: int, max_iterations: int) -> list[PaperTrial]:
    """`tasks` paper trials alternating over M->T and T->M, each planning explicit Euclidean with an iteration cap."""
    return [PaperTrial(PROBLEMS[k % 2], k // 2, budget=600.0, max_iterations=max_iterations,
                       planners=("explicit-euclidean",)) for k in range(tasks)]


def measure(workers: tuple[int, ...] = (1, 2), executors: tuple[str, ...] = ("local", "ray"), tasks: int = 6,
            max_iterations: int = 4000, progress=None) -> dict:
    """{executor: {workers: wall time (s)}, speedup per executor (1 worker over the most), and the per-trial
    planner costs of each run, which must agree across runs (same seeds, same iteration caps)}."""
    trials = fixed_trials(tasks, max_iterations)
    wall: dict[str, dict[int, float]] = {}
    costs: dict[str, list] = {}
    for executor in executors:
        wall[executor] = {}
        for n in workers:
            with tempfile.TemporaryDirectory(prefix="workbench-scaling-") as tmp:
                t0 = time.perf_counter()
                records = run(trials, Path(tmp), workers=n, executor=executor)
                wall[executor][n] = time.perf_counter() - t0
            if executor == "ray":
                import ray

                ray.shutdown()  # the next measurement starts Ray with its own worker count
            costs[f"{executor}/{n}"] = [r["planners"]["explicit-euclidean"].get("length_euclidean") for r in records]
            if progress:
                progress(executor, n, wall[executor][n])
    top = max(workers)
    speedup = {e: wall[e][min(workers)] / wall[e][top] for e in wall}
    same = len({tuple(round(c, 9) if c is not None else None for c in v) for v in costs.values()}) == 1
    return {"tasks": tasks, "max_iterations": max_iterations, "wall_s": wall, "speedup": speedup,
            "workers": list(workers), "identical_results": same, "lengths": costs}


def format_table(summary: dict) -> str:
    workers = summary["workers"]
    lines = [f"Fixed sweep: {summary['tasks']} paper trials, explicit Euclidean planner capped at "
             f"{summary['max_iterations']} iterations, then post-processing, smoothing and retiming", "",
             "| executor | " + " | ".join(f"{n} worker{'s' if n > 1 else ''} (s)" for n in workers) + " | speedup |",
             "|---|" + "---:|" * (len(workers) + 1)]
    for executor, per in summary["wall_s"].items():
        lines.append(f"| {executor} | " + " | ".join(f"{per[n]:.1f}" for n in workers)
                     + f" | {summary['speedup'][executor]:.2f} |")
    lines.append("")
    lines.append("identical per-trial results across runs: " + ("yes" if summary["identical_results"] else "NO"))
    return "\n".join(lines)
