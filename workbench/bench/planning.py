"""`workbench bench planning`: the paper's planning rows of Table II on our scene, plus OMPL peers.

Five variants (implicit Euclidean and kinetic-energy; explicit flat, Euclidean and kinetic-energy) on the six
problems (or those of `problems`), `trials` seeds each, anytime budget `budget`; each trial runs in a spawned worker
process with single-threaded BLAS, through the same pipeline as `workbench plan` (post-processing, independent
verification, lengths under both induced measures). The OMPL peers (RRTConnect, RRT*, InformedRRT*, BIT*) run on two
spaces (`workbench.planning.ompl_bridge`): `ompl-projected-<Planner>` on OMPL's ProjectedStateSpace over the joints,
set up as OMPL's constrained demos do, then post-processed under the implicit Euclidean geometry;
`ompl-chart-<Planner>` on RealVectorStateSpace(8) over the explicit chart's u with the explicit space's validity and
edge check, then post-processed under the explicit Euclidean geometry; both verified and measured as ours.

Times are medians over all trials of a cell with a failure counted at the budget (so a planner that solves fewer
than half its trials has the budget as its median); lengths are medians over the successes. The ratios are ours
over the best peer's (lowest median) per problem.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from workbench.bench.paper import load_records, ordering_holds
from workbench.bench.sweep import SINGLE_THREAD_BLAS, run_sweep
from workbench.errors import WorkbenchError
from workbench.scene import PROBLEMS

VARIANTS = ("implicit-euclidean", "implicit-kinetic", "explicit-flat", "explicit-euclidean", "explicit-kinetic")
PEERS = ("RRTConnect", "RRTstar", "InformedRRTstar", "BITstar")
PEER_SPACES = ("projected", "chart")
PEER_NAMES = tuple(f"ompl-{space}-{p}" for space in PEER_SPACES for p in PEERS)


@dataclass(frozen=True)
class Trial:
    """One run: `variant` is a VARIANTS or PEER_NAMES entry (`ompl-<space>-<Planner>`); `problem` like 'B->T'."""

    variant: str
    problem: str
    seed: int
    budget: float


def run_trial(trial: Trial) -> dict:
    """Plan one trial in this process; returns a JSON-able record (never raises for planning failures)."""
    os.environ.update(SINGLE_THREAD_BLAS)
    from workbench.workspace import Workspace

    start, goal = trial.problem.split("->")
    ws = Workspace.load()
    record = {"variant": trial.variant, "problem": trial.problem, "seed": trial.seed, "budget": trial.budget}
    try:
        if trial.variant.startswith("ompl-"):
            _, space, name = trial.variant.split("-", 2)
            record.update(_run_peer(ws, name, space, start, goal, trial))
        else:
            from workbench.motion import plan, warm_up
            from workbench.planning.request import PlanRequest

            warm_up(ws)  # a fresh process per trial: numba's cache loads here, not on the trial's clock
            representation, metric = trial.variant.split("-")
            out = plan(PlanRequest(start, goal, representation, metric, trial.budget, trial.seed), ws)
            record.update(success=bool(out.success), first_solution_s=_num(out.first_solution_time),
                          length_euclidean=_num(out.lengths.get("euclidean", math.nan)),
                          length_kinetic=_num(out.lengths.get("kinetic", math.nan)),
                          postprocess_s=_num(out.postprocess_time), iterations=int(out.iterations),
                          message=out.message)
    except WorkbenchError as exc:
        record.update(success=False, message=str(exc))
    return record


def _run_peer(ws, name: str, space_name: str, start: str, goal: str, trial: Trial) -> dict:
    from workbench.geometry.paths import induced_lengths
    from workbench.motion import postprocess_verified
    from workbench.planning.ompl_bridge import run_peer
    from workbench.planning.space import make_space

    qa, qb = ws.scene.compartments[start].q, ws.scene.compartments[goal].q
    peer = run_peer(ws, name, qa, qb, trial.budget, seed=trial.seed, space=space_name)
    if not peer.success:
        return {"success": False, "message": f"{name} ({space_name}): no solution in {trial.budget} s"}
    representation = "implicit" if space_name == "projected" else "explicit"
    space = make_space(ws.geometry(representation, "euclidean"), ws.collision, seed=trial.seed)
    path, check, _ = postprocess_verified(space, ws.collision, [peer.path], peer.path,
                                       np.random.default_rng(trial.seed))
    lengths = induced_lengths(ws.manifold(representation), path)
    return {"success": bool(check.valid), "first_solution_s": _num(peer.first_solution_time),
            "length_euclidean": lengths["euclidean"], "length_kinetic": lengths["kinetic"],
            "message": "solved" if check.valid else check.failure}


def _num(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def problem_names(problems: list[str] | tuple[str, ...] | None = None) -> list[str]:
    """The problems to run: all six ('B->M', ...) or the given ones, checked."""
    every = [f"{a}->{b}" for a, b in PROBLEMS]
    if problems is None:
        return every
    unknown = [p for p in problems if p not in every]
    if unknown or not problems:
        raise WorkbenchError(f"unknown problem(s) {', '.join(unknown) or '(none given)'}; choose from "
                             f"{', '.join(every)}")
    return [p for p in every if p in problems]


def trials(n: int, budget: float, peers: bool, variants: bool = True,
           problems: list[str] | tuple[str, ...] | None = None) -> list[Trial]:
    names = (list(VARIANTS) if variants else []) + (list(PEER_NAMES) if peers else [])
    return [Trial(v, p, seed, budget) for v in names for p in problem_names(problems) for seed in range(n)]


def records_from_paper(paper_records: list[dict], budget: float) -> list[dict]:
    """The planner runs of a `workbench bench paper` sweep (its results.jsonl records) as this module's records.
    Both sweeps plan through the same pipeline (G-RRT*, post-processing, independent verification, both measures),
    so a paper sweep's planner rows are this benchmark's variant rows; only runs at `budget` are taken."""
    out = []
    for r in paper_records:
        if float(r["key"].split("|")[2]) != budget:
            continue
        for variant, rec in r["planners"].items():
            out.append({"variant": variant, "problem": r["problem"], "seed": r["seed"], "budget": budget,
                        **{k: rec.get(k) for k in ("success", "first_solution_s", "length_euclidean",
                                                   "length_kinetic", "message")}})
    return out


def trial_key(t: Trial) -> str:
    return f"{t.variant}|{t.problem}|{t.seed}|{t.budget}"


def run(n: int, budget: float, results: Path, workers: int = 1, peers: bool = True,
        progress: Callable[[int, int, dict], None] | None = None, planners_from: Path | None = None,
        problems: list[str] | tuple[str, ...] | None = None, variants: bool = True,
        other_code: str = "refuse") -> list[dict]:
    """Run every trial not yet in `results` (JSON lines; records of other code: `other_code`, see
    `sweep.run_sweep`) in spawned workers; returns this sweep's records. With
    `planners_from` (a `bench paper` output directory) the five variants' records come from that sweep and only the
    OMPL peers run here; `variants` False runs only the peers (no ratios then). `problems` (e.g. ['M->T'])
    restricts the run to those problems."""
    todo = trials(n, budget, peers, variants=variants and planners_from is None, problems=problems)
    done = run_sweep(run_trial, todo, trial_key, results, workers=workers, progress=progress,
                     other_code=other_code) if todo else {}
    records = [done[trial_key(t)] for t in todo if trial_key(t) in done]
    if planners_from is not None:
        paper = load_records(Path(planners_from))
        if not paper:
            raise WorkbenchError(f"no finished paper trials in {Path(planners_from) / 'results.jsonl'}")
        wanted = set(problem_names(problems))
        records = [r for r in records_from_paper(paper, budget) if r["problem"] in wanted] + records
    return records


def aggregate(records: list[dict]) -> dict:
    """results[variant][problem] with success_rate, median_first_solution_s (over all trials, a failure counted at
    its budget), median lengths and median_postprocess_s (post-processing, verification and measuring, over the
    successes); ratios ours / best peer per problem; and whether the
    paper's Table II property holds on every problem (None where a variant or problem was not run)."""
    results: dict[str, dict[str, dict]] = {}
    for r in records:
        results.setdefault(r["variant"], {}).setdefault(r["problem"], []).append(r)
    table: dict[str, dict[str, dict]] = {}
    for variant, per in results.items():
        table[variant] = {}
        for problem, rs in per.items():
            ok = [r for r in rs if r.get("success")]

            def med(key: str, rows=ok) -> float | None:
                vals = [r[key] for r in rows if r.get(key) is not None]
                return float(np.median(vals)) if vals else None

            times = [r["first_solution_s"] if r.get("success") and r.get("first_solution_s") is not None
                     else float(r["budget"]) for r in rs]
            table[variant][problem] = {
                "trials": len(rs), "successes": len(ok), "success_rate": len(ok) / len(rs),
                "median_first_solution_s": float(np.median(times)),
                "median_length_euclidean": med("length_euclidean"), "median_length_kinetic": med("length_kinetic"),
                "median_postprocess_s": med("postprocess_s"),
            }
    problems = [f"{a}->{b}" for a, b in PROBLEMS]
    prop = {}
    for problem in problems:
        blocks = []
        for rep, metrics in (("implicit", ("euclidean", "kinetic")), ("explicit", ("flat", "euclidean", "kinetic"))):
            cells = {m: table.get(f"{rep}-{m}", {}).get(problem) for m in metrics}
            blocks.append(ordering_holds({m: None if c is None else {"euclidean": c["median_length_euclidean"],
                                                                     "kinetic": c["median_length_kinetic"]}
                                          for m, c in cells.items()}))
        prop[problem] = None if None in blocks else all(blocks)
    ratios = {}
    peer_names = [v for v in table if v.startswith("ompl-")]
    for problem in problems:
        best_t = _best(table, peer_names, problem, "median_first_solution_s")
        best_l = _best(table, peer_names, problem, "median_length_euclidean")
        ratios[problem] = {
            v: {"first_solution": _ratio(table.get(v, {}).get(problem, {}).get("median_first_solution_s"), best_t),
                "length_euclidean": _ratio(table.get(v, {}).get(problem, {}).get("median_length_euclidean"), best_l),
                "best_peer_first_solution": _argbest(table, peer_names, problem, "median_first_solution_s"),
                "best_peer_length": _argbest(table, peer_names, problem, "median_length_euclidean")}
            for v in ("explicit-euclidean", "implicit-euclidean")
        }
    return {"results": table, "table_ii_property": prop, "peer_ratios": ratios}


