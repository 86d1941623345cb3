"""From a planned path to an executable motion: SCP smoothing under the planning metric, TOPP-RA retiming, and the
session records of both. Plain functions used by the CLI and by the app's worker."""

from __future__ import annotations

import time

import numpy as np

from workbench.errors import ChartError, SmoothingError
from workbench.planning.postprocess import measure_lengths
from workbench.session import MotionResult, Session
from workbench.timing import Trajectory, retime
from workbench.workspace import Workspace

BOOK_POSE_MM = 1.0  # a compartment's stored q must hold the book within 1 mm ...
BOOK_POSE_DEG = 0.1  # ... and 0.1 degrees of the compartment's book pose
GRASP_RESIDUAL = 1e-6  # |h(q)| of a stored configuration


def check_scene(ws: Workspace) -> None:
    """Refuse a scene whose geometry is silently wrong; SceneError listing every problem, else None.

    Every command that loads a scene to plan, smooth, export, validate, serve or check it runs this, so that none
    of them passes what another refuses. Checks: each compartment's stored q holds the book at the compartment's
    pose (BOOK_POSE_MM, BOOK_POSE_DEG) with the grasp closed (|h| <= GRASP_RESIDUAL), lies within the joint ranges
    and touches nothing; no shelf box intersects either robot's base link (world-fixed pairs, which the collision
    checker skips because they cannot move)."""
    import coal

    from workbench.errors import SceneError
    from workbench.scene import COMPARTMENTS

    scene, robot = ws.scene, ws.robot
    problems = []
    limits = robot.limits
    for name in COMPARTMENTS:
        q = scene.compartments[name].q
        if q is None:
            continue  # `scene resolve` computes it; the commands that need it say so
        pose = robot.book_pose(q)
        target = scene.compartments[name].book_pose
        mm = 1e3 * float(np.linalg.norm(pose[:3, 3] - target[:3, 3]))
        cos = np.clip((np.trace(target[:3, :3].T @ pose[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
        deg = float(np.degrees(np.arccos(cos)))
        if mm > BOOK_POSE_MM or deg > BOOK_POSE_DEG:
            problems.append(f"compartment {name}: its stored q holds the book {mm:.1f} mm and {deg:.2f} degrees away "
                            f"from its book_xyz/book_rpy (tolerance {BOOK_POSE_MM:g} mm, {BOOK_POSE_DEG:g} degrees)")
            continue
        h = float(np.max(np.abs(ws.implicit.constraint(q))))
        if h > GRASP_RESIDUAL:
            problems.append(f"compartment {name}: its stored q does not close the grasp (|h| = {h:.1e})")
        outside = np.maximum(limits.q_lo - q, q - limits.q_hi)
        if outside.max() > 0:
            j = int(np.argmax(outside))
            problems.append(f"compartment {name}: its stored q puts joint {j % 7 + 1} of the "
                            f"{('left', 'right')[j // 7]} arm {outside[j]:.4f} rad beyond its range")
        elif not ws.contact.valid(q):
            problems.append(f"compartment {name}: its stored q is in collision")
    gm = ws.contact.geom_model
    fixed = [go for go in gm.geometryObjects if go.parentJoint == 0]
    bases = [go for go in fixed if go.name.startswith(("left_", "right_"))]
    boxes = [go for go in fixed if go.name.startswith("shelf_")]
    for base in bases:
        for box in boxes:
            d = coal.distance(base.geometry, coal.Transform3s(base.placement.rotation, base.placement.translation),
                              box.geometry, coal.Transform3s(box.placement.rotation, box.placement.translation),
                              coal.DistanceRequest(), coal.DistanceResult())
            if d <= 0.0:
                problems.append(f"shelf box {box.name[len('shelf_'):]!r} intersects the {base.name.split('_')[0]} "
                                f"robot's base link (panda_link0) by {-d * 1e3:.1f} mm: move the box or the base")
    if problems:
        stale = any("stored q" in p for p in problems)
        raise SceneError(f"{scene.path}: " + "; ".join(problems)
                         + ("; if the book poses or bases were edited on purpose, run `workbench scene resolve` to "
                            "recompute the compartments' configurations" if stale else ""))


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
    free = ws.contact.valid_batch(record.trajectory_q)
    if not free.all():
        k = int(np.argmin(free))
        raise SmoothingError(f"smoothing returned a motion in contact or beyond a joint limit at t = "
                             f"{record.trajectory_t[k]:.3f} s (smoother: {res.status}: {res.message}); nothing was "
                             "saved: plan again (another --seed, a larger --budget) and smooth that")
    session.results = [r for r in session.results if r.label != "smoothed"] + [record]
    return session, res
