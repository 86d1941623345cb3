"""Clearance rows of the collision pairs near a configuration, with their gradients in joint space.

Every row is the separation n^T (p_b - p_a) (m) of two points fixed to bodies along a world-frame unit normal n held
constant. Moving the points with their bodies gives the first-order change n^T (J_pb - J_pa) dq, where J_p (3x14)
is the world-frame linear velocity Jacobian of a point p fixed to its body's parent joint: J_p = J_v - [p - o]_x J_w
from the joint's LOCAL_WORLD_ALIGNED Jacobian (J_v; J_w) with origin o. Geometry fixed to the world (the shelf,
joint 0) has J_p = 0.

- WITNESS rows: the pair's signed distance itself, with its witness points p_a on a, p_b on b and the normal n
  from a to b (the distance's gradient wherever the closest features are unique).
- SUPPORT rows: a flat box contact (the book above a shelf board) makes the witness linearization blind to the
  corners that rotate towards the plane, so each corner of a moving box in a pair gets a row of its own: its
  distance to the separating plane through the other body's witness point. At the query configuration every
  support row is >= its pair's witness row. A fixed box needs none: its corner rows would share the witness row's
  gradient with a larger value, so the witness row already implies them.

Only pairs closer than `check_distance` get rows: the conservative sphere checker (a `CollisionChecker` whose every
pair has that margin) rules out the configurations where no pair is that close and, elsewhere, the pairs it can
clear; among the others, `query` flags the near pairs by coal's narrow phase with that security margin and takes the
witness points from coal's exact distance query (GJK/EPA to `gjk_tolerance`); `witness_rows_batch` (the path
objective's) runs GJK compiled on the checker's own vertex sets instead (`kernels.hulls.closest_points_batch`) and
asks coal only for pairs that touch or overlap. Without the sphere checker: coal's dynamic AABB tree through
pinocchio over all pairs. This owns its own pinocchio Data and GeometryData, so it never disturbs the workspace's
collision checker.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from workbench.collision import CollisionChecker
from workbench.kernels.clearance import TOUCHING
from workbench.kernels.clearance import penalty_batch as compiled_penalty_batch
from workbench.kernels.hulls import closest_points_batch
from workbench.kernels.kinematics import point_normal_rows

WITNESS, SUPPORT = 0, 1
CLOSEST_ITERATIONS = 64  # GJK iterations per pair in `witness_rows_batch` (they converge in ~5-15)
_GATES: dict[tuple[int, float], tuple[object, CollisionChecker]] = {}


def clearance_gate(robot, check_distance: float) -> CollisionChecker:
    """A collision checker of `robot` with margin `check_distance` on every pair (the ClearanceModel's pairs and
    margins), built once per robot and distance: its sphere checker proves that no pair is within that distance."""
    key = (id(robot), float(check_distance))
    held = _GATES.get(key)
    if held is None or held[0] is not robot:
        held = (robot, CollisionChecker(robot, margin=float(check_distance)))
        _GATES[key] = held
    return held[1]


@dataclass(frozen=True)
class Clearance:
    """Clearance rows at one configuration q, for the pairs closer than the check distance.

    pairs (K,): index into the geometry model's collision pairs (repeated for support rows); kind (K,): WITNESS or
    SUPPORT; value (K,): n^T (p_b - p_a) in m (the signed distance for witness rows); gradient (K, 14): d value / d q
    (m/rad). The row's geometry, all world frame at q: normal (K, 3), point_a / point_b (K, 3) and the parent joints
    joint_a / joint_b (K,) the points are fixed to (0 = the world)."""

    pairs: np.ndarray
    kind: np.ndarray
    value: np.ndarray
    gradient: np.ndarray
    normal: np.ndarray
    point_a: np.ndarray
    point_b: np.ndarray
    joint_a: np.ndarray
    joint_b: np.ndarray

    @staticmethod
    def empty() -> Clearance:
        z3 = np.zeros((0, 3))
        zi = np.zeros(0, dtype=np.int64)
        return Clearance(zi, np.zeros(0, dtype=np.int8), np.zeros(0), np.zeros((0, 14)), z3, z3, z3, zi, zi)


@dataclass(frozen=True)
class WitnessRows:
    """Witness rows of a batch of configurations (`ClearanceModel.witness_rows_batch`): state (K,) the row's index
    into the batch, and pairs, value, gradient as in `Clearance` (witness rows only; state i's rows in the order
    `query(Q[i], support=False)` gives them)."""

    state: np.ndarray
    pairs: np.ndarray
    value: np.ndarray
    gradient: np.ndarray


class ClearanceModel:
    """Near-pair clearance rows and their joint-space gradients for the workspace's collision model."""

    def __init__(self, collision: CollisionChecker, check_distance: float = 0.05,
                 gjk_tolerance: float = 1e-9) -> None:
        self.model = collision.model
        self.geom_model = collision.geom_model
        self.check_distance = float(check_distance)
        self.data = self.model.createData()
        self.geom_data = pin.GeometryData(self.geom_model)
        for req in self.geom_data.collisionRequests:
            req.security_margin = self.check_distance
            req.num_max_contacts = 1
        for req in self.geom_data.distanceRequests:  # witness points to ~1e-9 m (coal's default 1e-6 is noisy)
            req.gjk_tolerance = gjk_tolerance
            req.epa_tolerance = gjk_tolerance
        self._broadphase = pin.BroadPhaseManager_DynamicAABBTreeCollisionManager(self.model, self.geom_model,
                                                                                 self.geom_data)
        self._gate = clearance_gate(collision.robot, self.check_distance) if collision.fast else None
        self._results = list(self.geom_data.collisionResults)
        self._is_collision = [r.isCollision for r in self._results]
        self._flagged: list[int] = []
        objs = self.geom_model.geometryObjects
        self.pair_geoms = np.array([(p.first, p.second) for p in self.geom_model.collisionPairs], dtype=np.int64)
        self.pair_joints = np.array([(objs[int(a)].parentJoint, objs[int(b)].parentJoint) for a, b in self.pair_geoms],
                                    dtype=np.int64)
        # per pair (joint a, joint b, geometry a, geometry b) as Python ints: the hot loop indexes these
        self._pair_info = [(int(ja), int(jb), int(ga), int(gb))
                           for (ja, jb), (ga, gb) in zip(self.pair_joints, self.pair_geoms, strict=True)]
        self._placements, self._parents = collision.robot.kinematic_arrays()  # for the batched gradients
        self._penalty_args: tuple | None = None  # `penalty_kernel_args`, built on first use
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
        # local corners (8, 3) of every box geometry that moves, in its geometry frame
        self.box_corners = {i: signs * np.asarray(go.geometry.halfSide, dtype=float)
                            for i, go in enumerate(objs)
                            if type(go.geometry).__name__ == "Box" and go.parentJoint != 0}

    def maybe_near(self, Q: np.ndarray) -> np.ndarray:
        """(N,) bool for configurations Q (N, 14): False where the sphere checker proves that no pair is closer than
        the check distance (then `query` returns no rows), in one batch."""
        if self._gate is None:
            return np.ones(len(Q), dtype=bool)
        return ~self._gate.certainly_free(Q)

    def near_pairs(self, q: np.ndarray, gate: bool = True) -> list[int]:
        """Indices of the collision pairs closer than the check distance at q (14,) (sphere gate unless `gate` is
        False, e.g. after `maybe_near`; broad phase + margin test).

        The broad phase only refreshes the results of the pairs it visits, so the pairs flagged by the previous
        query are cleared first; every other stored result is already negative."""
        for k in self._flagged:
            self._results[k].clear()
        if self._gate is not None:  # coal's narrow phase on the pairs the sphere checker could not clear
            if gate and self._gate.certainly_free(q)[0]:
                self._flagged = []
            else:
                candidates = self._gate.uncertain_pairs(q)
                if candidates:
                    pin.updateGeometryPlacements(self.model, self.data, self.geom_model, self.geom_data, q)
                self._flagged = [k for k in candidates if pin.computeCollision(self.geom_model, self.geom_data, k)]
        elif pin.computeCollisions(self.model, self.data, self._broadphase, q, False):
            self._flagged = [k for k, flag in enumerate(self._is_collision) if flag()]
        else:  # nothing within the check distance: skip the scan over every pair's result
            self._flagged = []
        return self._flagged

    def query(self, q: np.ndarray, support: bool = True, gate: bool = True) -> Clearance:
        """Clearance rows (witness rows, plus box support rows when `support`) of the pairs closer than the check
        distance at q (14,) (`gate` as in `near_pairs`)."""
        flagged = self.near_pairs(q, gate)
        if not flagged:
            return Clearance.empty()
        pin.computeJointJacobians(self.model, self.data, q)
        pairs, kinds, normals, pas, pbs, jas, jbs, dist = [], [], [], [], [], [], [], []
        for k in flagged:
            res = pin.computeDistance(self.geom_model, self.geom_data, k)
            n = res.normal
            pa, pb = res.getNearestPoint1(), res.getNearestPoint2()
            ja, jb, ga, gb = self._pair_info[k]
            pairs.append(k)
            kinds.append(WITNESS)
            dist.append(res.min_distance)
            normals.append(n)
            pas.append(pa)
            pbs.append(pb)
            jas.append(ja)
            jbs.append(jb)
            if not support:
                continue
            for gid, on_b in ((gb, True), (ga, False)):
                corners = self.box_corners.get(gid)
                if corners is None:
                    continue
                M = self.geom_data.oMg[gid]
                V = corners @ M.rotation.T + M.translation  # world corners (8, 3)
                # b's corners above the plane through pa: n.(v - pa); a's corners below the plane through pb
                val = (V - pa) @ n if on_b else (pb - V) @ n
                V = V[val < self.check_distance]
                m = len(V)
                pairs.extend([k] * m)
                kinds.extend([SUPPORT] * m)
                dist.extend([np.nan] * m)
                normals.extend([n] * m)
                pas.extend(V if not on_b else [pa] * m)
                pbs.extend(V if on_b else [pb] * m)
                jas.extend([ja] * m)
                jbs.extend([jb] * m)
        N, PA, PB = np.array(normals), np.array(pas), np.array(pbs)
        JA, JB = np.array(jas, dtype=np.int64), np.array(jbs, dtype=np.int64)
        kind = np.array(kinds, dtype=np.int8)
        value = np.array(dist)
        sup = kind == SUPPORT
        value[sup] = np.einsum("ki,ki->k", N[sup], PB[sup] - PA[sup])
        grad = self.normal_rows(JB, PB, N) - self.normal_rows(JA, PA, N)
        return Clearance(np.array(pairs, dtype=np.int64), kind, value, grad, N, PA, PB, JA, JB)

    def witness_rows_batch(self, Q: np.ndarray) -> WitnessRows:
        """The witness rows of every configuration of Q (N, 14) (each state's rows those of `query(q, support=False)`,
        up to the choice among equally close witness points), in one batch: the sphere checker's uncertain pairs of
        all states in one compiled call, their distances and witness points by GJK on the checker's own vertex sets
        in another (`kernels.hulls.closest_points_batch`, to 1e-10 m), coal's distance query only for the pairs that
        touch or overlap (a penetration, which GJK alone does not measure), and the gradients from the compiled
        forward kinematics (`point_rows`) instead of pinocchio's Jacobians per state."""
        Q = np.ascontiguousarray(Q, dtype=float).reshape(-1, 14)
        if self._gate is None:  # no sphere checker: the per-state queries (coal's broad phase), concatenated
            got = [self.query(q, support=False) for q in Q]
            return WitnessRows(np.repeat(np.arange(len(Q)), [len(c.pairs) for c in got]).astype(np.int64),
                               np.concatenate([c.pairs for c in got]) if got else np.zeros(0, dtype=np.int64),
                               np.concatenate([c.value for c in got]) if got else np.zeros(0),
                               np.concatenate([c.gradient for c in got]) if got else np.zeros((0, 14)))
        counts, members = self._gate.uncertain_pairs_batch(Q)
        geom_info, geom_local, vertices = self._gate.fast_model.hulls[:3]
        value, points = closest_points_batch(Q, counts, members, self.pair_geoms, self._placements, self._parents,
                                             geom_info, geom_local, vertices, CLOSEST_ITERATIONS)
        state = np.repeat(np.arange(len(Q), dtype=np.int64), counts)
        point_a, point_b = points[:, 0], points[:, 1]
        normal = point_b - point_a  # from a to b, as coal's; unit below (|b - a| is the distance)
        for k in np.flatnonzero(value < 0.0).tolist():  # touching or overlapping: coal's distance (EPA) decides
            pin.updateGeometryPlacements(self.model, self.data, self.geom_model, self.geom_data, Q[state[k]])
            res = pin.computeDistance(self.geom_model, self.geom_data, int(members[k]))
            value[k] = res.min_distance
            point_a[k], point_b[k], normal[k] = res.getNearestPoint1(), res.getNearestPoint2(), res.normal
        near = np.flatnonzero(value < self.check_distance)
        if not len(near):
            zi = np.zeros(0, dtype=np.int64)
            return WitnessRows(zi, zi, np.zeros(0), np.zeros((0, 14)))
        state, pairs, value = state[near], members[near], value[near]
        point_a, point_b, normal = point_a[near], point_b[near], normal[near]
        normal /= np.linalg.norm(normal, axis=1)[:, None]
        joints = self.pair_joints[pairs]
        grad = self.point_rows(Q, state, joints[:, 1], point_b, normal) - self.point_rows(
            Q, state, joints[:, 0], point_a, normal)
        return WitnessRows(state, pairs, value, grad)

    @property
    def penalty_kernel_args(self) -> tuple | None:
        """The compiled clearance penalty's arguments between S and the margins (`kernels.clearance.penalty_batch`:
        the gate's members and sphere arrays, the pairs' geometries and parent joints, the vertex sets), or None
        without the sphere gate."""
        if self._gate is None:
            return None
        if self._penalty_args is None:
            model = self._gate.fast_model
            self._penalty_args = (*self._gate.members_csr, *model.args, self.pair_geoms,
                                  np.ascontiguousarray(self.pair_joints - 1), *model.hulls[:3])
        return self._penalty_args

    def penalty_batch(self, S: np.ndarray, margins: np.ndarray, buffer: float) -> tuple[float, np.ndarray]:
        """(total, G) over the witness rows of the configurations S (K, 14) with gap = (margins[pair] + buffer -
        value) / buffer > 0 (margins (M,) m per collision pair, buffer m; every such row must lie within the check
        distance): total = the sum of their gap^2, G (K, 14) the gradient of each state's share in its q (1/rad).
        In one compiled call from the sphere gate to the rows (`kernels.clearance.penalty_batch`) unless a gated pair
        touches or overlaps, where GJK gives no witness: then from `witness_rows_batch`, which asks coal there."""
        S = np.ascontiguousarray(S, dtype=float).reshape(-1, 14)
        margins = np.ascontiguousarray(margins, dtype=float)
        if float(np.max(margins)) + buffer > self.check_distance * (1.0 + 1e-12):
            raise ValueError(f"penalized rows up to {float(np.max(margins)) + buffer} m lie beyond the check distance "
                             f"{self.check_distance} m")
        if self._gate is not None:
            status, total, G = compiled_penalty_batch(S, *self.penalty_kernel_args, margins, float(buffer),
                                                      CLOSEST_ITERATIONS)
            if status != TOUCHING:
                return float(total), G
        G = np.zeros((len(S), 14))
        rows = self.witness_rows_batch(S)
        gap = (margins[rows.pairs] + buffer - rows.value) / buffer
        act = gap > 0
        if not act.any():
            return 0.0, G
        gap = gap[act]
        np.add.at(G, rows.state[act], ((-2.0 / buffer) * gap)[:, None] * rows.gradient[act])
        return float(gap @ gap), G

    def point_rows(self, Q: np.ndarray, state: np.ndarray, joints: np.ndarray, points: np.ndarray,
                   normals: np.ndarray) -> np.ndarray:
        """n_k^T J_{p_k} (K, 14) for world points p_k (K, 3) fixed to pinocchio joints (K,) at configurations
        Q[state_k], along normals n_k (K, 3): column i is a_i . ((p_k - o_i) x n_k) for every joint i that moves
        joint_k's frame (a_i, o_i: joint i's world z axis and origin), zero otherwise (and for joint 0, the world);
        one compiled call (`kernels.kinematics.point_normal_rows`). Equals `normal_rows` at each state."""
        return point_normal_rows(np.ascontiguousarray(Q, dtype=float), np.ascontiguousarray(state, dtype=np.int64),
                                 np.ascontiguousarray(joints, dtype=np.int64) - 1, np.ascontiguousarray(points),
                                 np.ascontiguousarray(normals), self._placements, self._parents)

    def normal_rows(self, joints: np.ndarray, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """n_k^T J_{p_k} (K, 14) for world points p_k (K, 3) fixed to joints (K,), along normals n_k (K, 3), at the
        configuration of the last query: n^T J_v - (n x r)^T J_w with r = p - o_joint (zero rows for joint 0)."""
        out = np.zeros((len(joints), 14))
        for joint in set(joints.tolist()) - {0}:
            sel = np.flatnonzero(joints == joint)
            J = pin.getJointJacobian(self.model, self.data, joint, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            r = points[sel] - self.data.oMi[joint].translation
            n = normals[sel]
            nxr = np.empty_like(n)  # n x r, written out (np.cross is slow on small arrays)
            nxr[:, 0] = n[:, 1] * r[:, 2] - n[:, 2] * r[:, 1]
            nxr[:, 1] = n[:, 2] * r[:, 0] - n[:, 0] * r[:, 2]
            nxr[:, 2] = n[:, 0] * r[:, 1] - n[:, 1] * r[:, 0]
            out[sel] = n @ J[:3] - nxr @ J[3:]
        return out
