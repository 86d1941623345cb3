"""Independent re-check of a planned path, sharing nothing with the planner but the representation's definition.

Each segment's local curve (the chord in u through phi, or the projected chord in joint space) is resampled
uniformly and refined until no joint moves more than the resolution between consecutive states. The states come
from the reference implementations, not the planner's compiled kernels: phi through frankik's IK
(`try_phi_frankik`), the projection in numpy on pinocchio's Jacobians (`project_reference`). Every state must
satisfy the grasp constraint (|h| <= 1e-8, pinocchio's kinematics and log6, not the chart), lie within the joint
limits, and be free of contact under coal's exact check of every pair (true contact, margin 0: the scene's collision
margin is the planners' buffer), on collision data of its own (never the planner's sphere prefilter): coal's dynamic
AABB tree prunes the pairs whose boxes are apart before the narrow phase (the same answer as the loop over every
pair, about 6x sooner). A segment's first state that is bit for bit the previous segment's last one
(already checked) is not checked twice.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from workbench.collision import CollisionChecker

H_TOLERANCE = 1e-8


@dataclass(frozen=True)
class PathCheck:
    """Outcome of `verify_path`: whether every state passed, how many were checked, the worst |h| and joint gap,
    and a sentence naming the first failure (empty when valid)."""

    valid: bool
    states: int
    max_constraint: float
    max_gap: float
    failure: str


def _segment_states(manifold, a: np.ndarray, b: np.ndarray, resolution: float,
                    max_states: int = 20_000) -> np.ndarray | None:
    def point(t: float) -> np.ndarray | None:
        return manifold.curve_configuration_reference(a, b, t)

    qa, qb = point(0.0), point(1.0)
    if qa is None or qb is None:
        return None
    k = max(2, int(np.ceil(2 * np.max(np.abs(qb - qa)) / resolution)))
    while k <= max_states:
        Q = []
        for t in np.linspace(0.0, 1.0, k + 1):
            q = point(float(t))
            if q is None:
                return None
            Q.append(q)
        Q = np.array(Q)
        if np.max(np.abs(np.diff(Q, axis=0))) <= resolution:
            return Q
        k *= 2
    return None


def grasp_error(robot, grasp_inv: pin.SE3, q: np.ndarray) -> np.ndarray:
    """h(q) (6,) from pinocchio's kinematics and log6 with `grasp_inv` = X_grasp^-1: the grasp's relative pose
    error, computed from the scene's grasp and nothing of the planner's."""
    XL, XR = robot.tcp_placements(q)
    return pin.log6(grasp_inv * XL.actInv(XR)).vector


def verify_path(manifold, collision: CollisionChecker, path: np.ndarray, resolution: float = 0.02) -> PathCheck:
    """Re-check every state of a path (N, manifold.point_dim) of planning points on `manifold` (explicit or
    implicit), against the geometry model of `collision` (its pairs, not its margins) with data of its own."""
    robot = manifold.robot
    gm = collision.geom_model
    gd = pin.GeometryData(gm)  # a fresh GeometryData's requests: margin 0
    pairs = pin.BroadPhaseManager_DynamicAABBTreeCollisionManager(robot.model, gm, gd)
    data = robot.model.createData()
    grasp_inv = pin.SE3(robot.scene.grasp).inverse()
    total, worst_h, worst_gap = 0, 0.0, 0.0
    last = None  # the previous segment's last state, passed: a segment starting at the same q need not repeat it
    for i, (a, b) in enumerate(itertools.pairwise(path)):
        Q = _segment_states(manifold, a, b, resolution)
        if Q is None:
            return PathCheck(False, total, worst_h, worst_gap, f"segment {i} leaves the manifold's chart or basin")
        worst_gap = max(worst_gap, float(np.max(np.abs(np.diff(Q, axis=0)))))
        if last is not None and np.array_equal(Q[0], last):
            Q = Q[1:]  # bit for bit the state checked last (the implicit curves' shared end points)
        last = Q[-1]
        for q in Q:
            total += 1
            h = float(np.max(np.abs(grasp_error(robot, grasp_inv, q))))
            worst_h = max(worst_h, h)
            if h > H_TOLERANCE:
                return PathCheck(False, total, worst_h, worst_gap, f"segment {i}: grasp constraint |h| = {h:.2e}")
            if not robot.within_limits(q):
                return PathCheck(False, total, worst_h, worst_gap, f"segment {i}: a joint leaves its limits")
            if pin.computeCollisions(robot.model, data, pairs, q, True):
                return PathCheck(False, total, worst_h, worst_gap, f"segment {i}: collision")
    return PathCheck(True, total, worst_h, worst_gap, "")
