"""`workbench bench postprocess`: what the pipeline's post-processing stage costs, split and profiled.

For each case (problem, representation, metric; seed 0, an iteration cap so that the planner's output is exactly
repeatable, a budget far away) `workbench.motion.plan` runs as the pipeline runs it, and its `timings['postprocess']`
(wall seconds: post-processing, the independent verification, the configurations and the lengths) is recorded.
During that same call the three functions the stage consists of (`postprocess`, `verify_path`, `induced_lengths`, as
`workbench.motion` names them) are wrapped to record the CPU seconds (`time.process_time`) of each, which other
load on the machine changes little. With `profile`, the stage is then replayed under cProfile on the captured
inputs (the planner's candidates and a copy of the generator, so the replay computes the same path) and the
functions with the largest own time are listed. The load average is recorded before and after. The process is
warmed up first (`workbench.motion.warm_up`, as the browser's worker and the sweeps' trials are), so that no case
pays numba's cache loads on its clock.
"""

from __future__ import annotations

import copy
import cProfile
import io
import os
import pstats
import subprocess
import time
from contextlib import contextmanager

import numpy as np

from workbench.geometry.names import REPRESENTATIONS

CASES = (("M->T", "explicit", "euclidean"), ("B->T", "explicit", "euclidean"), ("B->M", "explicit", "euclidean"),
         ("M->T", "implicit", "euclidean"), ("B->T", "implicit", "euclidean"), ("B->M", "implicit", "euclidean"),
         ("B->M", "explicit", "kinetic"))


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=os.path.dirname(__file__), check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


@contextmanager
def _wrapped(module, names: tuple[str, ...], cpu: dict, captured: dict):
    """Replace module.<name> for each name by a wrapper that adds its CPU seconds to cpu[name] (and captures the
    first call's arguments, the generator deep-copied before the call); restored on exit."""
    saved = {name: getattr(module, name) for name in names}

    def wrap(name, fn):
        def inner(*args, **kwargs):
            if name not in captured:
                captured[name] = tuple(copy.deepcopy(a) if isinstance(a, np.random.Generator) else a for a in args)
            t0 = time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                cpu[name] = cpu.get(name, 0.0) + time.process_time() - t0
        return inner

    try:
        for name, fn in saved.items():
            setattr(module, name, wrap(name, fn))
        yield
    finally:
        for name, fn in saved.items():
            setattr(module, name, fn)


def _profile(captured: dict, manifold, collision, top: int) -> dict:
    """Replay the stage on the captured inputs under cProfile: cumulative seconds of its three parts and the `top`
    functions by own time."""
    from workbench.geometry.paths import induced_lengths
    from workbench.planning.postprocess import postprocess
    from workbench.planning.verify import verify_path

    space, candidates, rng = captured["postprocess"]
    prof = cProfile.Profile()
    prof.enable()
    path = postprocess(space, candidates, copy.deepcopy(rng))
    verify_path(manifold, collision, path)
    manifold.configurations(path)
    induced_lengths(manifold, path)
    prof.disable()
    stats = pstats.Stats(prof, stream=io.StringIO())
    parts = {}
    for (filename, _, func), (_, _, _, ct, _) in stats.stats.items():
        if func in ("postprocess", "verify_path", "induced_lengths") and "workbench" in filename:
            parts[func] = round(ct, 4)
    rows = sorted(stats.stats.items(), key=lambda kv: -kv[1][2])[:top]
    functions = [{"function": f"{os.path.basename(fn)}:{line}({func})", "calls": int(nc), "tottime": round(tt, 4),
                  "cumtime": round(ct, 4)} for (fn, line, func), (_, nc, tt, ct, _) in rows]
    total = sum(v[2] for v in stats.stats.values())
    return {"cumulative_s": parts, "total_s": round(total, 4), "top_by_own_time": functions}


