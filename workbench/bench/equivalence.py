"""`workbench check equivalence`: the paper's Table I on our scene (Theorem 1, measured).

Chart paths cover the scene's problems (each problem's chord in u, and seeded random chart walks from each
compartment). A path U (N, 8) is a polyline in the chart's parameters u; the physical path is its lift
q(t) = phi(u(t)) in joint space. Every path is measured three ways per ambient metric G (Euclidean, kinetic-energy):

- **explicit** (the chart measure, the paper's explicit column): sum over parameter steps du of |Dphi(u_mid) du|
  under G(phi(u_mid)), i.e. sqrt(du^T g(u_mid) du) with the pullback metric g = Dphi^T G Dphi;
- **joint** (no Dphi, no projection): the lifted path measured densely in joint space, sum over its joint steps dq of
  sqrt(dq^T G(q_mid) dq) with q_mid = (q_k + q_k+1) / 2, the ambient length of the joint polyline;
- **implicit** (no Dphi, no chart: the implicit representation's own induced length, the paper's implicit column):
  the path's configurations q_k treated as points of Q = {h = 0} and measured by the implicit midpoint distance of
  paper eq. 12 (`InducedGeometry.pair_distances` of the implicit geometry): midpoints from the Newton projection,
  tangent components from ker H.

The three share the points q_k = phi(u_k): the path is densified along its u-chords until no joint moves more than
`step` rad between consecutive points, then refined `levels - 1` times by halving every step in u. All three
measures converge to the length of q(t) as O(step^2); the relative differences of the Dphi-free measures from the
explicit one are reported at every level (they should fall ~4x per halving), together with those of the
Richardson extrapolations L* = L(h) + (L(h) - L(2h)) / 3 of each measure from its two finest levels.
Also reported: the median eigenvalue ratio of g over uniformly sampled chart points per metric.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from workbench.errors import ChartError
from workbench.geometry.induced import InducedGeometry
from workbench.geometry.metrics import Euclidean, KineticEnergy
from workbench.geometry.names import MEASURES
from workbench.workspace import Workspace

METRICS = MEASURES  # Table I is measured under the two ambient metrics
MEASURES = ("explicit", "joint", "implicit")
# max-abs residual (rad) of the implicit inverse retractions inside eq. 12. The iteration stops with a one-signed
# residual, a bias of about tolerance / step relative per step: the planner's 1e-8 (one correction at these steps)
# and even 1e-12 (2e-9 relative at 5e-4 rad steps) hide eq. 12's own O(h^2) error; 1e-13 is the tightest the
# inner projections (to 0.1 tolerance on |h|, whose floor is ~1e-15) reach on every step measured.
INVERSE_RETRACTION_TOLERANCE = 1e-13


@dataclass(frozen=True)
class PathLengths:
    """Induced lengths (rad for Euclidean, sqrt(kg) m for kinetic) of one chart path at the finest level:
    `lengths[metric] = {"explicit": ..., "joint": ..., "implicit": ...}`; `levels` holds every level's
    {"step": rad, "points": int, "lengths": {metric: {measure: float}}}, coarsest first."""

    name: str
    collision_free: bool
    lengths: dict[str, dict[str, float]]
    levels: list[dict]


def densify(U: np.ndarray, step: float) -> np.ndarray:
    """Insert points on each segment of a parameter path (N, 8) so that no coordinate moves more than `step`."""
    out = [U[:1]]
    for a, b in itertools.pairwise(U):
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / step)))
        t = np.linspace(0.0, 1.0, n + 1)[1:, None]
        out.append(a + t * (b - a))
    return np.concatenate(out)


def subdivide(U: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Split segment k of a path U (N, D) into n[k] >= 1 equal parts (n: (N-1,) int); (1 + sum n, D)."""
    n = np.asarray(n, dtype=int)
    seg = np.repeat(np.arange(len(n)), n)
    t = (np.arange(len(seg)) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    return np.concatenate([U[seg] + t[:, None] * (U[seg + 1] - U[seg]), U[-1:]])


def densify_joint(ws: Workspace, U: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Points on the u-chords of a parameter path U (N, 8) such that no joint of q = phi(u) moves more than `step`
    (rad) between consecutive points: (Ud (M, 8), Q (M, 14) = phi(Ud)). ChartError when the path leaves the chart."""
    Ud = densify(np.asarray(U, dtype=float), step)
    for _ in range(10):
        Q, ok = ws.explicit.phi_batch(Ud)
        if not ok.all():
            raise ChartError(f"{int((~ok).sum())} points of the densified path lie outside the chart")
        n = np.ceil(np.abs(np.diff(Q, axis=0)).max(axis=1) / step).astype(int)
        if np.all(n <= 1):
            return Ud, Q
        Ud = subdivide(Ud, np.maximum(n, 1))
    raise ChartError("the lifted path does not become dense: phi jumps (a branch switch?) along it")


def ambient_metrics(ws: Workspace) -> dict[str, Euclidean | KineticEnergy]:
    """The two ambient metrics G of Table I, by name."""
    return {"euclidean": Euclidean(), "kinetic": KineticEnergy(ws.robot)}


def implicit_geometries(ws: Workspace) -> dict[str, InducedGeometry]:
    """The implicit representation's induced geometry per metric (eq. 12 with tight inverse retractions)."""
    return {name: InducedGeometry(ws.implicit, metric, inverse_retraction_tolerance=INVERSE_RETRACTION_TOLERANCE)
            for name, metric in ambient_metrics(ws).items()}


def explicit_length(ws: Workspace, Ud: np.ndarray, metric) -> float:
    """The chart measure of a parameter polyline Ud (M, 8): sum |Dphi(u_mid) du|_G(phi(u_mid)) (Dphi by
    `ExplicitManifold.dphi_at`, the closed form)."""
    mids = 0.5 * (Ud[:-1] + Ud[1:])
    Qm, ok = ws.explicit.phi_batch(mids)
    if not ok.all():
        raise ChartError(f"{int((~ok).sum())} step midpoints of the path lie outside the chart")
    D = np.stack([ws.explicit.dphi_at(q) for q in Qm])
    v = np.einsum("nij,nj->ni", D, np.diff(Ud, axis=0))
    return float(np.sqrt(np.einsum("ni,nij,nj->n", v, metric.matrix_batch(Qm), v)).sum())


def joint_length(Q: np.ndarray, metric) -> float:
    """Ambient length of a joint polyline Q (M, 14): sum sqrt(dq^T G(q_mid) dq), q_mid the joint-space midpoint."""
    dq = np.diff(Q, axis=0)
    G = metric.matrix_batch(0.5 * (Q[:-1] + Q[1:]))
    return float(np.sqrt(np.einsum("ni,nij,nj->n", dq, G, dq)).sum())


def implicit_length(Q: np.ndarray, geometry: InducedGeometry) -> float:
    """The implicit representation's induced length of configurations Q (M, 14) on Q: the sum of eq. 12's midpoint
    distances of consecutive points; ChartError when a retraction fails on a step (an infinite distance)."""
    c = geometry.pair_distances(Q[:-1], Q[1:])
    if not np.all(np.isfinite(c)):
        raise ChartError(f"{int((~np.isfinite(c)).sum())} implicit midpoint distances failed (retraction)")
    return float(c.sum())


def measure_levels(ws: Workspace, U: np.ndarray, step: float = 1e-3, levels: int = 1,
                   geometries: dict[str, InducedGeometry] | None = None) -> tuple[list[dict], bool]:
    """All three measures of a parameter path U (N, 8) per metric, at `levels` discretizations: the first with
    joint steps <= `step` (rad), each next one halving every step in u. Returns ([{"step": rad, "points": int,
    "lengths": {metric: {measure: length}}}, ...] coarsest first, collision_free of the lifted path)."""
    metrics = ambient_metrics(ws)
    geometries = geometries or implicit_geometries(ws)
    Ud, Q = densify_joint(ws, U, step)
    free = bool(ws.collision.valid_batch(Q[:: max(1, len(Q) // 400)]).all())
    out = []
    for level in range(levels):
        if level:
            Ud = subdivide(Ud, np.full(len(Ud) - 1, 2))
            Q, ok = ws.explicit.phi_batch(Ud)
            if not ok.all():
                raise ChartError(f"{int((~ok).sum())} points of the refined path lie outside the chart")
        lengths = {name: {"explicit": explicit_length(ws, Ud, m), "joint": joint_length(Q, m),
                          "implicit": implicit_length(Q, geometries[name])} for name, m in metrics.items()}
        out.append({"step": step / 2**level, "points": len(Ud), "lengths": lengths})
    return out, free


def measure(ws: Workspace, U: np.ndarray, step: float = 1e-3) -> tuple[dict[str, tuple[float, float]], bool]:
    """(explicit, implicit) induced length of a parameter path per metric (joint steps <= `step` rad; implicit =
    eq. 12 on the lifted configurations), and whether it is collision-free. `measure_levels` adds the joint measure."""
    lv, free = measure_levels(ws, U, step)
    return {m: (v["explicit"], v["implicit"]) for m, v in lv[-1]["lengths"].items()}, free


def relative_differences(lengths: dict[str, dict[str, float]]) -> dict[str, float]:
    """Max over metrics of |L_measure - L_explicit| / L_explicit, for the joint and implicit measures."""
    return {k: max(abs(v[k] - v["explicit"]) / max(v["explicit"], 1e-300) for v in lengths.values())
            for k in ("joint", "implicit")}


def extrapolate(levels: list[dict]) -> dict[str, dict[str, float]]:
    """Richardson extrapolation L(h) + (L(h) - L(2h)) / 3 of every measure from the two finest levels (for an
    O(h^2) discretization error); the finest level's lengths when there is one level."""
    fine = levels[-1]["lengths"]
    if len(levels) < 2:
        return fine
    coarse = levels[-2]["lengths"]
    return {m: {k: fine[m][k] + (fine[m][k] - coarse[m][k]) / 3.0 for k in v} for m, v in fine.items()}


def eigenvalue_ratios(ws: Workspace, rng: np.random.Generator, n: int) -> dict[str, float]:
    """Median over n uniformly sampled chart points of lambda_max / lambda_min of the pullback metric g(u)."""
    ex = ws.explicit
    metrics = ambient_metrics(ws)
    ratios: dict[str, list[float]] = {m: [] for m in metrics}
    for u in ex.sample(rng, n):
        q, D = ex.phi_dphi(u)
        for name, metric in metrics.items():
            w = np.linalg.eigvalsh(D.T @ metric.matrix(q) @ D)
            ratios[name].append(float(w[-1] / w[0]))
    return {m: float(np.median(v)) for m, v in ratios.items()}


def random_walk(ws: Workspace, u0: np.ndarray, rng: np.random.Generator, steps: int = 25,
                scale: float = 0.08) -> np.ndarray:
    """A random walk in the chart from u0: steps of N(0, scale^2) per coordinate, redrawn until the whole
    straight segment stays inside the chart."""
    ex = ws.explicit
    path = [u0]
    for _ in range(steps):
        for _attempt in range(50):
            cand = path[-1] + scale * rng.standard_normal(8)
            seg = densify(np.stack([path[-1], cand]), 0.01)
            if all(ex.is_valid(u) for u in seg):
                path.append(cand)
                break
    return np.array(path)


def chart_paths(ws: Workspace, rng: np.random.Generator,
                walks_per_compartment: int = 2) -> list[tuple[str, np.ndarray]]:
    """Named parameter paths: the chord of every problem whose chord stays in the chart, and random walks."""
    ex = ws.explicit
    u = {c: ex.chart(ws.scene.compartments[c].q) for c in ws.scene.compartment_names}
    paths = []
    for a, b in ws.scene.problems:
        chord = densify(np.stack([u[a], u[b]]), 0.01)
        if all(ex.is_valid(x) for x in chord):
            paths.append((f"chord {a}->{b}", np.stack([u[a], u[b]])))
    for c in ws.scene.compartment_names:
        for k in range(walks_per_compartment):
            paths.append((f"walk {c}#{k}", random_walk(ws, u[c], rng)))
    return paths


def run(ws: Workspace, seed: int = 0, samples: int = 10_000, walks_per_compartment: int = 2,
        step: float = 2e-3, levels: int = 3, progress=None) -> dict:
    """The whole check: per-path lengths (three measures, `levels` discretizations from joint steps <= `step` rad),
    the relative differences of the joint and implicit measures from the explicit one per level and extrapolated,
    and the eigenvalue ratios. `max_relative_difference` is the worst of both at the finest level."""
    rng = np.random.default_rng(seed)
    paths = chart_paths(ws, rng, walks_per_compartment)
    geometries = implicit_geometries(ws)
    rows = []
    for k, (name, U) in enumerate(paths):
        if progress:
            progress(k / (len(paths) + 1), f"measuring {name}")
        lv, free = measure_levels(ws, U, step, levels, geometries)
        rows.append(PathLengths(name, free, lv[-1]["lengths"], lv))
    if progress:
        progress(len(paths) / (len(paths) + 1), f"eigenvalue ratios over {samples} chart points")
    ratios = eigenvalue_ratios(ws, rng, samples)
    per_level = [{"step": rows[0].levels[j]["step"],
                  "points": int(sum(r.levels[j]["points"] for r in rows)),
                  **{k: max(relative_differences(r.levels[j]["lengths"])[k] for r in rows)
                     for k in ("joint", "implicit")}}
                 for j in range(levels)]
    extrap = {k: max(relative_differences(extrapolate(r.levels))[k] for r in rows) for k in ("joint", "implicit")}
    return {
        "paths": [{"name": r.name, "collision_free": r.collision_free,
                   **{f"{m}_{k}": v[k] for m, v in r.lengths.items() for k in MEASURES},
                   "relative_difference": relative_differences(r.lengths),
                   "relative_difference_extrapolated": relative_differences(extrapolate(r.levels)),
                   "levels": r.levels}
                  for r in rows],
        "convergence": per_level,
        "max_relative_difference_extrapolated": extrap,
        "max_relative_difference": float(max(per_level[-1]["joint"], per_level[-1]["implicit"])),
        "eigenvalue_ratio": ratios,
        "samples": samples,
        "seed": seed,
        "step": step,
        "levels": levels,
        "inverse_retraction_tolerance": INVERSE_RETRACTION_TOLERANCE,
    }


def format_table(result: dict) -> str:
    """Markdown table laid out like the paper's Table I (plus the joint-space column), then the agreements."""
    cols = [f"{m}_{k}" for m in METRICS for k in MEASURES]
    lines = ["| path | collision-free | Euclidean explicit | Euclidean joint | Euclidean implicit | kinetic explicit "
             "| kinetic joint | kinetic implicit |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    tot = np.zeros(len(cols))
    for p in result["paths"]:
        vals = [p[c] for c in cols]
        tot += vals
        lines.append(f"| {p['name']} | {'yes' if p['collision_free'] else 'no'} | "
                     + " | ".join(f"{v:.6f}" for v in vals) + " |")
    lines.append("| **Total** | | " + " | ".join(f"{v:.6f}" for v in tot) + " |")
    er = result["eigenvalue_ratio"]
    lines.append(f"| Eigenvalue ratio (median, {result['samples']} points) | | {er['euclidean']:.3g} | | | "
                 f"{er['kinetic']:.3g} | | |")
    lines += ["", "max relative difference from the explicit (chart, Dphi) measure, over paths and both metrics:",
              "", "| joint step (rad) | points | joint-space (no Dphi) | implicit eq. 12 (no Dphi) |",
              "|---:|---:|---:|---:|"]
    for c in result["convergence"]:
        lines.append(f"| {c['step']:.2e} | {c['points']} | {c['joint']:.3e} | {c['implicit']:.3e} |")
    ex = result["max_relative_difference_extrapolated"]
    lines.append(f"| Richardson (last two) | | {ex['joint']:.3e} | {ex['implicit']:.3e} |")
    lines += ["", f"max relative difference explicit vs implicit: {result['max_relative_difference']:.3e}"]
    return "\n".join(lines)
