"""Command line: `workbench check equivalence | bench kernels | scene resolve | scene check`.

Errors of the WorkbenchError family are printed without a traceback and exit with status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from pathlib import Path

from workbench.bench.sweep import OTHER_CODE
from workbench.errors import SmoothingError, WorkbenchError
from workbench.geometry.names import METRICS, REPRESENTATIONS
from workbench.planning import DEFAULT_RESTARTS


def _progress_bar(desc: str):
    from tqdm import tqdm

    bar = tqdm(total=100, desc=desc, bar_format="{l_bar}{bar}| {elapsed}", file=sys.stderr)

    def update(fraction: float, message: str) -> None:
        bar.n = int(100 * fraction)
        bar.set_postfix_str(message)
        bar.refresh()

    return bar, update


def _write_json(path: str | None, data: dict) -> None:
    if path:
        from workbench.scene import atomic_write_text

        target = Path(path)
        target.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(target, json.dumps(data, indent=2) + "\n")
        print(f"wrote {target}")


def cmd_check_equivalence(args: argparse.Namespace) -> int:
    from workbench.bench import equivalence
    from workbench.workspace import Workspace

    ws = Workspace.load(args.scene)
    bar, update = _progress_bar("equivalence")
    result = equivalence.run(ws, seed=args.seed, samples=args.samples, progress=update)
    bar.close()
    print(equivalence.format_table(result))
    _write_json(args.json, result)
    return 0 if result["max_relative_difference"] <= 1e-6 else 1


def cmd_bench_first_solutions(args: argparse.Namespace) -> int:
    from workbench.bench import first_solutions
    from workbench.workspace import Workspace

    result = first_solutions.run(Workspace.load(args.scene), args.seeds)
    print(first_solutions.format_table(result))
    _write_json(args.json, result)
    return 0


def cmd_bench_kernels(args: argparse.Namespace) -> int:
    from workbench.bench import kernels
    from workbench.workspace import Workspace

    ws = Workspace.load(args.scene)
    result = kernels.run(ws, repeats=args.repeats, seed=args.seed)
    print(kernels.format_table(result, kernels.TARGETS))
    _write_json(args.json, result)
    return 0


def cmd_plan(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from workbench.jobs import Job, pipeline_task
    from workbench.planning.request import PlanRequest

    request = PlanRequest(args.start, args.goal, args.repr, args.metric, args.budget, args.seed,
                          postprocess=not args.no_postprocess, max_iterations=args.max_iterations,
                          scene_path=args.scene, restarts=args.restarts)
    request.validate()
    target = _session_target(args.out, args.force) if args.out else None  # refuse a bad --out before planning
    from workbench.workspace import Workspace, check_scene

    ws = Workspace.load(args.scene)
    check_scene(ws)
    job = Job(request, task=pipeline_task, args=(request, args.smooth, args.smooth)).start()
    bar = tqdm(total=round(args.budget, 1), desc=f"{args.start}->{args.goal} {args.repr}/{args.metric}",
               bar_format="{l_bar}{bar}| {n:.1f}/{total} s {postfix}", file=sys.stderr)
    try:
        shown = None
        while (result := job.poll()) is None:
            p = job.progress
            cost = "none yet" if p.best_cost == float("inf") else f"{p.best_cost:.3f}"
            run = f", run {p.extra['run'] + 1}/{p.extra.get('runs', request.restarts)}" if "run" in p.extra else ""
            stage = {"postprocess": " (post-processing)", "smoothing": " (smoothing)", "retiming": " (retiming)"}
            state = (min(round(p.elapsed, 1), bar.total), f"best {cost}, {p.iterations} it{run}"
                     + stage.get(p.stage, ""))
            if state != shown:
                bar.n = state[0]
                bar.set_postfix_str(state[1], refresh=False)
                bar.refresh()
                shown = state
            time.sleep(0.1)
    except KeyboardInterrupt:
        job.cancel()
        result = job.wait(timeout=10) or job.poll()
    finally:
        bar.close()
    if not result.ok:
        print(f"error: {result.error}", file=sys.stderr)
        return 2
    motion = result.motion
    planned = motion.planned or motion
    print(f"success: {planned.success} ({planned.message})")
    if planned.iterations:
        print(f"first solution: {planned.first_solution_time:.3f} s, iterations: {planned.iterations}, "
              f"planning {planned.planning_time:.2f} s, post-processing {planned.postprocess_time:.2f} s")
    if not planned.success:
        return 1
    print(f"length under the planning metric ({args.metric}): raw {planned.raw_cost:.4f}, final {planned.cost:.4f}")
    print(f"induced lengths: euclidean {planned.lengths['euclidean']:.4f} rad, "
          f"kinetic {planned.lengths['kinetic']:.4f} sqrt(kg) m")
    print(f"verification: {planned.verification}")
    from workbench.session import save_session, session_from_motions

    motions, code = [planned], 0
    if args.smooth:
        if motion.smoothed and motion.trajectory is not None:
            motions.append(motion)
            print(f"{motion.message} in {motion.timings['smooth']:.2f} s: induced lengths euclidean "
                  f"{motion.lengths['euclidean']:.4f}, kinetic {motion.lengths['kinetic']:.4f}; retimed duration "
                  f"{motion.duration:.2f} s")
        else:
            why = "; ".join(motion.notes) or "the smoothed motion could not be retimed"
            print(f"error: {why}" + ("; saving the planned motion only" if target else ""), file=sys.stderr)
            code = 1
    if target is not None:
        _session_target(args.out, args.force)  # still free (another run may have written it meanwhile)
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise WorkbenchError(f"--out {args.out}: cannot create folder {target.parent} "
                                 f"({exc.strerror or exc})") from exc
        session = session_from_motions(motions, ws.scene, name=target.stem)
        print(f"wrote {save_session(session, target.parent)}")
    return code


def _session_target(out: str, force: bool) -> Path:
    """The session JSON that `--out` names, checked before any work: FOLDER/NAME.json with NAME of A-Z a-z 0-9 _ -,
    not an existing session unless `force`."""
    from workbench.session import check_name

    target = Path(out)
    if target.suffix != ".json":
        raise WorkbenchError(f"--out {out}: a session is saved as NAME.json (with NAME.npz beside it); give a path "
                             f"ending in .json, e.g. --out {target.with_suffix('.json').name}")
    check_name(target.stem, "--out file name (before .json)")
    if target.is_dir():
        raise WorkbenchError(f"--out {out} is a folder; give FOLDER/NAME.json")
    if not force and (target.exists() or target.with_suffix(".npz").exists()):
        raise WorkbenchError(f"--out {out}: a session of that name already exists; choose another name, or add "
                             "--force to overwrite it")
    return target


def cmd_smooth(args: argparse.Namespace) -> int:
    from workbench.motion import retime_motion, smooth_motion
    from workbench.session import load_session, motions_from_session, save_session, with_motion
    from workbench.workspace import Workspace, check_scene

    path = Path(args.session)
    ws = Workspace.load(args.scene)
    check_scene(ws)
    session = load_session(path, scene=ws.scene)
    planned = next((m for m in motions_from_session(session, ws) if m.label == "planned"), None)
    if planned is None:
        raise WorkbenchError(f"{path}: the session has no 'planned' motion to smooth")
    try:
        smoothed = retime_motion(ws, smooth_motion(ws, planned))
    except WorkbenchError as exc:
        raise SmoothingError(f"{exc}; nothing was saved: plan again (another --seed, a larger --budget) and smooth "
                             "that") from exc
    print(f"{smoothed.message} in {smoothed.timings['smooth']:.2f} s")
    print(f"induced lengths: euclidean {smoothed.lengths['euclidean']:.4f}, kinetic "
          f"{smoothed.lengths['kinetic']:.4f}; retimed duration {smoothed.duration:.2f} s")
    session = with_motion(session, smoothed)
    session.name = path.stem
    print(f"wrote {save_session(session, path.parent)}")
    return 0


def cmd_bench_planning(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from workbench.bench import planning

    bar = tqdm(desc="planning trials", file=sys.stderr)

    def progress(done: int, total: int, record: dict) -> None:
        bar.total = total
        bar.update(1)
        bar.set_postfix_str(f"{record['variant']} {record['problem']} {'ok' if record.get('success') else 'FAIL'}")

    results = Path(args.results or f"bench-planning-{args.trials}x{args.budget:g}s.jsonl")
    _note_resume(results, "--results", args.other_code)
    problems = None if args.problems is None else [p.strip() for p in args.problems.split(",") if p.strip()]
    records = planning.run(args.trials, args.budget, results, workers=args.workers, peers=not args.no_peers,
                           progress=progress, planners_from=args.planners_from, problems=problems,
                           variants=not args.no_variants, other_code=args.other_code)
    bar.close()
    summary = planning.aggregate(records)
    print(planning.format_tables(summary))
    _write_json(args.json, {**summary, "trials": args.trials, "budget": args.budget, "records": records,
                            "finished": planning.timestamp()})
    return 0


def cmd_bench_peers_evidence(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from workbench.bench import planning

    if args.from_json:
        try:
            cells = planning.zero_cells(json.loads(Path(args.from_json).read_text(encoding="utf-8")))
        except (OSError, ValueError, KeyError) as exc:
            raise WorkbenchError(f"cannot read a bench planning summary from {args.from_json}: {exc}") from exc
    else:
        names = planning.PEER_NAMES if args.peers is None else [p.strip() for p in args.peers.split(",") if p.strip()]
        problems = planning.problem_names(None if args.problems is None else
                                          [p.strip() for p in args.problems.split(",") if p.strip()])
        cells = {name: problems for name in names}
    bar = tqdm(desc="evidence tasks", file=sys.stderr)

    def progress(done: int, total: int, record: dict) -> None:
        bar.total = total
        bar.update(1)

    results = Path(args.results or "bench-peers-evidence.jsonl")
    _note_resume(results, "--results", args.other_code)
    result = planning.evidence(cells, args.trials, args.budget, results, max_iterations=args.max_iterations,
                               samples=args.samples, workers=args.workers, progress=progress,
                               other_code=args.other_code)
    bar.close()
    print(planning.format_evidence(result))
    _write_json(args.json, {**result, "finished": planning.timestamp()})
    return 0


def _note_resume(results: Path, option: str, other_code: str = "refuse") -> None:
    """Say on stderr that a sweep resumes: which records already in `results` are kept, not measured again (those
    of this code; those of other code too with `other_code` "keep"), and which are measured again (other code's,
    with "remeasure"). With "refuse" and records of other code the sweep itself stops with its message."""
    from workbench.bench.sweep import resume_counts

    same, other = resume_counts(results)
    parts = [f"its {same} finished records of this code are kept, not measured again"] if same else []
    if other and other_code == "keep":
        parts.append(f"its {other} records of other code are kept too (--other-code keep)")
    elif other and other_code == "remeasure":
        parts.append(f"its {other} records of other code are measured again (--other-code remeasure)")
    if parts:
        print(f"resuming {results}: {', and '.join(parts)} (delete the file or give another {option} to measure "
              "everything at this commit)", file=sys.stderr)


def cmd_bench_paper(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from workbench.bench import paper

    if args.quick:  # a smoke run of the whole protocol: 2 trials of the two quick problems, 1 s budgets
        todo = paper.trials_for(2, 1.0, problems=("M->T", "T->M"), scene_path=args.scene)
    else:
        todo = paper.trials_for(args.trials, args.budget, scene_path=args.scene)
    out_dir = Path(args.out or ("bench-paper-quick" if args.quick else "bench-paper"))
    out_dir.mkdir(parents=True, exist_ok=True)
    _note_resume(out_dir / "results.jsonl", "--out", args.other_code)
    bar = tqdm(desc="paper trials", unit="trial", file=sys.stderr)

    def progress(done: int, total: int, record: dict) -> None:
        bar.total = total
        bar.update(1)
        bar.set_postfix_str(f"{record['problem']} #{record['trial']}")

    records = paper.run(todo, out_dir, workers=args.workers, executor=args.executor, progress=progress,
                        other_code=args.other_code)
    bar.close()
    print(paper.report(out_dir, records))
    print(f"wrote {out_dir / 'tables.md'}, {out_dir / 'summary.json'}, plots and {out_dir / 'results.jsonl'}")
    return 0


def cmd_bench_smoothing(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from workbench.bench import paper

    out_dir = Path(args.out or "bench-smoothing")
    out_dir.mkdir(parents=True, exist_ok=True)
    bar = tqdm(desc="smoothing trials", unit="trial", file=sys.stderr)

    def progress(done: int, total: int, record: dict) -> None:
        bar.total = total
        bar.update(1)

    _note_resume(out_dir / "results.jsonl", "--out", args.other_code)
    records = paper.run(paper.trials_for(args.trials, args.budget, scene_path=args.scene), out_dir,
                        workers=args.workers, progress=progress, other_code=args.other_code)
    bar.close()
    summary = paper.smoothing_summary(records)
    print(paper.format_markdown(paper.aggregate(records)))
    print("median solve time per objective (s): " + ", ".join(
        f"{o} {v:.2f}" if v is not None else f"{o} -" for o, v in summary["median_solve_s"].items()))
    _write_json(args.json, summary)
    return 0


def cmd_bench_scaling(args: argparse.Namespace) -> int:
    from workbench.bench import scaling

    executors = ("local", "ray") if args.executor == "both" else (args.executor,)

    def progress(executor: str, workers: int, wall: float) -> None:
        print(f"{executor} with {workers} worker(s): {wall:.1f} s", file=sys.stderr, flush=True)

    summary = scaling.measure((1, args.workers), executors, args.tasks, args.max_iterations, progress=progress)
    print(scaling.format_table(summary))
    _write_json(args.json, summary)
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from workbench.hardware import cmd_export as run

    return run(args.session, args.out, force=args.force)


def cmd_validate(args: argparse.Namespace) -> int:
    from workbench.hardware import cmd_validate as run

    return run(args.path, scene=args.scene)


def cmd_serve(args: argparse.Namespace) -> int:
    from workbench.app.server import serve

    serve(args.scene, args.host, args.port, allow_origin=args.allow_origin,
          low_graphics=True if args.low_graphics else None)
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from workbench.app.replay import replay

    replay(args.session, args.host, args.port)
    return 0


def cmd_scene_resolve(args: argparse.Namespace) -> int:
    from workbench.resolve import resolve_scene
    from workbench.scene import load_scene, write_resolved

    scene = load_scene(args.scene)
    bar, update = _progress_bar("resolve")
    resolved = resolve_scene(scene, grid=args.grid, progress=update)
    bar.close()
    for r in resolved.values():
        print(f"{r.compartment}: clearance {r.clearance * 100:.1f} cm, limit margin {r.limit_margin:.3f} rad, "
              f"singularity {r.singularity:.3f} m, |h| {r.constraint_residual:.1e}")
    if args.dry_run:
        return 0
    write_resolved(scene, {k: r.q for k, r in resolved.items()})
    print(f"wrote resolved configurations to {scene.path}")
    return 0


def cmd_scene_check(args: argparse.Namespace) -> int:
    from workbench.bench.scene_report import report
    from workbench.workspace import Workspace, check_scene

    ws = Workspace.load(args.scene)
    check_scene(ws)
    text, ok = report(ws)
    print(text)
    return 0 if ok else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="workbench", description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default=None, help="scene file (default: scenes/bimanual_shelf.toml)")
    sub = parser.add_subparsers(dest="command", required=True)

    check = sub.add_parser("check", help="numerical checks of the paper's claims").add_subparsers(
        dest="what", required=True)
    eq = check.add_parser("equivalence", help="Table I: explicit vs implicit induced lengths (Theorem 1)")
    eq.add_argument("--json", help="write the result as JSON to this file")
    eq.add_argument("--seed", type=int, default=0)
    eq.add_argument("--samples", type=int, default=10_000, help="chart points for the eigenvalue ratio")
    eq.set_defaults(func=cmd_check_equivalence)

    bench = sub.add_parser("bench", help="benchmarks").add_subparsers(dest="what", required=True)
    kern = bench.add_parser("kernels", help="median time per call of the geometry kernels")
    kern.add_argument("--json", help="write the result as JSON to this file")
    kern.add_argument("--repeats", type=int, default=2000)
    kern.add_argument("--seed", type=int, default=0)
    kern.set_defaults(func=cmd_bench_kernels)
    bfs = bench.add_parser("first-solutions", help="G-RRT* to its first solution: compiled greedy phase vs Python")
    bfs.add_argument("--seeds", type=int, default=30, help="seeds per problem")
    bfs.add_argument("--json", help="write the result as JSON to this file")
    bfs.set_defaults(func=cmd_bench_first_solutions)

    plan = sub.add_parser("plan", help="plan one problem with G-RRT* (in a worker process)")
    plan.add_argument("--start", required=True, help="a compartment of the scene (B, M, T in the shipped one)")
    plan.add_argument("--goal", required=True, help="a compartment of the scene")
    plan.add_argument("--repr", default="explicit", choices=REPRESENTATIONS)
    plan.add_argument("--metric", default="euclidean", choices=METRICS)
    plan.add_argument("--budget", type=float, default=10.0, help="anytime budget (s)")
    plan.add_argument("--seed", type=int, default=0)
    plan.add_argument("--max-iterations", type=int, default=None, help="stop after this many iterations")
    plan.add_argument("--restarts", type=int, default=DEFAULT_RESTARTS,
                      help="independent planner runs sharing the budget; post-processing keeps the best route")
    plan.add_argument("--no-postprocess", action="store_true", help="skip shortcutting and smoothing")
    plan.add_argument("--out", help="save the result as a session (FILE.json, with FILE.npz beside it)")
    plan.add_argument("--smooth", action="store_true", help="then SCP-smooth under the metric and retime")
    plan.add_argument("--force", action="store_true", help="overwrite an existing session named by --out")
    plan.set_defaults(func=cmd_plan)

    bp = bench.add_parser("planning", help="Table II planning rows and OMPL peers")
    bp.add_argument("--trials", type=int, default=20)
    bp.add_argument("--budget", type=float, default=10.0)
    bp.add_argument("--workers", type=int, default=1, help="parallel worker processes (timings compete for cores)")
    bp.add_argument("--no-peers", action="store_true", help="skip the OMPL peers")
    bp.add_argument("--no-variants", action="store_true", help="run only the OMPL peers (no ratios)")
    bp.add_argument("--json", help="write results (and every trial record) as JSON to this file")
    bp.add_argument("--results", help="JSON-lines file of finished trials (resumed on rerun)")
    bp.add_argument("--planners-from", metavar="DIR",
                    help="take the five variants' runs from a `bench paper` output directory (same pipeline) and "
                         "run only the OMPL peers here")
    bp.add_argument("--problems", default=None, metavar="LIST",
                    help='comma-separated problems to run, e.g. "M->T" or "B->M,M->T" (default: all six)')
    bp.add_argument("--other-code", choices=OTHER_CODE, default="refuse",
                    help="what to do with records in the results file measured by other code (default: refuse to "
                         "resume; keep them; remeasure them)")
    bp.set_defaults(func=cmd_bench_planning)

    bpe = bench.add_parser("peers-evidence", help="OMPL peers that score zero: runs without the shelf, samplers")
    bpe.add_argument("--from", dest="from_json", metavar="FILE",
                     help="a `bench planning --json` file: examine its peers that score zero on some problem")
    bpe.add_argument("--peers", default=None, metavar="LIST", help="comma-separated peers (without --from)")
    bpe.add_argument("--problems", default=None, metavar="LIST", help="comma-separated problems (without --from)")
    bpe.add_argument("--trials", type=int, default=3)
    bpe.add_argument("--budget", type=float, default=5.0)
    bpe.add_argument("--max-iterations", type=int, default=None, help="also stop each run after this many")
    bpe.add_argument("--samples", type=int, default=200, help="sampler draws per space")
    bpe.add_argument("--workers", type=int, default=1)
    bpe.add_argument("--results", help="JSON-lines file of finished tasks (resumed on rerun)")
    bpe.add_argument("--json", help="write the evidence as JSON to this file")
    bpe.add_argument("--other-code", choices=OTHER_CODE, default="refuse",
                     help="what to do with records in the results file measured by other code (default: refuse to "
                          "resume; keep them; remeasure them)")
    bpe.set_defaults(func=cmd_bench_peers_evidence)

    bpp = bench.add_parser("paper", help="the paper's Tables I-IV as a resumable sweep")
    bpp.add_argument("--trials", type=int, default=50)
    bpp.add_argument("--budget", type=float, default=10.0)
    bpp.add_argument("--workers", type=int, default=None, help="parallel workers (default: all cores)")
    bpp.add_argument("--executor", choices=["local", "ray"], default="local")
    bpp.add_argument("--out", help="output folder (results.jsonl is resumed on rerun)")
    bpp.add_argument("--quick", action="store_true", help="smoke run: 2 trials of M->T and T->M, 1 s budgets")
    bpp.add_argument("--other-code", choices=OTHER_CODE, default="refuse",
                     help="what to do with records in the results file measured by other code (default: refuse to "
                          "resume; keep them; remeasure them)")
    bpp.set_defaults(func=cmd_bench_paper)

    bs = bench.add_parser("smoothing", help="the smoother on planner seeds: Tables II (optimizer rows), III, IV")
    bs.add_argument("--trials", type=int, default=20)
    bs.add_argument("--budget", type=float, default=10.0, help="planner budget for the seeds (s)")
    bs.add_argument("--workers", type=int, default=None)
    bs.add_argument("--out", help="output folder (results.jsonl is resumed on rerun)")
    bs.add_argument("--json", help="write the summary as JSON to this file")
    bs.add_argument("--other-code", choices=OTHER_CODE, default="refuse",
                    help="what to do with records in the results file measured by other code (default: refuse to "
                         "resume; keep them; remeasure them)")
    bs.set_defaults(func=cmd_bench_smoothing)

    bsc = bench.add_parser("scaling", help="wall time of a fixed sweep with 1 and N workers, local and Ray")
    bsc.add_argument("--workers", type=int, default=2, help="the larger worker count (default 2)")
    bsc.add_argument("--tasks", type=int, default=6, help="paper trials in the fixed sweep")
    bsc.add_argument("--max-iterations", type=int, default=4000, help="the planner's iteration cap per trial")
    bsc.add_argument("--executor", choices=["local", "ray", "both"], default="both")
    bsc.add_argument("--json", help="write the measurement as JSON to this file")
    bsc.set_defaults(func=cmd_bench_scaling)

    bpo = bench.add_parser("postprocess", help="post-processing + verification + lengths per case, CPU split, profile")
    bpo.add_argument("--json", help="write the result as JSON to this file")
    bpo.add_argument("--label", help="merge the result into the JSON file under this key (e.g. before, after)")
    bpo.add_argument("--cases", default=None, help='comma-separated PROBLEM:REPR:METRIC ("M->T:explicit:euclidean")')
    bpo.add_argument("--seed", type=int, default=0)
    bpo.add_argument("--max-iterations", type=int, default=6000)
    bpo.add_argument("--no-profile", action="store_true", help="skip the cProfile replay of each case")
    bpo.set_defaults(func=lambda args: __import__("workbench.bench.postprocess", fromlist=["command"]).command(args))

    sv = sub.add_parser("serve", help="the browser workbench (binds to loopback unless --host says otherwise)")
    sv.add_argument("--host", default="127.0.0.1")
    sv.add_argument("--port", type=int, default=8080)
    sv.add_argument("--low-graphics", action="store_true",
                    help="no shadows, no environment map, an ambient light: for browsers without a GPU")
    sv.add_argument("--allow-origin", action="append", default=[], metavar="ORIGIN",
                    help="also accept websockets from pages of this origin (e.g. http://myhost:8080); repeatable; "
                         "by default only the workbench's own page (http://127.0.0.1:PORT, http://localhost:PORT)")
    sv.set_defaults(func=cmd_serve)
    rp = sub.add_parser("replay", help="serve a saved session's recording in viser's replay viewer on loopback")
    rp.add_argument("session", help="session JSON file")
    rp.add_argument("--host", default="127.0.0.1")
    rp.add_argument("--port", type=int, default=8081)
    rp.set_defaults(func=cmd_replay)

    sm = sub.add_parser("smooth", help="SCP-smooth a session's planned motion under its metric and retime it")
    sm.add_argument("session", help="session JSON file (rewritten in place, atomically)")
    sm.set_defaults(func=cmd_smooth)

    ex = sub.add_parser("export", help="per-arm 1 kHz trajectories, metadata and a validation report")
    ex.add_argument("session", help="session JSON file")
    ex.add_argument("--out", required=True, help="output folder")
    ex.add_argument("--force", action="store_true", help="overwrite another session's export in --out")
    ex.set_defaults(func=cmd_export)
    va = sub.add_parser("validate", help="re-check a session or an export on its own; non-zero exit on violations")
    va.add_argument("path", help="session JSON file or export folder (checked in the scene named with --scene, "
                                 "default the scene file it was planned on)")
    va.set_defaults(func=cmd_validate)

    scene = sub.add_parser("scene", help="scene files").add_subparsers(dest="what", required=True)
    res = scene.add_parser("resolve", help="recompute each compartment's configuration and store it in the file")
    res.add_argument("--grid", type=int, default=48, help="q7 samples per arm")
    res.add_argument("--dry-run", action="store_true", help="print, do not write the file")
    res.set_defaults(func=cmd_scene_resolve)
    chk = scene.add_parser("check", help="validate a scene and report its problems' difficulty")
    chk.set_defaults(func=cmd_scene_check)
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except WorkbenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return _output_closed()


def _output_closed() -> int:
    """Standard output was closed early (`workbench validate X | head`): say so once, exit 2, no traceback (and
    none at interpreter exit, when Python flushes stdout again)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
    error = WorkbenchError("standard output was closed before everything was written (broken pipe); the result "
                           "was not shown in full: run without `| head`, or write it to a file")
    with contextlib.suppress(OSError):
        print(f"error: {error}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