def _best(table: dict, names: list[str], problem: str, key: str) -> float | None:
    vals = [table[n][problem][key] for n in names if problem in table[n] and table[n][problem][key] is not None]
    return min(vals) if vals else None


def _argbest(table: dict, names: list[str], problem: str, key: str) -> str | None:
    vals = [(table[n][problem][key], n) for n in names if problem in table[n] and table[n][problem][key] is not None]
    return min(vals)[1] if vals else None


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b == 0 else a / b


def format_tables(summary: dict) -> str:
    """Markdown: success/first-solution table, Table II (lengths under both measures), peer ratios."""
    res = summary["results"]
    problems = [f"{a}->{b}" for a, b in PROBLEMS if any(f"{a}->{b}" in per for per in res.values())]
    names = [v for v in (*VARIANTS, *PEER_NAMES) if v in res] + sorted(
        v for v in res if v not in VARIANTS and v not in PEER_NAMES)

    def cell(v, p, key, fmt):
        x = res[v].get(p, {}).get(key)
        return "-" if x is None else fmt.format(x)

    lines = ["Success rate / median time to first solution (s; a failure counts at the budget)", "",
             "| variant | " + " | ".join(problems) + " |", "|---|" + "---:|" * len(problems)]
    for v in names:
        lines.append(f"| {v} | " + " | ".join(
            f"{cell(v, p, 'success_rate', '{:.0%}')} / {cell(v, p, 'median_first_solution_s', '{:.2f}')}"
            for p in problems) + " |")
    for key, title in (("median_length_euclidean", "Induced Euclidean length (median, rad)"),
                       ("median_length_kinetic", "Induced kinetic-energy length (median)")):
        lines += ["", title, "", "| variant | " + " | ".join(problems) + " |", "|---|" + "---:|" * len(problems)]
        for v in names:
            lines.append(f"| {v} | " + " | ".join(cell(v, p, key, "{:.3f}") for p in problems) + " |")
    lines += ["", "Table II property (own measure lowest, flat worst under both): "
              + ", ".join(f"{p}: {summary['table_ii_property'][p]}" for p in problems)]
    lines += ["", "Ours / best OMPL peer (median first solution time, median final induced Euclidean length)", "",
              "| variant | " + " | ".join(problems) + " |", "|---|" + "---:|" * len(problems)]
    for v in ("explicit-euclidean", "implicit-euclidean"):
        row = []
        for p in problems:
            r = summary["peer_ratios"][p][v]
            row.append(" / ".join("-" if r[k] is None else f"{r[k]:.2f}" for k in ("first_solution",
                                                                                   "length_euclidean")))
        lines.append(f"| {v} | " + " | ".join(row) + " |")
    return "\n".join(lines)


