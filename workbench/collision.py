"""Collision model: coal convex hulls of the Panda collision meshes, the shelf boxes and the book, via pinocchio.

Checked pairs: arm-arm (every left body against every right body), arm-shelf, book-shelf, book-arms except the two
grasping hands and their fingers, and self-collision within each arm except adjacent links and the pairs the Panda
SRDF marks as never or always in contact. A pair collides when its distance is below `margin` (m).
`valid(q)` also checks joint limits; `valid_batch(Q)` checks a whole edge; `distances(q)` gives signed distances with
witness points and normals (world frame) for the smoother.

Fast path: `collision_free`, `valid`, `valid_batch`, `edge_valid` and `free_batch` first ask the compiled sphere
checker (`workbench.spheres`, `workbench.kernels.spheres`: spheres and boxes that cover every hull, the same pairs
and margins; the pairs they cannot clear are decided by GJK bounds on the hulls' and boxes' own vertex sets,
`workbench.kernels.hulls`). A state it calls certainly free is free under coal too, one it calls certainly colliding
collides under coal too; every other state (some pair within 1e-5 m of its margin) goes to coal, on the pairs the
sphere checker could not clear (every other pair is certainly clear), so each answer is exactly coal's and only its
cost changes. `fast_stats` counts the states asked, how many the fast checker
found colliding and how many needed coal.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from workbench.kernels import spheres as fast_kernels
from workbench.robot import SIDES, BimanualPanda
from workbench.spheres import SphereModel, sphere_model

HAND_BODIES = ("panda_hand", "panda_leftfinger", "panda_rightfinger")


@dataclass(frozen=True)
class PairDistance:
    """Signed distance (m, negative in penetration) of one collision pair, witness points on each body and the unit
    normal from body a to body b, all in the world frame; `a`/`b` are geometry names."""

    a: str
    b: str
    distance: float
    point_a: np.ndarray
    point_b: np.ndarray
    normal: np.ndarray


def _link_of(geom_name: str) -> str:
    """'left_panda_link3_0' -> 'left_panda_link3'."""
    return geom_name.rsplit("_", 1)[0]


def _srdf_disabled(srdf_path) -> set[frozenset[str]]:
    root = ET.parse(srdf_path).getroot()
    return {frozenset((e.get("link1"), e.get("link2"))) for e in root.iter("disable_collisions")}


class CollisionChecker:
    """Collision queries for the bimanual scene. Owns its own pinocchio Data and GeometryData.

    `fast` (default True) puts the conservative sphere checker in front of coal for the yes/no queries; answers are
    coal's either way. The sphere model is built on first use (cached per robot and on disk, see `workbench.spheres`).
    """

    def __init__(self, robot: BimanualPanda, margin: float | None = None, fast: bool = True) -> None:
        scene = robot.scene
        self.robot = robot
        self.model = robot.model
        self.margin = scene.collision_margin if margin is None else margin
        gm = robot.collision_model.copy()
        for go in gm.geometryObjects:
            geom = go.geometry
            if isinstance(geom, coal.BVHModelBase):
                geom.buildConvexHull(True, "Qt")
                go.geometry = geom.convex
        for box in scene.shelf:
            gm.addGeometryObject(pin.GeometryObject(f"shelf_{box.name}", 0, 0, pin.SE3(np.eye(3), box.xyz),
                                                    coal.Box(*box.size)))
        gm.addGeometryObject(pin.GeometryObject("book", robot.joint7["left"], robot.book_frame,
                                                robot.book_in_joint7, coal.Box(*scene.book_size)))
        self.geom_model = gm
        self.pairs = self._pairs(scene.urdf_path.parent.parent / "srdf" / "panda.srdf")
        for a, b in self.pairs:
            gm.addCollisionPair(pin.CollisionPair(a, b))
        self.data = self.model.createData()
        self.geom_data = pin.GeometryData(gm)
        # links of one arm keep the scene's self-collision margin (e.g. the FR3 controller's 50 mm reflex volumes)
        self_margin = scene.self_collision_margin if margin is None else margin
        for (a, b), req in zip(self.pairs, self.geom_data.collisionRequests, strict=True):
            same_arm = self._side(a) is not None and self._side(a) == self._side(b)
            req.security_margin = max(self.margin, self_margin) if same_arm else self.margin
            req.num_max_contacts = 1
        self.names = [go.name for go in gm.geometryObjects]
        # coal's dynamic AABB tree (inflated by the margin) prunes far pairs before GJK; pinocchio's callback keeps
        # only our pairs. Measured 16 us against 126 us for the plain loop over all 557 pairs.
        self._broadphase = pin.BroadPhaseManager_DynamicAABBTreeCollisionManager(self.model, gm, self.geom_data)
        self.fast = fast
        self._fast_model: SphereModel | None = None
        self._fast_args: tuple = ()
        self._classify_args: tuple = ()
        self._fast_scratch: tuple = ()
        self._classify_one_args: tuple = ()  # classify_one's arguments after q, built once: a call starts sooner
        self._uncertain = np.empty(0, dtype=np.int64)
        self._members_csr: tuple[np.ndarray, np.ndarray] | None = None
        self.fast_stats = {"states": 0, "colliding": 0, "coal": 0}

    # ------------------------------------------------------------------------------------------ fast checker
    @property
    def fast_model(self) -> SphereModel:
        """The sphere model of this checker's pairs and margins (built on first use)."""
        if self._fast_model is None:
            model = sphere_model(self)
            g = model.geometry
            self._fast_args = model.args
            self._classify_args = model.classify_args
            self._fast_scratch = fast_kernels.checker_scratch(g.placements, g.sph_local, g.body_info, g.box_local)
            self._classify_one_args = (*model.classify_args, *self._fast_scratch, *fast_kernels.hull_scratch())
            self._uncertain = np.empty(len(model.pair_ab), dtype=np.int64)
            self._fast_model = model
        return self._fast_model

    def certainly_free(self, Q: np.ndarray) -> np.ndarray:
        """(N,) bool for configurations Q (N, 14) rad: True where the sphere checker proves every pair clear of its
        margin (then coal agrees); False says nothing. Joint limits are not looked at."""
        _ = self.fast_model
        return fast_kernels.certainly_free_batch(np.ascontiguousarray(Q, dtype=float).reshape(-1, 14),
                                                 *self._fast_args)

    @property
    def classify_args(self) -> tuple:
        """The sphere checker's arguments for the compiled classify kernels after the configurations."""
        _ = self.fast_model
        return self._classify_args

    def exact_free(self, q: np.ndarray) -> bool:
        """coal's answer for a configuration q (14,) the sphere checker left undecided (coal on the pairs it could
        not clear), counted in `fast_stats`."""
        self.fast_stats["coal"] += 1
        return self._coal_free_undecided(np.ascontiguousarray(q, dtype=float))

    def coal_free(self, q: np.ndarray) -> bool:
        """coal's answer alone: True when no checked pair is closer than its margin at q (14,)."""
        return not pin.computeCollisions(self.model, self.data, self._broadphase, q, True)

    def _coal_free_undecided(self, q: np.ndarray) -> bool:
        """coal's answer at q ((14,) float64, contiguous) on the pairs the sphere checker could not clear: every other
        pair is certainly separated by more than its margin, so this equals `coal_free(q)`."""
        model = self._fast_model
        n = fast_kernels.uncertain_pairs(q, *self._fast_args, *self._fast_scratch, self._uncertain)
        if n == 0:
            return True
        pin.updateGeometryPlacements(self.model, self.data, self.geom_model, self.geom_data, q)
        for p in self._uncertain[:n]:
            for k in model.pair_members[p]:
                if pin.computeCollision(self.geom_model, self.geom_data, k):
                    return False
        return True

    def uncertain_pairs(self, q: np.ndarray) -> list[int]:
        """Indices (ascending) of the collision pairs (`geom_model.collisionPairs`) the sphere checker cannot prove
        farther apart than their margins at q (14,): every other pair certainly is. Needs `fast`."""
        model = self.fast_model
        n = fast_kernels.uncertain_pairs(np.ascontiguousarray(q, dtype=float), *self._fast_args, *self._fast_scratch,
                                         self._uncertain)
        return sorted(k for p in self._uncertain[:n] for k in model.pair_members[p])

    def uncertain_pairs_batch(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`uncertain_pairs` of every configuration of Q (N, 14) in one compiled call: (counts (N,), pairs), state i's
        pairs (ascending) being pairs[start_i:start_i + counts[i]], start_i the sum of the counts before i; count 0
        for a state the sphere checker proves certainly free. Needs `fast`."""
        return fast_kernels.uncertain_members_batch(np.ascontiguousarray(Q, dtype=float).reshape(-1, 14),
                                                    *self.members_csr, *self._fast_args)

    @property
    def members_csr(self) -> tuple[np.ndarray, np.ndarray]:
        """The sphere model's body pairs as collision pairs, (member_start (P + 1,), member_list): body pair p stands
        for the collision pairs member_list[member_start[p]:member_start[p + 1]] (built on first use). Needs
        `fast`."""
        if self._members_csr is None:
            members = self.fast_model.pair_members
            self._members_csr = (np.concatenate([[0], np.cumsum([len(m) for m in members])]).astype(np.int64),
                                 np.array([k for m in members for k in m], dtype=np.int64))
        return self._members_csr

    def reset_fast_stats(self) -> None:
        self.fast_stats = dict.fromkeys(self.fast_stats, 0)

    def _side(self, index: int) -> str | None:
        name = self.geom_model.geometryObjects[index].name
        return name.split("_", 1)[0] if name.startswith(SIDES) else None

    def _pairs(self, srdf_path) -> list[tuple[int, int]]:
        names = [go.name for go in self.geom_model.geometryObjects]
        links = [_link_of(n) if n.startswith(SIDES) else n for n in names]
        side = [n.split("_", 1)[0] if n.startswith(SIDES) else None for n in names]
        parents = [go.parentJoint for go in self.geom_model.geometryObjects]
        disabled = _srdf_disabled(srdf_path)
        adjacent = self._adjacent_links()
        pairs = []
        for i in range(len(names)):
            for j in range(i + 1, len(names)):
                if parents[i] == 0 and parents[j] == 0:
                    continue  # both fixed to the world
                ni, nj = names[i], names[j]
                if ni == "book" or nj == "book":
                    other = nj if ni == "book" else ni
                    if side[j if ni == "book" else i] and any(links[j if ni == "book" else i].endswith(h)
                                                              for h in HAND_BODIES):
                        continue
                    pairs.append((i, j))
                    _ = other
                elif ni.startswith("shelf_") or nj.startswith("shelf_"):
                    if ni.startswith("shelf_") and nj.startswith("shelf_"):
                        continue
                    pairs.append((i, j))
                elif side[i] != side[j]:
                    pairs.append((i, j))
                else:
                    if links[i] == links[j]:
                        continue
                    li, lj = links[i].split("_", 1)[1], links[j].split("_", 1)[1]
                    if frozenset((li, lj)) in disabled or frozenset((li, lj)) in adjacent:
                        continue
                    pairs.append((i, j))
        return pairs

    def _adjacent_links(self) -> set[frozenset[str]]:
        root = ET.parse(self.robot.scene.urdf_path).getroot()
        return {frozenset((j.find("parent").get("link"), j.find("child").get("link"))) for j in root.iter("joint")}

    # ------------------------------------------------------------------------------------------ queries
    def collision_free(self, q: np.ndarray) -> bool:
        """True when no checked pair is closer than the margin at q (14,): the sphere checker first, coal when it
        cannot tell."""
        stats = self.fast_stats
        stats["states"] += 1
        if self.fast:
            _ = self.fast_model
            q = np.ascontiguousarray(q, dtype=float)
            c = fast_kernels.classify_one(q, *self._classify_one_args)
            if c:
                stats["colliding"] += c < 0
                return c > 0
            stats["coal"] += 1
            return self._coal_free_undecided(q)
        stats["coal"] += 1
        return self.coal_free(q)

    def classify(self, Q: np.ndarray) -> np.ndarray:
        """(N,) int8 for configurations Q (N, 14) rad: 1 certainly free, -1 certainly colliding, 0 for coal to
        decide (the sphere checker alone; joint limits are not looked at)."""
        _ = self.fast_model
        return fast_kernels.classify_batch(np.ascontiguousarray(Q, dtype=float).reshape(-1, 14),
                                           *self._classify_args)

    def free_batch(self, Q: np.ndarray) -> np.ndarray:
        """(N,) bool: coal's collision_free for each configuration of Q (N, 14), the sphere checker deciding first.
        Joint limits are not looked at."""
        Q = np.ascontiguousarray(Q, dtype=float).reshape(-1, 14)
        self.fast_stats["states"] += len(Q)
        c = self.classify(Q) if self.fast else np.zeros(len(Q), dtype=np.int8)
        free = c > 0
        rest = np.flatnonzero(c == 0)
        self.fast_stats["colliding"] += int(np.count_nonzero(c < 0))
        self.fast_stats["coal"] += len(rest)
        for i in rest:
            free[i] = self._coal_free_undecided(Q[i]) if self.fast else self.coal_free(Q[i])
        return free

    def valid(self, q: np.ndarray) -> bool:
        """True when q (14,) is within the joint limits and collision-free."""
        if not self.fast:
            return self.robot.within_limits(q) and self.collision_free(q)
        q = np.ascontiguousarray(q, dtype=float)
        lim = self.robot.limits
        return fast_kernels.within_box(q, lim.q_lo, lim.q_hi) and self.collision_free(q)

    def valid_batch(self, Q: np.ndarray) -> np.ndarray:
        """(N,) bool validity of the configurations Q (N, 14), e.g. the states of one edge."""
        Q = np.ascontiguousarray(Q, dtype=float).reshape(-1, 14)
        ok = self.robot.within_limits_batch(Q)
        idx = np.flatnonzero(ok)
        ok[idx] = self.free_batch(Q[idx])
        return ok

    def edge_valid(self, Q: np.ndarray) -> bool:
        """True when every state of an edge Q (N, 14) is valid. States are taken in the given order (coarse to fine
        gives the earliest exit): the sphere checker runs ahead to the first state it cannot clear, coal decides that
        one unless the sphere checker finds it certainly colliding, and the first state in collision ends the
        check."""
        Q = np.ascontiguousarray(Q, dtype=float).reshape(-1, 14)
        if not self.robot.within_limits_batch(Q).all():
            return False
        if not self.fast:
            for q in Q:
                self.fast_stats["states"] += 1
                self.fast_stats["coal"] += 1
                if not self.coal_free(q):
                    return False
            return True
        _ = self.fast_model
        i, n = 0, len(Q)
        while True:
            j, c = fast_kernels.first_undecided(Q, i, *self._classify_args)
            self.fast_stats["states"] += min(j + 1, n) - i
            if j >= n:
                return True
            if c < 0:
                self.fast_stats["colliding"] += 1
                return False
            self.fast_stats["coal"] += 1
            if not self._coal_free_undecided(Q[j]):
                return False
            i = j + 1

    def colliding_pairs(self, q: np.ndarray) -> list[tuple[str, str]]:
        """Names of every pair in collision at q (for messages and tests)."""
        pin.computeCollisions(self.model, self.data, self.geom_model, self.geom_data, q, False)
        return [
            (self.names[p.first], self.names[p.second])
            for p, r in zip(self.geom_model.collisionPairs, self.geom_data.collisionResults, strict=True)
            if r.isCollision()
        ]

    def distances(self, q: np.ndarray, max_distance: float = np.inf) -> list[PairDistance]:
        """Signed distances of every checked pair at q, keeping those below `max_distance` (m)."""
        pin.computeDistances(self.model, self.data, self.geom_model, self.geom_data, q)
        out = []
        for p, r in zip(self.geom_model.collisionPairs, self.geom_data.distanceResults, strict=True):
            if r.min_distance < max_distance:
                pa, pb = r.getNearestPoint1().copy(), r.getNearestPoint2().copy()
                out.append(PairDistance(self.names[p.first], self.names[p.second], float(r.min_distance), pa, pb,
                                        np.array(r.normal, dtype=float)))
        return out

    def min_distance(self, q: np.ndarray) -> float:
        """Smallest signed distance (m) over all checked pairs at q."""
        return min(d.distance for d in self.distances(q))
