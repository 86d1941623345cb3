"""Paths on the grasp manifold in either representation: dense joint paths along the local curves, and induced
lengths under the reporting measures. Every function takes a manifold (explicit or implicit) and asks it, never
its name.

A path is (N, point_dim) planning points: chart parameters u for the explicit manifold, configurations q for the
implicit one. Its local curves are the chords in u through phi, or the projected joint-space chords.
"""

from __future__ import annotations

import numpy as np

from workbench.errors import WorkbenchError
from workbench.geometry.metrics import Euclidean, KineticEnergy
from workbench.geometry.names import MEASURES

LENGTH_STEP = 0.02  # rad: the largest joint motion of one sub-step when measuring a path's length


def substeps(manifold, path: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Sub-step end points (K, point_dim) and (K, point_dim) along the path's local curves, each segment cut into
    equal parameter steps so that no joint moves more than `step` (rad) between its vertices' configurations.
    WorkbenchError (ChartError or ProjectionError) when a curve leaves the manifold's domain."""
    path = np.asarray(path, dtype=float)
    Qv = manifold.configurations(path)
    starts, ends = [], []
    for a, b, qa, qb in zip(path[:-1], path[1:], Qv[:-1], Qv[1:], strict=True):
        m = max(1, int(np.ceil(np.max(np.abs(qb - qa)) / step)))
        pts, ok = manifold.curve_points(a, b, np.linspace(0.0, 1.0, m + 1))
        if not ok.all():
            raise WorkbenchError("a local curve of the path left the manifold's projection basin")
        starts.append(pts[:-1])
        ends.append(pts[1:])
    dim = path.shape[1]
    return (np.concatenate(starts), np.concatenate(ends)) if starts else (np.empty((0, dim)), np.empty((0, dim)))


def induced_lengths(manifold, path: np.ndarray, step: float = LENGTH_STEP) -> dict[str, float]:
    """Induced lengths {measure: L} of a path under each of MEASURES (the Euclidean and the kinetic-energy
    metric), whatever metric it was planned under: the sum over sub-steps (`substeps`) of the G-norm of the step's
    joint displacement at its midpoint (explicit: Dphi du; implicit: the step's tangent component). All sub-steps
    are evaluated in one batch."""
    metrics = {"euclidean": Euclidean(), "kinetic": KineticEnergy(manifold.robot)}
    P0, P1 = substeps(manifold, path, step)
    if len(P0) == 0:
        return dict.fromkeys(MEASURES, 0.0)
    Q, V = manifold.step_velocities(P0, P1)
    return {name: float(np.sum(np.sqrt(np.einsum("ki,kij,kj->k", V, metrics[name].matrix_batch(Q), V))))
            for name in MEASURES}


def dense_configurations(manifold, path: np.ndarray, step: float = 0.01) -> np.ndarray:
    """Joint configurations (K, 14) along the path's own local curves, no joint moving more than `step` (rad)
    between consecutive states: what a retimer's spline may interpolate without leaving the grasp manifold by more
    than O(step^2). The path's own vertices are kept exactly. WorkbenchError when a curve leaves the domain."""
    path = np.asarray(path, dtype=float)
    Qv = manifold.configurations(path)
    out = [Qv[:1]]
    for a, b, qa, qb in zip(path[:-1], path[1:], Qv[:-1], Qv[1:], strict=True):
        k = max(1, int(np.ceil(np.max(np.abs(qb - qa)) / step)))
        Q, ok = manifold.curve_configurations(a, b, np.arange(1, k) / k)
        if not ok.all():
            raise WorkbenchError(f"the path's local curve between two waypoints leaves the {manifold.representation} "
                                 "manifold's domain: the motion cannot be turned into joint configurations")
        out += [Q, qb[None]]
    return np.concatenate(out)
