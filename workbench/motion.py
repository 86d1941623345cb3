"""From a planned path to an executable motion: SCP smoothing under the planning metric, TOPP-RA retiming, and the
session records of both. Plain functions used by the CLI and by the app's worker."""

from __future__ import annotations

import time

import numpy as np

from workbench.context import Workspace
from workbench.errors import ChartError
from workbench.planning.postprocess import measure_lengths
from workbench.session import MotionResult, Session
from workbench.timing import Trajectory, retime


def smooth(ws: Workspace, representation: str, metric: str, path: np.ndarray):
    """SCP-smooth a path (N, 8) of chart parameters or (N, 14) configurations under `metric`; an SCPResult whose
    path is valid (or the seed, with the reason in its message)."""
    from workbench.smoothing.scp import smooth_explicit, smooth_implicit

    if representation == "explicit":
        return smooth_explicit(ws, np.asarray(path, dtype=float), metric)
    return smooth_implicit(ws, np.asarray(path, dtype=float), metric)


def configurations(ws: Workspace, representation: str, path: np.ndarray) -> np.ndarray:
    """Joint configurations (N, 14) of a path in planning coordinates."""
    if representation == "explicit":
        Q, ok = ws.explicit.phi_batch(np.asarray(path, dtype=float))
        if not ok.all():
            k = int(np.argmin(ok))
            raise ChartError(f"waypoint {k} of {len(ok)} of the path lies outside the explicit chart (u = "
                             f"{np.round(np.asarray(path)[k], 4).tolist()}): the motion cannot be turned into joint "
                             "configurations; plan it again")
        return Q
    return np.asarray(path, dtype=float)


def dense_configurations(ws: Workspace, representation: str, path: np.ndarray, step: float = 0.01) -> np.ndarray:
    """Joint configurations (K, 14) along the path's own local curves (chords in u through phi, or projected
    chords), no joint moving more than `step` (rad) between consecutive states: what a retimer's spline may
    interpolate without leaving the grasp manifold by more than O(step^2)."""
    path = np.asarray(path, dtype=float)
    Q = configurations(ws, representation, path)
    out = [Q[0]]
    for a, b, qa, qb in zip(path[:-1], path[1:], Q[:-1], Q[1:], strict=True):
        k = max(1, int(np.ceil(np.max(np.abs(qb - qa)) / step)))
        for t in np.arange(1, k + 1) / k:
            if t == 1.0:
                out.append(qb)
            elif representation == "explicit":
                out.append(ws.explicit.phi(a + t * (b - a)))
            else:
                out.append(ws.implicit.project_or_raise((1 - t) * a + t * b))
    return np.array(out)


def smoothed_result(ws: Workspace, representation: str, metric: str, path: np.ndarray,
                    label: str = "smoothed") -> tuple[MotionResult, object]:
    """Smooth and retime a path; the session record (trajectory attached) and the SCPResult."""
    res = smooth(ws, representation, metric, path)
    Q = configurations(ws, representation, res.path)
    t0 = time.perf_counter()
    traj = retime(dense_configurations(ws, representation, res.path), ws.robot.limits)
    retime_s = time.perf_counter() - t0
    lengths = measure_lengths(ws, representation, res.path)
    record = MotionResult(
        label=label, q=np.ascontiguousarray(Q), u=np.ascontiguousarray(res.path) if representation == "explicit"
        else None, lengths={k: float(v) for k, v in lengths.items()},
        timings={"smooth": float(res.solve_time), "retime": float(retime_s), "duration": float(traj.duration)},
        **trajectory_fields(traj),
    )
    return record, res


def trajectory_fields(traj: Trajectory) -> dict[str, np.ndarray]:
    return {"trajectory_t": np.ascontiguousarray(traj.t), "trajectory_q": np.ascontiguousarray(traj.q),
            "trajectory_dq": np.ascontiguousarray(traj.dq), "trajectory_ddq": np.ascontiguousarray(traj.ddq)}


def add_smoothed(ws: Workspace, session: Session) -> tuple[Session, object]:
    """Smooth the session's planned motion under its metric, retime it, and append (or replace) 'smoothed'."""
    planned = next((r for r in session.results if r.label == "planned"), None)
    if planned is None:
        from workbench.errors import SessionError

        raise SessionError("the session has no 'planned' motion to smooth")
    path = planned.u if session.representation == "explicit" else planned.q
    record, res = smoothed_result(ws, session.representation, session.metric, path)
    session.results = [r for r in session.results if r.label != "smoothed"] + [record]
    return session, res
