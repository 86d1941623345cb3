"""`workbench bench kernels`: median time per call of the geometry kernels the planner calls most, one process.

Inputs are seeded chart points near the compartments' configurations; pairs for distances are 0.05 rad apart in u
(a typical planner edge). Each call is timed on its own with perf_counter_ns; the median over `repeats` calls is
reported in microseconds.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from workbench.context import Workspace

KERNELS = ("phi", "phi_dphi", "project", "tangent_basis", "inverse_retract", "explicit_distance_euclidean",
           "explicit_distance_kinetic", "implicit_distance_euclidean", "implicit_distance_kinetic", "valid",
           "valid_batch_per_state")


def _median_us(fn: Callable[[int], object], n: int, per: int = 1) -> float:
    times = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter_ns()
        fn(i)
        times[i] = (time.perf_counter_ns() - t0) / 1e3 / per
    return float(np.median(times))


def run(ws: Workspace, repeats: int = 2000, seed: int = 0) -> dict[str, dict[str, float]]:
    """Median microseconds per call of every kernel in KERNELS."""
    rng = np.random.default_rng(seed)
    ex, im = ws.explicit, ws.implicit
    U = ex.sample(rng, 256)
    pairs = []
    for u in U:
        for _ in range(20):
            v = u + 0.05 * rng.standard_normal(8) / np.sqrt(8)
            if ex.is_valid(v) and ex.is_valid(0.5 * (u + v)):
                pairs.append((u, v))
                break
    Qa = np.array([ex.phi(a) for a, _ in pairs])
    Qb = np.array([ex.phi(b) for _, b in pairs])
    noisy = Qa + 1e-2 * rng.standard_normal(Qa.shape)
    edges = [np.linspace(qa, qb, 32) for qa, qb in zip(Qa, Qb, strict=True)]
    m = len(pairs)
    geo = {(r, g): ws.geometry(r, g) for r in ("explicit", "implicit") for g in ("euclidean", "kinetic")}
    checker = ws.collision
    kernels: dict[str, tuple[Callable[[int], object], int]] = {
        "phi": (lambda i: ex.try_phi(U[i % len(U)]), 1),
        "phi_dphi": (lambda i: ex.phi_dphi(U[i % len(U)]), 1),
        "project": (lambda i: im.project(noisy[i % m]), 1),
        "tangent_basis": (lambda i: im.tangent_basis(Qa[i % m]), 1),
        "inverse_retract": (lambda i: im.inverse_retract(Qa[i % m], Qb[i % m]), 1),
        "explicit_distance_euclidean": (lambda i: geo["explicit", "euclidean"].distance(*pairs[i % m]), 1),
        "explicit_distance_kinetic": (lambda i: geo["explicit", "kinetic"].distance(*pairs[i % m]), 1),
        "implicit_distance_euclidean": (lambda i: geo["implicit", "euclidean"].distance(Qa[i % m], Qb[i % m]), 1),
        "implicit_distance_kinetic": (lambda i: geo["implicit", "kinetic"].distance(Qa[i % m], Qb[i % m]), 1),
        "valid": (lambda i: checker.valid(Qa[i % m]), 1),
        "valid_batch_per_state": (lambda i: checker.valid_batch(edges[i % m]), 32),
    }
    out = {}
    for name in KERNELS:
        fn, per = kernels[name]
        for i in range(min(50, repeats)):  # warm up
            fn(i)
        n = repeats if per == 1 else max(50, repeats // 16)
        out[name] = {"median_us": _median_us(fn, n, per)}
    return out


def format_table(result: dict[str, dict[str, float]], targets: dict[str, float] | None = None) -> str:
    lines = ["| kernel | median (us) | target (us) |", "|---|---:|---:|"]
    for name, v in result.items():
        t = (targets or {}).get(name)
        lines.append(f"| {name} | {v['median_us']:.1f} | {'' if t is None else t} |")
    return "\n".join(lines)


TARGETS = {"phi": 15, "phi_dphi": 40, "explicit_distance_euclidean": 80, "explicit_distance_kinetic": 80,
           "implicit_distance_euclidean": 400, "implicit_distance_kinetic": 400, "valid": 100,
           "valid_batch_per_state": 60}
