"""`workbench bench paper`: the paper's Tables I-IV on our scene, as one resumable, parallel sweep.

A trial is one (problem, seed). It plans the five variants (implicit Euclidean and kinetic-energy; explicit flat,
Euclidean and kinetic-energy), measures every explicit motion in both representations (Table I: the chart measure
with Dphi, the implicit eq. 12 length of the lifted configurations and their joint-space length), smooths the
explicit motions under every objective and the implicit motions (carried into the chart) under the two ambient
objectives (Tables II and III), and retimes the motions smoothed from the Euclidean seed under each objective
with TOPP-RA to get executed duration, joint-space path length and integrated kinetic energy (Table IV). Seeds:
trial k of problem p uses seed 1000 p + k, distinct per trial. One JSON line per finished trial (`sweep.py`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from workbench.bench.sweep import SINGLE_THREAD_BLAS, read_done, run_sweep
from workbench.geometry.names import MEASURES, METRICS, REPRESENTATIONS, metrics_for
from workbench.scene import PROBLEMS

PLANNERS = ("implicit-euclidean", "implicit-kinetic", "explicit-flat", "explicit-euclidean", "explicit-kinetic")
TABLE_I_PLANNERS = tuple(f"explicit-{m}" for m in metrics_for("explicit"))  # Table I measures their paths
OBJECTIVES = METRICS
PROBLEM_NAMES = tuple(f"{a}->{b}" for a, b in PROBLEMS)


@dataclass(frozen=True)
class PaperTrial:
    """One (problem, seed). `max_iterations` caps each planner for exactly repeatable runs (budget still bounds)."""

    problem: str
    trial: int
    budget: float
    max_iterations: int | None = None
    scene_path: str | None = None
    planners: tuple[str, ...] = PLANNERS
    smooth: bool = True

    @property
    def seed(self) -> int:
        return 1000 * PROBLEM_NAMES.index(self.problem) + self.trial

    @property
    def key(self) -> str:
        scope = "" if (self.planners, self.smooth) == (PLANNERS, True) else f"|{','.join(self.planners)}|{self.smooth}"
        return f"{self.problem}|{self.trial}|{self.budget:g}|{self.max_iterations}{scope}"


def trial_key(t: PaperTrial) -> str:
    return t.key


def _num(x) -> float | None:
    return float(x) if x is not None and math.isfinite(float(x)) else None


def run_trial(t: PaperTrial) -> dict:
    """Everything for one (problem, seed); JSON-able. Failures are recorded, never raised. Each planner runs the
    pipeline's planning stage (`workbench.motion.plan`); every successful motion that lies on the chart's branch
    seeds the SCP smoother in the chart's parameters under each objective (`smooth_motion`), and the smoothed
    motions seeded from the explicit Euclidean planner are retimed (`retime_motion`) for Table IV."""
    os.environ.update(SINGLE_THREAD_BLAS)
    from workbench.bench.equivalence import measure_levels
    from workbench.errors import WorkbenchError
    from workbench.motion import plan, retime_motion, smooth_motion, warm_up
    from workbench.planning.request import PlanRequest
    from workbench.workspace import Workspace

    ws = Workspace.load(t.scene_path)
    warm_up(ws)  # a fresh process per trial: numba's cache loads here, not on the planners' clocks
    start, goal = t.problem.split("->")
    out: dict = {"problem": t.problem, "trial": t.trial, "seed": t.seed, "planners": {}, "equivalence": {},
                 "smoothing": {}, "execution": {}}
    seeds = {}  # planner name -> its motion in the chart's parameters
    for name in t.planners:
        rep, metric = name.split("-")
        rec: dict = {"success": False}
        try:
            o = plan(PlanRequest(start, goal, rep, metric, t.budget, t.seed, max_iterations=t.max_iterations), ws)
            rec = {"success": bool(o.success), "first_solution_s": _num(o.first_solution_time),
                   "planning_s": _num(o.planning_time), "postprocess_s": _num(o.postprocess_time),
                   "length_euclidean": _num(o.lengths.get("euclidean")),
                   "length_kinetic": _num(o.lengths.get("kinetic")),
                   "history": [[_num(a), _num(b)] for a, b in o.history], "message": o.message}
            if o.success:
                try:  # the motion in the chart's coordinates, if it stays on the chart's branch
                    U = np.array([ws.explicit.chart(q) for q in o.q])
                    if all(ws.explicit.is_valid(u) for u in U):
                        seeds[name] = replace(o, request=replace(o.request, representation="explicit"), path=U)
                except WorkbenchError:
                    pass
                if name in TABLE_I_PLANNERS:
                    try:  # joint steps <= 1e-3 rad, so it may meet a point inside the chart's margin
                        levels, _ = measure_levels(ws, o.path, step=1e-3)
                        out["equivalence"][metric] = levels[-1]["lengths"]  # {measure: {explicit, joint, implicit}}
                    except WorkbenchError as exc:
                        rec["equivalence_error"] = str(exc)
        except WorkbenchError as exc:
            rec = {"success": False, "message": str(exc)}
        out["planners"][name] = rec
    for seed_name, seed in (seeds if t.smooth else {}).items():
        objectives = OBJECTIVES if seed_name in TABLE_I_PLANNERS else OBJECTIVES[1:]
        for objective in objectives:
            key = f"{seed_name}>{objective}"
            try:
                smoothed = smooth_motion(ws, seed, objective)
            except WorkbenchError as exc:
                out["smoothing"][key] = {"success": False, "message": str(exc)}
                continue
            rec = {"success": True, "solve_s": smoothed.timings["smooth"], "status": smoothed.smoothing["status"],
                   "iterations": smoothed.smoothing["iterations"], "objective": _num(smoothed.smoothing["objective"]),
                   "length_euclidean": smoothed.lengths["euclidean"], "length_kinetic": smoothed.lengths["kinetic"]}
            out["smoothing"][key] = rec
            if seed_name == "explicit-euclidean":
                out["execution"][objective] = _execute(ws, smoothed, retime_motion)
    return out


def _execute(ws, motion, retime_motion) -> dict:
    """Retime a smoothed chart motion; the paper's Table IV figures from the 1 kHz trajectory."""
    from workbench.errors import WorkbenchError

    try:
        traj = retime_motion(ws, motion).trajectory
    except WorkbenchError as exc:
        return {"success": False, "message": str(exc)}
    dq = np.diff(traj.q, axis=0)
    path_length = float(np.sum(np.linalg.norm(dq, axis=1)))
    dt = np.diff(traj.t)
    ke = np.array([0.5 * v @ ws.robot.mass_matrix(q) @ v for q, v in zip(traj.q[::10], traj.dq[::10], strict=True)])
    energy = float(np.trapezoid(ke, traj.t[::10]))
    return {"success": True, "duration_s": float(traj.duration), "joint_path_length": path_length,
            "integrated_kinetic_energy": energy, "samples": len(traj.t), "dt": float(np.median(dt))}