def timestamp() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S")


# ------------------------------------------------------------------------------------------ peers' evidence
@dataclass(frozen=True)
class EvidenceTask:
    """One evidence run. kind 'noshelf': peer `name` (a PEER_NAMES entry) on `problem` in the scene without its
    shelf, `seed`, `budget` s, `max_iterations` (None: budget only); kind 'sampler': `samples` draws of the
    sampler of space `name` ('projected' | 'chart')."""

    kind: str
    name: str
    problem: str = ""
    seed: int = 0
    budget: float = 0.0
    max_iterations: int | None = None
    samples: int = 0


def evidence_key(t: EvidenceTask) -> str:
    return f"{t.kind}|{t.name}|{t.problem}|{t.seed}|{t.budget}|{t.max_iterations}|{t.samples}"


def run_evidence_task(task: EvidenceTask) -> dict:
    """One evidence task in this (fresh, spawned) process; a JSON-able record."""
    os.environ.update(SINGLE_THREAD_BLAS)
    from workbench.planning.ompl_bridge import run_peer, sampler_evidence, without_shelf
    from workbench.workspace import Workspace

    ws = Workspace.load()
    if task.kind == "sampler":
        return {"kind": "sampler", **sampler_evidence(ws, task.name, task.samples, task.seed)}
    _, space, planner = task.name.split("-", 2)
    bare = without_shelf(ws)
    start, goal = task.problem.split("->")
    qa, qb = bare.scene.compartments[start].q, bare.scene.compartments[goal].q
    r = run_peer(bare, planner, qa, qb, task.budget, seed=task.seed, space=space,
                 max_iterations=task.max_iterations)
    record = {"kind": "noshelf", "peer": task.name, "problem": task.problem, "seed": task.seed,
              "budget": task.budget, "max_iterations": task.max_iterations, "success": bool(r.success),
              "first_solution_s": _num(r.first_solution_time), "iterations": int(r.iterations),
              "path_states": len(r.path)}
    if r.success:
        Q = r.path if space == "projected" else np.array([bare.explicit.phi(u) for u in r.path])
        record["max_constraint_residual"] = float(max(np.linalg.norm(bare.implicit.constraint(q)) for q in Q))
        record["ends_at_start_and_goal"] = bool(np.allclose(Q[[0, -1]], np.stack([qa, qb]), atol=1e-6))
        record["states_valid_without_shelf"] = bool(all(bare.collision.valid(q) for q in Q))
        record["states_valid_with_shelf"] = bool(all(ws.collision.valid(q) for q in Q))
    return record


