"""`workbench check equivalence`: the paper's Table I on our scene (Theorem 1, measured).

For chart paths covering the six problems (each problem's chord in u, and seeded random chart walks from each
compartment), every path is measured twice per metric: explicitly, sum |du|_g(u_mid) with the pullback metric g on
the parameter steps, and implicitly, sum |B^T dq|_G_Q(q_mid) with the induced metric on the tangent component of the
joint step. Paths are densified so that no parameter moves more than `step` rad per step; both measures share that
discretization. Also reported: the median eigenvalue ratio of g over uniformly sampled chart points per metric.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from workbench.context import Workspace
from workbench.geometry.metrics import Euclidean, KineticEnergy
from workbench.scene import COMPARTMENTS, PROBLEMS


@dataclass(frozen=True)
class PathLengths:
    """Induced lengths of one chart path: `lengths[metric] = (explicit, implicit)`."""

    name: str
    collision_free: bool
    lengths: dict[str, tuple[float, float]]


def densify(U: np.ndarray, step: float) -> np.ndarray:
    """Insert points on each segment of a parameter path (N, 8) so that no coordinate moves more than `step`."""
    out = [U[:1]]
    for a, b in itertools.pairwise(U):
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / step)))
        t = np.linspace(0.0, 1.0, n + 1)[1:, None]
        out.append(a + t * (b - a))
    return np.concatenate(out)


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
    u = {c: ex.chart(ws.scene.compartments[c].q) for c in COMPARTMENTS}
    paths = []
    for a, b in PROBLEMS:
        chord = densify(np.stack([u[a], u[b]]), 0.01)
        if all(ex.is_valid(x) for x in chord):
            paths.append((f"chord {a}->{b}", np.stack([u[a], u[b]])))
    for c in COMPARTMENTS:
        for k in range(walks_per_compartment):
            paths.append((f"walk {c}#{k}", random_walk(ws, u[c], rng)))
    return paths


def measure(ws: Workspace, U: np.ndarray, step: float = 1e-4) -> tuple[dict[str, tuple[float, float]], bool]:
    """(explicit, implicit) induced length of a parameter path per metric, and whether it is collision-free."""
    ex, im = ws.explicit, ws.implicit
    metrics = {"euclidean": Euclidean(), "kinetic": KineticEnergy(ws.robot)}
    dense = densify(U, step)
    Q, ok = ex.phi_batch(dense)
    if not ok.all():
        raise ValueError("path leaves the chart")
    free = bool(ws.collision.valid_batch(Q[:: max(1, len(Q) // 400)]).all())
    mids = 0.5 * (dense[:-1] + dense[1:])
    q_mid = np.empty((len(mids), 14))
    D = np.empty((len(mids), 14, 8))
    H = np.empty((len(mids), 6, 14))
    for k, u in enumerate(mids):
        q_mid[k], D[k] = ex.phi_dphi(u)
        H[k] = im.constraint_jacobian(q_mid[k])
    B = np.linalg.svd(H, full_matrices=True)[2][:, 6:, :].transpose(0, 2, 1)  # (N, 14, 8) bases of ker H
    v_exp = np.einsum("nij,nj->ni", D, np.diff(dense, axis=0))  # Dphi du: the explicit tangent vector
    xi = np.einsum("nji,nj->ni", B, np.diff(Q, axis=0))  # B^T dq: the tangent component of the joint step
    out = {}
    for name, metric in metrics.items():
        G = metric.matrix_batch(q_mid)
        explicit = np.sqrt(np.einsum("ni,nij,nj->n", v_exp, G, v_exp)).sum()
        GQ = np.einsum("nki,nkl,nlj->nij", B, G, B)
        implicit = np.sqrt(np.einsum("ni,nij,nj->n", xi, GQ, xi)).sum()
        out[name] = (float(explicit), float(implicit))
    return out, free


def eigenvalue_ratios(ws: Workspace, rng: np.random.Generator, n: int) -> dict[str, float]:
    """Median over n uniformly sampled chart points of lambda_max / lambda_min of the pullback metric g(u)."""
    ex = ws.explicit
    metrics = {"euclidean": Euclidean(), "kinetic": KineticEnergy(ws.robot)}
    ratios: dict[str, list[float]] = {m: [] for m in metrics}
    for u in ex.sample(rng, n):
        q, D = ex.phi_dphi(u)
        for name, metric in metrics.items():
            w = np.linalg.eigvalsh(D.T @ metric.matrix(q) @ D)
            ratios[name].append(float(w[-1] / w[0]))
    return {m: float(np.median(v)) for m, v in ratios.items()}


def run(ws: Workspace, seed: int = 0, samples: int = 10_000, walks_per_compartment: int = 2,
        progress=None) -> dict:
    """The whole check: per-path lengths, the worst relative difference, and the eigenvalue ratios."""
    rng = np.random.default_rng(seed)
    paths = chart_paths(ws, rng, walks_per_compartment)
    rows = []
    for k, (name, U) in enumerate(paths):
        if progress:
            progress(k / (len(paths) + 1), f"measuring {name}")
        lengths, free = measure(ws, U)
        rows.append(PathLengths(name, free, lengths))
    if progress:
        progress(len(paths) / (len(paths) + 1), f"eigenvalue ratios over {samples} chart points")
    ratios = eigenvalue_ratios(ws, rng, samples)
    rel = [abs(e - i) / max(e, 1e-300) for r in rows for e, i in r.lengths.values()]
    return {
        "paths": [{"name": r.name, "collision_free": r.collision_free,
                   **{f"{m}_{rep}": v[j] for m, v in r.lengths.items() for j, rep in enumerate(("explicit",
                                                                                              "implicit"))}}
                  for r in rows],
        "max_relative_difference": float(max(rel)),
        "eigenvalue_ratio": ratios,
        "samples": samples,
        "seed": seed,
    }


def format_table(result: dict) -> str:
    """Markdown table laid out like the paper's Table I."""
    lines = ["| path | collision-free | Euclidean explicit | Euclidean implicit | kinetic explicit "
             "| kinetic implicit |",
             "|---|---|---:|---:|---:|---:|"]
    tot = np.zeros(4)
    for p in result["paths"]:
        vals = [p["euclidean_explicit"], p["euclidean_implicit"], p["kinetic_explicit"], p["kinetic_implicit"]]
        tot += vals
        lines.append(f"| {p['name']} | {'yes' if p['collision_free'] else 'no'} | "
                     + " | ".join(f"{v:.6f}" for v in vals) + " |")
    lines.append("| **Total** | | " + " | ".join(f"{v:.6f}" for v in tot) + " |")
    er = result["eigenvalue_ratio"]
    lines.append(f"| Eigenvalue ratio (median, {result['samples']} points) | | {er['euclidean']:.3g} | | "
                 f"{er['kinetic']:.3g} | |")
    lines.append("")
    lines.append(f"max relative difference explicit vs implicit: {result['max_relative_difference']:.3e}")
    return "\n".join(lines)