# -------------------------------------------------------------------------------------------------- the sweep
def trials_for(n: int, budget: float, problems: tuple[str, ...] = PROBLEM_NAMES, max_iterations: int | None = None,
               scene_path: str | None = None) -> list[PaperTrial]:
    return [PaperTrial(p, k, budget, max_iterations, scene_path) for p in problems for k in range(n)]


def run(trials: list[PaperTrial], out_dir: Path, workers: int | None = None, executor: str = "local",
        progress=None, other_code: str = "refuse") -> list[dict]:
    """Run the trials not yet in `out_dir/results.jsonl` (records of other code: `other_code`, see
    `sweep.run_sweep`); returns the records of `trials`."""
    done = run_sweep(run_trial, trials, trial_key, out_dir / "results.jsonl", workers=workers, executor=executor,
                     progress=progress, other_code=other_code)
    return [done[t.key] for t in trials if t.key in done]


def load_records(out_dir: Path) -> list[dict]:
    return list(read_done(out_dir / "results.jsonl").values())


# -------------------------------------------------------------------------------------------------- aggregation
def _median(values) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.median(vals)) if vals else None


def _p95(values) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.percentile(vals, 95)) if vals else None


def aggregate(records: list[dict]) -> dict:
    """Medians per table cell (and the first solutions' 95th percentiles)."""
    by_problem = {p: [r for r in records if r["problem"] == p] for p in PROBLEM_NAMES}
    table_i = {}
    for metric in OBJECTIVES:
        table_i[metric] = {}
        for measure in MEASURES:
            for rep in TABLE_I_MEASURES:
                meds = [_median(r["equivalence"].get(metric, {}).get(measure, {}).get(rep) for r in rs)
                        for rs in by_problem.values()]
                # None when no record has it (records older than the joint measure)
                total = None if all(m is None for m in meds) else sum(m or 0.0 for m in meds)
                table_i[metric][f"{measure}_{rep}"] = total
    rows = {}
    for name in PLANNERS:
        rows[f"planner:{name}"] = {p: {m: _median(r["planners"].get(name, {}).get(f"length_{m}")
                                                  for r in rs if r["planners"].get(name, {}).get("success"))
                                       for m in MEASURES} for p, rs in by_problem.items()}
    for seed_rep in REPRESENTATIONS:
        for objective in OBJECTIVES:
            seed_name = f"{seed_rep}-{objective}"
            rows[f"smoothed:{seed_rep}:{objective}"] = {
                p: {m: _median(r["smoothing"].get(f"{seed_name}>{objective}", {}).get(f"length_{m}") for r in rs)
                    for m in MEASURES} for p, rs in by_problem.items()}
    table_iii = {s: {o: _median(r["smoothing"].get(f"explicit-{s}>{o}", {}).get("solve_s") for r in records)
                     for o in OBJECTIVES} for s in OBJECTIVES}
    table_iv = {o: {p: {k: _median(r["execution"].get(o, {}).get(k) for r in rs)
                        for k in ("duration_s", "joint_path_length", "integrated_kinetic_energy")}
                    for p, rs in by_problem.items()} for o in OBJECTIVES}
    planning = {name: {p: {"success_rate": (sum(bool(r["planners"].get(name, {}).get("success")) for r in rs)
                                            / len(rs)) if rs else None,
                           "median_first_solution_s": _median(r["planners"].get(name, {}).get("first_solution_s")
                                                              for r in rs),
                           "p95_first_solution_s": _p95(r["planners"].get(name, {}).get("first_solution_s")
                                                        for r in rs)}
                       for p, rs in by_problem.items()} for name in PLANNERS}
    return {"table_i": table_i, "table_i_agreement": table_i_agreement(table_i), "table_ii": rows,
            "table_ii_property": table_ii_property(rows), "table_ii_checks": table_ii_checks(rows),
            "table_iii": table_iii, "table_iv": table_iv, "planning": planning, "trials": len(records)}