def run(cases=CASES, seed: int = 0, max_iterations: int = 6000, profile: bool = True, top: int = 25,
        progress=None, scene: str | None = None) -> dict:
    """One record per case: the pipeline's `timings['postprocess']`, the CPU split, the lengths and the
    verification, optionally the profile; and the median of `postprocess_s` per representation and overall."""
    import workbench.motion as motion
    from workbench.planning.request import PlanRequest
    from workbench.workspace import Workspace

    ws = Workspace.load(scene)
    motion.warm_up(ws)
    load_before = os.getloadavg()
    records = []
    for problem, rep, metric in cases:
        start, goal = problem.split("->")
        cpu: dict[str, float] = {}
        captured: dict = {}
        request = PlanRequest(start, goal, rep, metric, budget=600.0, seed=seed, max_iterations=max_iterations,
                              scene_path=scene)
        with _wrapped(motion, ("postprocess", "verify_path", "induced_lengths"), cpu, captured):
            m = motion.plan(request, ws)
        record = {"problem": problem, "representation": rep, "metric": metric, "seed": seed,
                  "max_iterations": max_iterations, "success": bool(m.success), "verification": m.verification,
                  "plan_s": round(m.planning_time, 4), "postprocess_s": round(m.postprocess_time, 4),
                  "cpu_s": {k: round(v, 4) for k, v in cpu.items()},
                  "cpu_total_s": round(sum(cpu.values()), 4),
                  "raw_cost": float(m.raw_cost), "cost": float(m.cost),
                  "lengths": {k: float(v) for k, v in m.lengths.items()}, "vertices": len(m.path),
                  "candidates": len(captured["postprocess"][1]) if "postprocess" in captured else 0}
        if profile and "postprocess" in captured:
            geo = ws.geometry(rep, metric)
            record["profile"] = _profile(captured, geo.manifold, ws.collision, top)
        records.append(record)
        if progress:
            progress(record)
    load_after = os.getloadavg()
    out = {"commit": _commit(), "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
           "load_average_before": [round(x, 2) for x in load_before],
           "load_average_after": [round(x, 2) for x in load_after], "records": records}
    groups = {rep: [r for r in records if r["representation"] == rep and r["metric"] == "euclidean"]
              for rep in REPRESENTATIONS}  # each representation's Euclidean cases, then every case
    for key, chosen in (*groups.items(), ("all", records)):
        if chosen:
            out[f"median_postprocess_s_{key}"] = round(float(np.median([r["postprocess_s"] for r in chosen])), 4)
            out[f"median_cpu_s_{key}"] = round(float(np.median([r["cpu_total_s"] for r in chosen])), 4)
    return out


def format_table(result: dict) -> str:
    lines = [f"{'problem':6} {'repr':8} {'metric':9} {'wall s':>7} {'cpu s':>6} {'post':>6} {'verify':>6} "
             f"{'lengths':>7} {'euclid':>8} {'kinetic':>8}  verification"]
    for r in result["records"]:
        c = r["cpu_s"]
        lines.append(f"{r['problem']:6} {r['representation']:8} {r['metric']:9} {r['postprocess_s']:7.3f} "
                     f"{r['cpu_total_s']:6.3f} {c.get('postprocess', 0):6.3f} {c.get('verify_path', 0):6.3f} "
                     f"{c.get('induced_lengths', 0):7.3f} {r['lengths'].get('euclidean', np.nan):8.4f} "
                     f"{r['lengths'].get('kinetic', np.nan):8.4f}  {r['verification']}")
    for key in ("explicit", "implicit", "all"):
        if f"median_postprocess_s_{key}" in result:
            lines.append(f"median {key}: {result[f'median_postprocess_s_{key}']:.3f} s wall, "
                         f"{result[f'median_cpu_s_{key}']:.3f} s CPU")
    lines.append(f"load average before {result['load_average_before']}, after {result['load_average_after']}")
    return "\n".join(lines)


def command(args) -> int:
    """`workbench bench postprocess`: run, print the table, write (or, with --label, merge into) the JSON file."""
    import json
    import sys
    from pathlib import Path

    from workbench.scene import atomic_write_text

    cases = CASES if not args.cases else tuple(tuple(c.split(":")) for c in args.cases.split(","))

    def progress(r: dict) -> None:
        print(f"{r['problem']} {r['representation']} {r['metric']}: {r['postprocess_s']:.3f} s "
              f"({r['verification']})", file=sys.stderr, flush=True)

    result = run(cases, seed=args.seed, max_iterations=args.max_iterations, profile=not args.no_profile,
                 progress=progress, scene=args.scene)
    print(format_table(result))
    if args.json:
        target = Path(args.json)
        data = result
        if args.label:
            data = json.loads(target.read_text()) if target.exists() else {}
            data[args.label] = result
        target.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(target, json.dumps(data, indent=2) + "\n")
        print(f"wrote {target}")
    return 0 if all(r["success"] for r in result["records"]) else 1