def zero_cells(summary: dict) -> dict[str, list[str]]:
    """The peers of a `bench planning` summary (its JSON) that score zero on some problem: {peer: [problems]}."""
    out: dict[str, list[str]] = {}
    for name, per in summary["results"].items():
        if name.startswith("ompl-"):
            zero = [p for p in problem_names() if p in per and per[p]["successes"] == 0]
            if zero:
                out[name] = zero
    return out


def evidence(cells: dict[str, list[str]], n: int, budget: float, results: Path, max_iterations: int | None = None,
             samples: int = 200, workers: int = 1, seed: int = 0,
             progress: Callable[[int, int, dict], None] | None = None, other_code: str = "refuse") -> dict:
    """The evidence that a peer scoring zero is set up right (issue 12): each peer of `cells` ({peer: problems})
    runs `n` seeds on each of its problems in the scene without the shelf (`budget` s, `max_iterations`), and the
    sampler of each space involved is measured on `samples` draws (`sampler_evidence`: how often OMPL's projection
    converges from the peer's own samples, and how often they land in bounds, on the manifold, collision-free).
    Every task runs in its own spawned process (OMPL seeds once per process); `results` (JSON lines) resumes
    (records of other code: `other_code`, see `sweep.run_sweep`)."""
    unknown = sorted(set(cells) - set(PEER_NAMES))
    if unknown:
        raise WorkbenchError(f"unknown peer(s) {', '.join(unknown)}; choose from {', '.join(PEER_NAMES)}")
    spaces = sorted({name.split("-")[1] for name in cells})
    todo = [EvidenceTask("sampler", s, seed=seed, samples=samples) for s in spaces]
    todo += [EvidenceTask("noshelf", name, p, seed + k, budget, max_iterations)
             for name, problems in cells.items() for p in problem_names(problems) for k in range(n)]
    done = run_sweep(run_evidence_task, todo, evidence_key, results, workers=workers, progress=progress,
                     other_code=other_code)
    records = [done[evidence_key(t)] for t in todo if evidence_key(t) in done]
    samplers = {r["space"]: {k: v for k, v in r.items() if k not in ("kind", "key", "code")}
                for r in records if r["kind"] == "sampler"}
    without: dict[str, dict[str, dict]] = {}
    for name, problems in cells.items():
        without[name] = {}
        for p in problem_names(problems):
            rs = [r for r in records if r["kind"] == "noshelf" and r["peer"] == name and r["problem"] == p]
            ok = [r for r in rs if r["success"]]
            times = [r["first_solution_s"] if r["success"] and r["first_solution_s"] is not None else budget
                     for r in rs]
            without[name][p] = {
                "trials": len(rs), "successes": len(ok), "success_rate": len(ok) / len(rs) if rs else None,
                "median_first_solution_s": float(np.median(times)) if times else None,
                "median_iterations": float(np.median([r["iterations"] for r in rs])) if rs else None,
                "paths_valid_with_shelf": sum(bool(r.get("states_valid_with_shelf")) for r in ok)}
    return {"cells": cells, "trials": n, "budget": budget, "max_iterations": max_iterations, "samples": samples,
            "without_shelf": without, "samplers": samplers, "records": records}


def format_evidence(result: dict) -> str:
    """Markdown: each zero-scoring peer's runs without the shelf, and the samplers' fractions."""
    lines = ["Peers that scored zero, without the shelf: successes / trials, median first solution (s), median "
             "iterations", "", "| peer | problem | without shelf | first solution | iterations |",
             "|---|---|---:|---:|---:|"]
    for name, per in result["without_shelf"].items():
        for p, c in per.items():
            t = "-" if c["median_first_solution_s"] is None else f"{c['median_first_solution_s']:.2f}"
            lines.append(f"| {name} | {p} | {c['successes']}/{c['trials']} | {t} | {c['median_iterations']:g} |")
    for space, s in result["samplers"].items():
        fractions = ", ".join(f"{k} {v:.1%}" for k, v in s.items() if k not in ("space", "samples", "seed",
                                                                              "tolerance"))
        lines += ["", f"{space} sampler, {s['samples']} samples: {fractions}"]
    return "\n".join(lines)
