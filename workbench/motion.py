"""From a planned path to an executable motion: SCP smoothing under the planning metric, TOPP-RA retiming, and the
session records of both. Plain functions used by the CLI and by the app's worker."""

from __future__ import annotations

import time

import numpy as np

from workbench.context import Workspace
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
            raise ValueError("a path point lies outside the explicit chart")
        return Q
    return np.asarray(path, dtype=float)


def smoothed_result(ws: Workspace, representation: str, metric: str, path: np.ndarray,
                    label: str = "smoothed") -> tuple[MotionResult, object]:
    """Smooth and retime a path; the session record (trajectory attached) and the SCPResult."""
    res = smooth(ws, representation, metric, path)
    Q = configurations(ws, representation, res.path)
    t0 = time.perf_counter()
    traj = retime(Q, ws.robot.limits)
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
