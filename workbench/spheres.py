"""Sphere model of the bimanual scene for the compiled fast checker (`workbench.kernels.spheres`).

Built from the collision checker's own geometry, so that it is conservative against coal by construction:

- every convex hull of a Panda link (coal's Convex, in its geometry frame) is cut into convex pieces by a grid aligned
  with the hull's principal axes (slabs along the longest axis, a few cells across it), and each piece gets one
  sphere or one box (whichever reaches less far beyond the hull) that contains all the piece's vertices. A convex
  piece lies in a ball (a box) iff its vertices do, and the pieces cover the hull, so the primitives cover the hull.
  Piece vertices are computed exactly: clipping conv(V) by a half-space gives conv(V inside plus every segment
  between V's points crossing the plane, cut at the plane);
- the finger pads, the shelf boards, the wall and the book are coal Boxes and stay those boxes (the book is carried
  by the left arm's joint 7);
- bodies are links (all geometries of one link share their pairs), and the pairs and margins are the checker's:
  a body pair is checked when some pair of their geometries is, with the largest of those margins, plus
  MARGIN_TOLERANCE so that coal's own tolerance never decides between the two.

Each body also has a bounding sphere (the smallest sphere found around all its vertices) for a first, cheap test.
`verify_cover` checks the covering on every vertex whenever a geometry is built or loaded. Where the spheres cannot
clear a pair, the kernels decide on the checker's geometries themselves, kept as vertex sets (`hull_arrays`, the
`hulls` of a SphereModel): the hull points of each Convex, the corners of each Box.
The geometry is built once per robot model (`sphere_geometry`, cached) and combined with each checker's margins
(`SphereModel`). Frames: sphere centres are in their parent joint's frame (world for fixed bodies), metres.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
import weakref
from dataclasses import dataclass
from pathlib import Path

import coal
import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

from workbench.kernels.spheres import MOVING, WORLD, WORLD_GROUP, world_group_rows

MARGIN_TOLERANCE = 1e-5  # m added to every pair's margin for "free", taken off it for "colliding": near-ties go to coal
RADIUS_PAD = 1e-9  # m added to every computed radius (floating-point slack of the covering)
SLAB_FACTOR = 0.5  # slab thickness along the longest axis, as a fraction of the cross-section cell size
MAX_CELLS = (24, 4, 3)  # at most this many cells along each principal axis


@dataclass(frozen=True)
class Body:
    """One body of the model: `name` (a link such as 'left_panda_hand', a shelf box, 'book') and `geoms` (the
    checker's geometry indices it stands for)."""

    name: str
    geoms: tuple[int, ...]


@dataclass(frozen=True)
class SphereGeometry:
    """The margin-free part of the model: spheres, boxes and bodies (see `workbench.kernels.spheres` for shapes).
    Sphere rows: each body's covering spheres, body after body; then one bounding sphere per body; then two rows per
    body group (the kernels' per-state group boxes: placeholders, or the box itself for a group of the world).
    `sphere_body` (S,) and `box_body` (K,) give each primitive's body (-1 for those rows); `geom_body` maps the
    checker's geometry indices to bodies."""

    placements: np.ndarray
    parents: np.ndarray
    sph_parent: np.ndarray
    sph_local: np.ndarray
    sphere_body: np.ndarray
    body_info: np.ndarray
    box_parent: np.ndarray
    box_local: np.ndarray
    box_half: np.ndarray
    box_body: np.ndarray
    bodies: tuple[Body, ...]
    geom_body: np.ndarray


@dataclass(frozen=True)
class SphereModel:
    """A SphereGeometry with one checker's body pairs and margins: `pair_ab` (P, 3) body indices and run ends (see
    `workbench.kernels.spheres`), `pair_margin` (P,) m (coal's margin + MARGIN_TOLERANCE). `pair_members[p]`: the
    checker's pair indices (into `checker.pairs`, i.e. coal's collision pairs) that body pair p stands for; `hulls`:
    those pairs' geometries as vertex sets, with their margins (`hull_arrays`). `args` is the argument tuple of the
    certainly-free kernels after Q, `classify_args` that of the classify kernels."""

    geometry: SphereGeometry
    pair_ab: np.ndarray
    pair_margin: np.ndarray
    pair_members: tuple[tuple[int, ...], ...] = ()
    hulls: tuple = ()

    @property
    def args(self) -> tuple:
        g = self.geometry
        return (g.placements, g.parents, g.sph_parent, g.sph_local, g.body_info, g.box_parent, g.box_local,
                g.box_half, self.pair_ab, self.pair_margin)

    @property
    def classify_args(self) -> tuple:
        return (*self.args, self.hulls)


# ------------------------------------------------------------------------------------------------ covering
def clip_points(P: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Points whose convex hull is conv(P) ∩ {x : normal·x <= offset}: the points inside plus every segment between
    an inside and an outside point cut at the plane. P (n, 3); returns (m, 3), m = 0 when the half-space misses."""
    s = P @ normal - offset
    inside, outside = P[s <= 0], P[s > 0]
    if len(outside) == 0 or len(inside) == 0:
        return P if len(outside) == 0 else np.empty((0, 3))
    si, so = s[s <= 0], s[s > 0]
    t = si[:, None] / (si[:, None] - so[None, :])  # in [0, 1): where each segment crosses the plane
    cut = inside[:, None, :] + t[..., None] * (outside[None, :, :] - inside[:, None, :])
    return _extreme(np.concatenate([inside, cut.reshape(-1, 3)]))


def _extreme(P: np.ndarray) -> np.ndarray:
    """The hull's vertices of P (n, 3), or P itself when it is flat (Qhull needs a full-dimensional set)."""
    if len(P) < 5:
        return P
    try:
        return P[ConvexHull(P).vertices]
    except QhullError:
        return P


def enclosing_sphere(P: np.ndarray) -> tuple[np.ndarray, float]:
    """A sphere (centre (3,), radius) containing every point of P (n, 3): the smaller of trimesh's minimum n-sphere
    and the bounding box's centre, with the radius measured to the farthest point (plus RADIUS_PAD)."""
    candidates = [0.5 * (P.min(axis=0) + P.max(axis=0))]
    if len(P) >= 5:
        try:
            c, _ = trimesh.nsphere.minimum_nsphere(P)
            if np.all(np.isfinite(c)):
                candidates.append(np.asarray(c, dtype=float))
        except Exception:  # degenerate point sets (flat pieces): the box centre is enough
            pass
    best = min(candidates, key=lambda c: float(np.max(np.linalg.norm(P - c, axis=1))))
    return best, float(np.max(np.linalg.norm(P - best, axis=1))) + RADIUS_PAD


@dataclass(frozen=True)
class Cover:
    """Primitives covering one convex hull, in the hull's frame: spheres (centres (k, 3), radii (k,)) and boxes
    (rotations (l, 3, 3) with the box axes as columns, centres (l, 3), half sides (l, 3)), metres."""

    centres: np.ndarray
    radii: np.ndarray
    box_rotations: np.ndarray
    box_centres: np.ndarray
    box_halves: np.ndarray


def _overshoot(hull: trimesh.Trimesh, points: np.ndarray) -> float:
    """Largest distance (m) from the points (n, 3) to the hull (0 for points inside): how far a primitive through
    these surface points reaches beyond the geometry it covers."""
    outside = ~hull.contains(points)
    if not outside.any():
        return 0.0
    _, dist, _ = trimesh.proximity.closest_point(hull, points[outside])
    return float(dist.max())


_SPHERE_DIRECTIONS = trimesh.creation.icosphere(subdivisions=2).vertices  # 162 unit vectors


def cover_hull(V: np.ndarray, slab_factor: float = SLAB_FACTOR, max_cells: tuple[int, int, int] = MAX_CELLS,
               boxes: bool = True) -> Cover:
    """Spheres and boxes covering conv(V), V (n, 3) in any frame.

    The grid is aligned with the principal axes of V (descending extents e1 >= e2 >= e3): n2 = round(e2 / e3) cells
    across the second axis, none across the third, slabs along the first of thickness slab_factor times the
    cross-section cell size. Each non-empty cell's piece of the hull is covered by its enclosing sphere or, when
    `boxes` and it reaches less far beyond the hull, by its bounding box in the principal frame.
    """
    hull = trimesh.convex.convex_hull(V)
    V = np.asarray(hull.vertices, dtype=float)
    mean = V.mean(axis=0)
    _, _, axes = np.linalg.svd(V - mean, full_matrices=False)  # rows: principal directions
    S = (V - mean) @ axes.T
    lo, hi = S.min(axis=0), S.max(axis=0)
    order = np.argsort(-(hi - lo))
    axes, lo, hi = axes[order], lo[order], hi[order]
    if np.linalg.det(axes) < 0:
        axes[2] = -axes[2]
        lo[2], hi[2] = -hi[2], -lo[2]
    e = hi - lo
    n2 = max(1, min(max_cells[1], round(e[1] / max(e[2], 1e-9))))
    cell = max(e[1] / n2, e[2])
    n1 = max(1, min(max_cells[0], math.ceil(e[0] / (slab_factor * cell))))
    counts = (n1, n2, 1)
    edges = [np.linspace(lo[k], hi[k], counts[k] + 1) for k in range(3)]
    centres, radii, rotations, box_centres, halves = [], [], [], [], []
    for i in range(counts[0]):
        Pi = _slab(V, axes[0], mean, edges[0][i], edges[0][i + 1], i == 0, i == counts[0] - 1)
        for j in range(counts[1]):
            if len(Pi) == 0:
                break
            Pj = _slab(Pi, axes[1], mean, edges[1][j], edges[1][j + 1], j == 0, j == counts[1] - 1)
            if len(Pj) == 0:
                continue
            c, r = enclosing_sphere(Pj)
            if boxes:
                L = (Pj - mean) @ axes.T
                blo, bhi = L.min(axis=0), L.max(axis=0)
                half = 0.5 * (bhi - blo) + RADIUS_PAD
                bc = mean + axes.T @ (0.5 * (blo + bhi))
                corners = bc + box_corners(half) @ axes
                if _overshoot(hull, corners) < _overshoot(hull, c + r * _SPHERE_DIRECTIONS):
                    rotations.append(axes.T.copy())
                    box_centres.append(bc)
                    halves.append(half)
                    continue
            centres.append(c)
            radii.append(r)
    return Cover(np.array(centres).reshape(-1, 3), np.array(radii), np.array(rotations).reshape(-1, 3, 3),
                 np.array(box_centres).reshape(-1, 3), np.array(halves).reshape(-1, 3))


def _slab(P: np.ndarray, axis: np.ndarray, origin: np.ndarray, a: float, b: float, first: bool,
          last: bool) -> np.ndarray:
    """Points spanning conv(P) ∩ {a <= axis·(x - origin) <= b}; the outer sides of the first and last slabs are not
    cut (the hull ends there), so rounding never trims a vertex."""
    off = float(axis @ origin)
    if not last:
        P = clip_points(P, axis, b + off)
    if not first and len(P):
        P = clip_points(P, -axis, -(a + off))
    return P


def box_corners(half: np.ndarray) -> np.ndarray:
    """The 8 corners (8, 3) of a box with half sides `half` (3,), in its own frame."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    return signs * half


def _transform(M: np.ndarray, P: np.ndarray) -> np.ndarray:
    return P @ M[:3, :3].T + M[:3, 3]


# ------------------------------------------------------------------------------------------------ the model
def _link_of(name: str) -> str:
    return name.rsplit("_", 1)[0]


def _group_of(body: str) -> str:
    """The group a body belongs to for the kernels' run skipping: its arm, the shelf, or itself."""
    if body.startswith(("left_", "right_")):
        return body.split("_", 1)[0]
    return "shelf" if body.startswith("shelf_") else body


def build_sphere_geometry(checker, boxes: bool = True) -> SphereGeometry:
    """The sphere geometry of a CollisionChecker's geometry model (see the module docstring); with `boxes` False the
    links are covered by spheres only (the fingers stay boxes)."""
    gm = checker.geom_model
    placements, parents = checker.robot.kinematic_arrays()
    body_names: list[str] = []
    body_geoms: dict[str, list[int]] = {}
    for g, go in enumerate(gm.geometryObjects):
        name = _link_of(go.name) if go.name.startswith(("left_", "right_")) else go.name
        if name not in body_geoms:
            body_names.append(name)
            body_geoms[name] = []
        body_geoms[name].append(g)
    sph_parent, sph_local, sphere_body = [], [], []
    box_parent, box_local, box_half, box_body = [], [], [], []
    bounds, bodies, info = [], [], []
    geom_body = np.empty(len(gm.geometryObjects), dtype=np.int64)
    covers: dict[tuple[bytes, bool], Cover] = {}
    for b, name in enumerate(body_names):
        geoms = body_geoms[name]
        parent_ids = {gm.geometryObjects[g].parentJoint for g in geoms}
        if len(parent_ids) != 1:
            raise RuntimeError(f"body {name} spans several joints: {sorted(parent_ids)}")
        parent = parent_ids.pop() - 1  # pinocchio joint id -> kinematic array index; -1 = world
        geom_body[geoms] = b
        s_lo, k_lo = len(sph_parent), len(box_parent)
        points = []

        def add_box(M: np.ndarray, half: np.ndarray, b: int = b, parent: int = parent) -> None:
            box_parent.append(parent)
            box_local.append(M[:3, :4])
            box_half.append(half)
            box_body.append(b)

        for g in geoms:
            go = gm.geometryObjects[g]
            geom = go.geometry
            if geom.getSweptSphereRadius() != 0.0:
                raise RuntimeError(f"geometry {go.name} has a swept-sphere radius; the sphere model ignores it")
            M = go.placement.homogeneous
            if isinstance(geom, coal.Box):  # fingers, shelf, book: the box itself
                half = np.asarray(geom.halfSide, dtype=float)
                add_box(M, half)
                points.append(_transform(M, box_corners(half)))
            elif isinstance(geom, coal.ConvexBase):
                P = _transform(M, np.asarray(geom.points(), dtype=float))
                key = (P.tobytes(), boxes)
                if key not in covers:  # the two arms share their meshes
                    covers[key] = cover_hull(P, boxes=boxes)
                cover = covers[key]
                for c, r in zip(cover.centres, cover.radii, strict=True):
                    sph_parent.append(parent)
                    sph_local.append((*c, r))
                    sphere_body.append(b)
                for R, c, half in zip(cover.box_rotations, cover.box_centres, cover.box_halves, strict=True):
                    N = np.eye(4)
                    N[:3, :3], N[:3, 3] = R, c
                    add_box(N, half)
                points.append(P)
            else:
                raise RuntimeError(f"geometry {go.name}: unsupported type {type(geom).__name__}")
        c, r = enclosing_sphere(_extreme(np.concatenate(points)))
        bounds.append((parent, c, r))
        info.append([s_lo, len(sph_parent), k_lo, len(box_parent), -1])
        bodies.append(Body(name, tuple(geoms)))
    S = len(sph_parent)
    for b, (parent, c, r) in enumerate(bounds):  # bounding spheres after the fine ones
        info[b][4] = S + b
        sph_parent.append(parent)
        sph_local.append((*c, r))
        sphere_body.append(b)
    groups = {name: i for i, name in enumerate(dict.fromkeys(_group_of(n) for n in body_names))}
    rows = len(sph_parent)
    for _ in range(2 * len(groups)):  # placeholders: the kernels keep each group's box in these rows
        sph_parent.append(-1)
        sph_local.append((0.0, 0.0, 0.0, 0.0))
        sphere_body.append(-1)
    moving_groups = {groups[_group_of(name)] for name, (parent, _, _) in zip(body_names, bounds, strict=True)
                     if parent >= 0}
    for b, name in enumerate(body_names):
        g = groups[_group_of(name)]
        world = bounds[b][0] < 0
        fixed = MOVING if not world else WORLD if g in moving_groups else WORLD_GROUP
        info[b] += [g, rows + 2 * g, fixed]
    body_info = np.array(info, dtype=np.int64)
    box_local = np.ascontiguousarray(np.array(box_local).reshape(-1, 3, 4), dtype=float)
    box_half = np.ascontiguousarray(np.array(box_half).reshape(-1, 3), dtype=float)
    sph_local = world_group_rows(np.ascontiguousarray(sph_local, dtype=float), body_info, box_local, box_half)
    return SphereGeometry(
        placements=placements, parents=parents, sph_parent=np.array(sph_parent, dtype=np.int64),
        sph_local=sph_local, sphere_body=np.array(sphere_body, dtype=np.int64),
        body_info=body_info, box_parent=np.array(box_parent, dtype=np.int64), box_local=box_local,
        box_half=box_half, box_body=np.array(box_body, dtype=np.int64), bodies=tuple(bodies), geom_body=geom_body)


def verify_cover(geo: SphereGeometry, checker, tolerance: float = 1e-12) -> None:
    """Raise RuntimeError unless every vertex of every checked geometry (hull vertices, box corners) lies in the union
    of its body's spheres and boxes (within `tolerance` m), in the joint frame: the model's conservativeness."""
    gm = checker.geom_model
    for g, go in enumerate(gm.geometryObjects):
        P = _transform(go.placement.homogeneous, geometry_vertices(go.geometry))
        worst = float(np.max(cover_excess(geo, int(geo.geom_body[g]), P)))
        if worst > tolerance:
            raise RuntimeError(f"sphere model does not cover {go.name}: a vertex lies {worst:.3g} m outside")


def cover_excess(geo: SphereGeometry, body: int, P: np.ndarray) -> np.ndarray:
    """(n,) how far (m) each point of P (n, 3, body's joint frame) lies outside the union of the body's primitives
    (<= 0: covered), and outside its bounding sphere, whichever is larger."""
    s_lo, s_hi, k_lo, k_hi, bound = geo.body_info[body, :5]
    best = np.full(len(P), np.inf)
    for s in range(s_lo, s_hi):
        c, r = geo.sph_local[s, :3], geo.sph_local[s, 3]
        best = np.minimum(best, np.linalg.norm(P - c, axis=1) - r)
    for k in range(k_lo, k_hi):
        R, c, h = geo.box_local[k, :, :3], geo.box_local[k, :, 3], geo.box_half[k]
        local = np.abs((P - c) @ R) - h
        best = np.minimum(best, np.max(local, axis=1))  # <= 0 inside; > 0 outside (a lower bound of the distance)
    c, r = geo.sph_local[bound, :3], geo.sph_local[bound, 3]
    return np.maximum(best, np.linalg.norm(P - c, axis=1) - r)


_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_ARRAYS = ("placements", "parents", "sph_parent", "sph_local", "sphere_body", "body_info", "box_parent", "box_local",
           "box_half", "box_body", "geom_body")
CACHE_VERSION = "spheres-5"


def _cache_key(checker) -> str:
    """A digest of everything the geometry is built from: the kinematics, every geometry object, the parameters."""
    h = hashlib.sha256(CACHE_VERSION.encode())
    h.update(repr((SLAB_FACTOR, MAX_CELLS, RADIUS_PAD)).encode())
    placements, parents = checker.robot.kinematic_arrays()
    h.update(placements.tobytes())
    h.update(parents.tobytes())
    for go in checker.geom_model.geometryObjects:
        h.update(go.name.encode())
        h.update(str(go.parentJoint).encode())
        h.update(go.placement.homogeneous.tobytes())
        geom = go.geometry
        h.update(type(geom).__name__.encode())
        h.update(np.asarray(geom.halfSide if isinstance(geom, coal.Box) else geom.points(), dtype=float).tobytes())
    return h.hexdigest()[:24]


def cache_dir() -> Path:
    """Where built sphere geometries are kept: $WORKBENCH_CACHE, else ~/.cache/workbench."""
    return Path(os.environ.get("WORKBENCH_CACHE") or Path.home() / ".cache" / "workbench")


def _load(path: Path, checker) -> SphereGeometry | None:
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: np.ascontiguousarray(f[k]) for k in _ARRAYS}
            names = [str(n) for n in f["body_names"]]
    except Exception:  # a damaged or foreign file (bad zip, missing key, ...) is rebuilt, never trusted
        return None
    bodies = tuple(Body(n, tuple(int(g) for g in np.flatnonzero(arrays["geom_body"] == b)))
                   for b, n in enumerate(names))
    geo = SphereGeometry(**arrays, bodies=bodies)
    if len(geo.geom_body) != len(checker.geom_model.geometryObjects) or geo.body_info.shape[1:] != (8,):
        return None
    return geo


def _save(path: Path, geo: SphereGeometry) -> None:
    """Write atomically (temp file + rename); a cache that cannot be written is skipped."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz")
        with os.fdopen(fd, "wb") as f:
            np.savez(f, body_names=np.array([b.name for b in geo.bodies]), **{k: getattr(geo, k) for k in _ARRAYS})
        os.replace(tmp, path)
    except OSError:
        return


def sphere_geometry(checker) -> SphereGeometry:
    """build_sphere_geometry, computed once per robot model and kept on disk (`cache_dir`) under a digest of its
    inputs; every checker of one BimanualPanda shares it (margins differ between checkers, the geometry does not).
    Whatever its source, the geometry is verified to cover every vertex (`verify_cover`) before it is used."""
    robot = checker.robot
    geo = _CACHE.get(robot)
    if geo is not None and len(geo.geom_body) == len(checker.geom_model.geometryObjects):
        return geo
    try:
        path: Path | None = cache_dir() / f"{_cache_key(checker)}.npz"
    except RuntimeError:  # no home directory: build without the disk cache
        path = None
    geo = _load(path, checker) if path is not None and path.exists() else None
    if geo is not None:
        try:
            verify_cover(geo, checker)
        except Exception:  # a loaded geometry that does not cover (or does not fit) is rebuilt
            geo = None
    if geo is None:
        geo = build_sphere_geometry(checker)
        verify_cover(geo, checker)
        if path is not None:
            _save(path, geo)
    _CACHE[robot] = geo
    return geo


def pair_order_key(geo: SphereGeometry, a: int, b: int) -> int:
    """Sort key of a body pair: pairs with the shelf or the book first (where planner states come close), then the
    arms against each other and themselves."""
    arm = ("left_", "right_")
    return 1 if geo.bodies[a].name.startswith(arm) and geo.bodies[b].name.startswith(arm) else 0


def _is_solid(geo: SphereGeometry, b: int) -> bool:
    s_lo, s_hi, k_lo, k_hi = geo.body_info[b, :4]
    return s_lo == s_hi and k_hi - k_lo == 1


def sphere_model(checker, geometry: SphereGeometry | None = None) -> SphereModel:
    """The SphereModel of a CollisionChecker: its geometry pairs mapped to body pairs, each with the largest margin
    (coal's security_margin of the request) among its geometry pairs, plus MARGIN_TOLERANCE."""
    geo = sphere_geometry(checker) if geometry is None else geometry
    margins: dict[tuple[int, int], float] = {}
    for (ga, gb), req in zip(checker.pairs, checker.geom_data.collisionRequests, strict=True):
        a, b = int(geo.geom_body[ga]), int(geo.geom_body[gb])
        if a == b:
            raise RuntimeError(f"checked pair inside one body: {geo.bodies[a].name}")
        key = (min(a, b), max(a, b))
        if _is_solid(geo, key[0]) and not _is_solid(geo, key[1]):
            key = (key[1], key[0])  # the lone box second: the kernel tests the other body's bound against it
        margins[key] = max(margins.get(key, -np.inf), float(req.security_margin))
    group = geo.body_info[:, 5]
    keys = sorted(margins, key=lambda k: (pair_order_key(geo, *k), k[0], group[k[1]], k[1]))
    runs = np.arange(1, len(keys) + 1)  # pair p's run end: pairs p..end-1 share a, b's group and the margin
    start = 0
    for p in range(1, len(keys) + 1):
        if p == len(keys) or keys[p][0] != keys[start][0] or group[keys[p][1]] != group[keys[start][1]] \
                or margins[keys[p]] != margins[keys[start]] \
                or pair_order_key(geo, *keys[p]) != pair_order_key(geo, *keys[start]):
            runs[start] = p
            start = p
    index = {k: p for p, k in enumerate(keys)}
    members: list[list[int]] = [[] for _ in keys]
    for k, (ga, gb) in enumerate(checker.pairs):
        a, b = int(geo.geom_body[ga]), int(geo.geom_body[gb])
        members[index[(a, b)] if (a, b) in index else index[(b, a)]].append(k)
    pair_members = tuple(tuple(m) for m in members)
    return SphereModel(geo, np.column_stack([np.array(keys, dtype=np.int64).reshape(-1, 2), runs]),
                       np.array([margins[k] + MARGIN_TOLERANCE for k in keys], dtype=float),
                       pair_members=pair_members, hulls=hull_arrays(checker, pair_members))


def geometry_vertices(geom) -> np.ndarray:
    """Vertices (n, 3) of a coal geometry in its own frame, m: a Convex's hull points, a Box's 8 corners."""
    if isinstance(geom, coal.Box):
        return box_corners(np.asarray(geom.halfSide, dtype=float))
    if isinstance(geom, coal.ConvexBase):
        return np.asarray(geom.points(), dtype=float)
    raise RuntimeError(f"unsupported geometry type {type(geom).__name__}")


def hull_arrays(checker, pair_members: tuple[tuple[int, ...], ...]) -> tuple:
    """The `hulls` tuple of the classify kernels (`workbench.kernels.spheres`): every geometry of the checker as a
    vertex set, (parent joint, first vertex, end) per geometry, its placement in the joint frame, and for each body
    pair (in `pair_members` order) its geometry pairs with their (free, colliding) bounds, coal's security margin of
    that pair plus and minus MARGIN_TOLERANCE."""
    gm = checker.geom_model
    info, local, vertices, at = [], [], [], 0
    for go in gm.geometryObjects:
        V = geometry_vertices(go.geometry)
        info.append((go.parentJoint - 1, at, at + len(V)))  # pinocchio joint id -> kinematic array index
        local.append(go.placement.homogeneous[:3, :4])
        vertices.append(V)
        at += len(V)
    start, geoms, bounds = [0], [], []
    for members in pair_members:
        for k in members:
            margin = float(checker.geom_data.collisionRequests[k].security_margin)
            geoms.append(checker.pairs[k])
            bounds.append((margin + MARGIN_TOLERANCE, margin - MARGIN_TOLERANCE))
        start.append(len(geoms))
    return (np.array(info, dtype=np.int64).reshape(-1, 3), np.ascontiguousarray(np.array(local).reshape(-1, 3, 4)),
            np.ascontiguousarray(np.concatenate(vertices)), np.array(start, dtype=np.int64),
            np.array(geoms, dtype=np.int64).reshape(-1, 2), np.array(bounds, dtype=float).reshape(-1, 2))