TABLE_I_MEASURES = ("explicit", "joint", "implicit")


def table_i_agreement(table_i: dict) -> dict[str, float | None]:
    """Max over Table I's cells of |L_k - L_explicit| / L_explicit for the Dphi-free measures k = joint (the lifted
    path's joint-space length) and implicit (eq. 12); None when no cell has both."""
    out: dict[str, float | None] = {}
    for k in ("joint", "implicit"):
        rel = [abs(r[f"{m}_{k}"] - r[f"{m}_explicit"]) / r[f"{m}_explicit"] for r in table_i.values()
               for m in MEASURES if r.get(f"{m}_{k}") is not None and r.get(f"{m}_explicit")]
        out[k] = max(rel) if rel else None
    return out


def ordering_checks(rows: dict[str, dict[str, float | None] | None]) -> dict[str, bool | None]:
    """The two halves of the paper's Table II property within one block of rows (one representation and solver):
    `rows` maps the metric minimized ('flat', 'euclidean', 'kinetic') to its median lengths {'euclidean': ..,
    'kinetic': ..}. 'own': the Euclidean and kinetic-energy rows are each lowest under their own measure; 'flat':
    the flat row (if the block has one) is highest under both measures. None when a row or a length is missing."""
    if any(r is None or r.get("euclidean") is None or r.get("kinetic") is None for r in rows.values()):
        return {"own": None, "flat": None}
    own = all(rows[m][m] <= min(r[m] for r in rows.values()) for m in MEASURES if m in rows)
    flat = all(rows["flat"][m] >= max(r[m] for r in rows.values()) for m in MEASURES) \
        if "flat" in rows else True
    return {"own": own, "flat": flat}


def ordering_holds(rows: dict[str, dict[str, float | None] | None]) -> bool | None:
    """The whole Table II property within one block (`ordering_checks`: both halves), None when undecided."""
    c = ordering_checks(rows)
    return None if c["own"] is None else c["own"] and c["flat"]


TABLE_II_BLOCKS = {
    "planner:implicit": ("planner:implicit-", metrics_for("implicit")),
    "planner:explicit": ("planner:explicit-", OBJECTIVES),
    "smoothed:explicit": ("smoothed:explicit:", OBJECTIVES),
    "smoothed:implicit": ("smoothed:implicit:", metrics_for("implicit")),
}


def table_ii_checks(rows: dict) -> dict[str, dict[str, dict[str, bool | None]]]:
    """Per block of Table II (planner or smoother, by representation) and problem: {'own': each metric's row lowest
    under its own measure, 'flat': the flat row highest under both} (`ordering_checks`)."""
    return {block: {p: ordering_checks({m: rows.get(prefix + m, {}).get(p) for m in metrics}) for p in PROBLEM_NAMES}
            for block, (prefix, metrics) in TABLE_II_BLOCKS.items()}


def table_ii_property(rows: dict) -> dict[str, dict[str, bool | None]]:
    """Per block and problem: both halves of the property hold (`ordering_holds`; None: undecided)."""
    return {block: {p: ordering_holds({m: rows.get(prefix + m, {}).get(p) for m in metrics}) for p in PROBLEM_NAMES}
            for block, (prefix, metrics) in TABLE_II_BLOCKS.items()}


def _fmt(x, spec="{:.2f}") -> str:
    return "-" if x is None else spec.format(x)


def format_markdown(s: dict) -> str:
    """Tables I-IV laid out like the paper's."""
    P = PROBLEM_NAMES
    lines = [f"Trials: {s['trials']}", "", "**Table I.** Induced length of the explicit planners' solution paths, "
             "measured in each representation, summed over the problems (medians per problem).", "",
             "| Planned under | Euclidean explicit | Euclidean joint | Euclidean implicit | kinetic explicit "
             "| kinetic joint | kinetic implicit |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for m in OBJECTIVES:
        r = s["table_i"][m]
        lines.append(f"| {m} | " + " | ".join(_fmt(r[f"{x}_{k}"], "{:.4f}") for x in MEASURES
                                             for k in TABLE_I_MEASURES) + " |")
    agree = s.get("table_i_agreement", {})
    lines += ["", "explicit = chart measure (Dphi); joint = the lifted path's joint-space length; implicit = eq. 12 "
              "on the lifted configurations. Max relative difference from explicit: joint "
              f"{_fmt(agree.get('joint'), '{:.2e}')}, implicit {_fmt(agree.get('implicit'), '{:.2e}')}."]
    lines += ["", "**Table II.** Median induced lengths (Euclidean | kinetic-energy) per problem.", "",
              "| Metric | " + " | ".join(P) + " | " + " | ".join(P) + " |", "|---|" + "---:|" * (2 * len(P))]
    for name, row in s["table_ii"].items():
        if all(row[p]["euclidean"] is None for p in P):
            continue
        lines.append(f"| {name} | " + " | ".join(_fmt(row[p]["euclidean"]) for p in P) + " | "
                     + " | ".join(_fmt(row[p]["kinetic"]) for p in P) + " |")
    word = {True: "yes", False: "NO", None: "-"}
    lines += ["", "Table II property per block: own = each metric's row lowest under its own measure; flat = the "
              "flat row highest under both measures.", "", "| Block | " + " | ".join(P) + " |",
              "|---|" + "---:|" * len(P)]
    for block, per in s["table_ii_checks"].items():
        lines.append(f"| {block} | " + " | ".join(
            f"own {word[per[p]['own']]}" + ("" if "flat" not in TABLE_II_BLOCKS[block][1] else
                                            f", flat {word[per[p]['flat']]}") for p in P) + " |")
    lines += ["", "**Table III.** Median smoother solve time (s): initial guess (rows) x objective (columns).", "",
              "| Initial guess | flat | Euclidean | kinetic-energy |", "|---|---:|---:|---:|"]
    for seed in OBJECTIVES:
        lines.append(f"| {seed} | " + " | ".join(_fmt(s["table_iii"][seed][o]) for o in OBJECTIVES) + " |")
    lines += ["", "**Table IV.** Retimed motions smoothed from the Euclidean plan: duration (s) | joint-space path "
              "length (rad) | integrated kinetic energy (J s).", "",
              "| Metric | " + " | ".join(f"{p} T" for p in P) + " | " + " | ".join(f"{p} L" for p in P) + " | "
              + " | ".join(f"{p} E" for p in P) + " |", "|---|" + "---:|" * (3 * len(P))]
    for o in OBJECTIVES:
        r = s["table_iv"][o]
        lines.append(f"| {o} | " + " | ".join(_fmt(r[p]["duration_s"]) for p in P) + " | "
                     + " | ".join(_fmt(r[p]["joint_path_length"]) for p in P) + " | "
                     + " | ".join(_fmt(r[p]["integrated_kinetic_energy"], "{:.3f}") for p in P) + " |")
    lines += ["", "Planning: success rate / median / 95th percentile of the time to first solution (s).", "",
              "| Planner | " + " | ".join(P) + " |", "|---|" + "---:|" * len(P)]
    for name in PLANNERS:
        lines.append(f"| {name} | " + " | ".join(
            f"{_fmt(s['planning'][name][p]['success_rate'], '{:.0%}')} / "
            f"{_fmt(s['planning'][name][p]['median_first_solution_s'])} / "
            f"{_fmt(s['planning'][name][p].get('p95_first_solution_s'))}" for p in P) + " |")
    return "\n".join(lines)


def anytime_median(curves: list[list], grid: np.ndarray) -> np.ndarray:
    """The median best cost (len(grid),) over trials at each time of `grid` (s), each trial's curve a list of
    (time s, best cost) pairs in time order (empty: never solved). A trial without a solution yet counts as infinite
    cost, so the median is inf until half the trials have one (the median first solution's convention: failures
    count at the budget)."""
    vals = np.full((len(curves), len(grid)), np.inf)
    for row, c in zip(vals, curves, strict=True):
        if c:
            t = np.array([p[0] for p in c])
            v = np.array([p[1] for p in c])
            idx = np.searchsorted(t, grid, side="right") - 1
            row[idx >= 0] = v[idx[idx >= 0]]
    return np.median(vals, axis=0)


def plot(records: list[dict], out_dir: Path) -> list[Path]:
    """Anytime cost against time per planner (median over every trial of the problem, one panel per problem: a trial
    without a solution yet counts as infinite cost, so a curve starts once half the trials have one) and box plots
    of lengths; PNG and SVG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    fig, axes = plt.subplots(2, 3, figsize=(13, 7), sharex=True)
    for ax, problem in zip(axes.ravel(), PROBLEM_NAMES, strict=True):
        for name in PLANNERS:
            curves = [r["planners"].get(name, {}).get("history") or [] for r in records if r["problem"] == problem]
            if not any(curves):
                continue
            tmax = max(c[-1][0] for c in curves if c)
            grid = np.linspace(0, max(tmax, 1e-3), 100)
            median = anytime_median(curves, grid)
            ax.step(grid, np.where(np.isfinite(median), median, np.nan), where="post", label=name)
        ax.set_title(problem)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("best cost (planning metric)")
    if axes[0, 0].get_legend_handles_labels()[0]:
        axes[0, 0].legend(fontsize=7)
    written += _save(fig, out_dir, "anytime")
    fig, axes = plt.subplots(2, 1, figsize=(13, 7))
    for ax, measure in zip(axes, MEASURES, strict=True):
        data, labels = [], []
        for problem in PROBLEM_NAMES:
            for name in PLANNERS:
                vals = [r["planners"][name][f"length_{measure}"] for r in records
                        if r["problem"] == problem and r["planners"].get(name, {}).get(f"length_{measure}")]
                data.append(vals or [np.nan])
                labels.append(f"{problem}\n{name.replace('-', ' ')}")
        ax.boxplot(data, tick_labels=labels)
        ax.tick_params(axis="x", labelsize=5, rotation=90)
        ax.set_ylabel(f"induced {measure} length")
    written += _save(fig, out_dir, "lengths")
    return written


def _save(fig, out_dir: Path, stem: str) -> list[Path]:
    """Write a figure as PNG and SVG and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    paths = [out_dir / f"{stem}.{ext}" for ext in ("png", "svg")]
    for path in paths:
        fig.savefig(path, dpi=110)
    plt.close(fig)
    return paths


def report(out_dir: Path, records: list[dict]) -> str:
    """Write tables.md, summary.json and the plots; returns the Markdown."""
    import json

    from workbench.scene import atomic_write_text

    summary = aggregate(records)
    md = format_markdown(summary)
    atomic_write_text(out_dir / "tables.md", md + "\n")
    atomic_write_text(out_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
    plot(records, out_dir)
    return md



def smoothing_summary(records: list[dict]) -> dict:
    """`workbench bench smoothing`'s JSON: results[objective][problem] with the median solve time over every seed
    smoothed under that objective, median lengths of the motion smoothed from the same metric's explicit plan, and
    the retimed figures of the motion smoothed from the Euclidean plan; plus the Table III matrix."""
    out: dict[str, dict] = {}
    for o in OBJECTIVES:
        out[o] = {}
        for p in PROBLEM_NAMES:
            rs = [r for r in records if r["problem"] == p]
            times = [v.get("solve_s") for r in rs for k, v in r["smoothing"].items() if k.endswith(f">{o}")]
            same = [r["smoothing"].get(f"explicit-{o}>{o}", {}) for r in rs]
            execs = [r["execution"].get(o, {}) for r in rs]
            out[o][p] = {
                "median_solve_s": _median(times),
                "median_length_euclidean": _median(s.get("length_euclidean") for s in same),
                "median_length_kinetic": _median(s.get("length_kinetic") for s in same),
                "median_duration_s": _median(e.get("duration_s") for e in execs),
                "median_joint_path_length": _median(e.get("joint_path_length") for e in execs),
                "median_integrated_kinetic_energy": _median(e.get("integrated_kinetic_energy") for e in execs),
            }
    per_objective = {o: _median(v.get("solve_s") for r in records for k, v in r["smoothing"].items()
                                if k.endswith(f">{o}")) for o in OBJECTIVES}
    summary = aggregate(records)
    prop = {b: summary["table_ii_property"][b] for b in ("smoothed:explicit", "smoothed:implicit")}
    return {"results": out, "table_iii": summary["table_iii"], "median_solve_s": per_objective,
            "table_ii_property": prop}
