"""The compiled sphere checker against coal: coverage of every hull, conservativeness on 10^5 states, exact answers of
the checker's fast paths, and the primitive tests on their own."""

import dataclasses

import coal
import numpy as np
import pinocchio as pin
import pytest
import trimesh

from workbench.collision import CollisionChecker
from workbench.kernels import hulls
from workbench.kernels import spheres as kern
from workbench.kernels.kinematics import joint_transforms
from workbench.spheres import MARGIN_TOLERANCE, cover_excess, cover_hull, sphere_model, verify_cover


def _geometry_points(go) -> np.ndarray:
    """Vertices (n, 3) of a geometry object in its parent joint's frame: hull vertices or box corners."""
    g = go.geometry
    if isinstance(g, coal.Box):
        h = np.asarray(g.halfSide)
        P = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    else:
        P = np.asarray(g.points())
    M = go.placement.homogeneous
    return P @ M[:3, :3].T + M[:3, 3]


def _near_states(ws, rng, n, sigma):
    """n configurations (n, 14): the stored compartment configurations plus Gaussian noise of `sigma` rad."""
    Qs = np.array([ws.scene.compartments[c].q for c in "BMT"])
    return Qs[rng.integers(0, 3, n)] + sigma * rng.standard_normal((n, 14))


def _closest_pair_gap(cc: CollisionChecker, q: np.ndarray) -> float:
    """min over the pairs the spheres leave open at q of (hull distance - the pair's margin), m, by GJK run to
    convergence (exact to ~1e-12 m); inf when the spheres clear every pair."""
    geom_info, _, vertices = cc.fast_model.hulls[:3]
    poses = _member_poses(cc, q)
    gap = np.inf
    for k in cc.uncertain_pairs(q):
        ga, gb = cc.pairs[k]
        lower, _ = hulls.distance_bounds_one(poses[ga], vertices, geom_info[ga, 1], geom_info[ga, 2], poses[gb],
                                             geom_info[gb, 1], geom_info[gb, 2], np.inf, -np.inf, 64)
        gap = min(gap, lower - cc.geom_data.collisionRequests[k].security_margin)
    return gap


def _near_margin_states(cc: CollisionChecker, Q: np.ndarray, offset: float = 5e-6) -> np.ndarray:
    """States whose closest pair is `offset` m beyond and within its margin (well inside MARGIN_TOLERANCE, so the
    fast checker must leave them to coal, and well outside coal's own tolerance of ~1e-6 m, so coal's answer does not
    depend on its warm start): on the segments between consecutive rows of Q that coal answers differently,
    bisected on `_closest_pair_gap`."""
    out = []
    free = [cc.coal_free(q) for q in Q]
    for k in range(len(Q) - 1):
        if free[k] == free[k + 1]:
            continue
        a, b = (Q[k], Q[k + 1]) if free[k] else (Q[k + 1], Q[k])  # a free, b colliding
        for target in (offset, -offset):
            lo, hi = a, b
            for _ in range(50):
                m = 0.5 * (lo + hi)
                lo, hi = (m, hi) if _closest_pair_gap(cc, m) > target else (lo, m)
            out.append(lo)
    return np.array(out).reshape(-1, 14)


def _violations(cc: CollisionChecker, Q: np.ndarray) -> tuple[int, int]:
    """(states the sphere checker decides, of which coal disagrees): a state called certainly free must be free under
    coal, one called certainly colliding must collide. Coal runs on the decided states only."""
    c = cc.classify(Q)
    decided = np.flatnonzero(c != 0)
    bad = sum(cc.coal_free(Q[i]) != (c[i] > 0) for i in decided)
    return len(decided), bad


# ------------------------------------------------------------------------------------------------ coverage
def _worst_excess(geo, cc, g: int, rng) -> float:
    """How far (m) the worst of geometry g's vertices, 2000 random points inside its hull and 2000 on its surface lies
    outside the union of its body's primitives (<= 0: all covered)."""
    P = _geometry_points(cc.geom_model.geometryObjects[g])
    hull = trimesh.convex.convex_hull(P)
    inside = rng.dirichlet(np.full(len(hull.vertices), 0.05), size=2000) @ hull.vertices
    surface, _ = trimesh.sample.sample_surface(hull, 2000, seed=int(rng.integers(1 << 31)))
    return float(np.max(cover_excess(geo, int(geo.geom_body[g]), np.concatenate([P, inside, surface]))))


def test_every_hull_and_finger_box_is_covered(ws):
    """Every vertex, and the whole hull (random points inside and on it), of every geometry lies in its body's
    spheres and boxes and in the body's bounding sphere."""
    cc = ws.collision
    geo = cc.fast_model.geometry
    verify_cover(geo, cc)
    rng = np.random.default_rng(11)
    for g, go in enumerate(cc.geom_model.geometryObjects):
        assert _worst_excess(geo, cc, g, rng) <= 1e-9, go.name


def _member_poses(cc, q: np.ndarray) -> list[np.ndarray]:
    """World poses (3, 4) of every geometry at q from the `hulls` arrays and the kernels' joint frames."""
    geom_info, geom_local = cc.fast_model.hulls[:2]
    g = cc.fast_model.geometry
    T = joint_transforms(q, g.placements, g.parents)
    return [geom_local[k] if geom_info[k, 0] < 0
            else (T[geom_info[k, 0]] @ np.vstack([geom_local[k], [0, 0, 0, 1]]))[:3] for k in range(len(geom_info))]


def test_hull_vertex_sets_are_the_checkers_geometry(ws):
    """Every checked geometry pair's distance bounds from the `hulls` arrays (run to convergence) bracket coal's
    distance of that pair at random states near the shelf, and meet: the vertex sets, their placements and the
    pair list are coal's."""
    cc = ws.collision
    geom_info, _, vertices, member_start, member_geoms, member_bounds = cc.fast_model.hulls
    assert len(member_geoms) == len(cc.pairs) and member_start[-1] == len(cc.pairs)
    assert sorted(map(tuple, member_geoms.tolist())) == sorted(cc.pairs)
    assert np.allclose(member_bounds[:, 0] - member_bounds[:, 1], 2 * MARGIN_TOLERANCE)
    rng = np.random.default_rng(19)
    req = coal.DistanceRequest()
    checked = 0
    for q in _near_states(ws, rng, 6, 0.1):
        poses = _member_poses(cc, q)
        pin.updateGeometryPlacements(ws.robot.model, cc.data, cc.geom_model, cc.geom_data, q)
        for ga, gb in member_geoms[rng.choice(len(member_geoms), 40, replace=False)]:
            lower, upper = hulls.distance_bounds_one(poses[ga], vertices, geom_info[ga, 1], geom_info[ga, 2],
                                                     poses[gb], geom_info[gb, 1], geom_info[gb, 2], np.inf, -np.inf,
                                                     64)
            oa, ob = cc.geom_data.oMg[int(ga)], cc.geom_data.oMg[int(gb)]
            assert np.allclose(poses[ga], oa.homogeneous[:3], atol=1e-12)
            shape_a = cc.geom_model.geometryObjects[int(ga)].geometry
            shape_b = cc.geom_model.geometryObjects[int(gb)].geometry
            d = coal.distance(shape_a, coal.Transform3s(oa.rotation, oa.translation), shape_b,
                              coal.Transform3s(ob.rotation, ob.translation), req, coal.DistanceResult())
            assert lower <= max(d, 0.0) + 1e-9 and max(d, 0.0) <= upper + 1e-6
            assert upper - lower <= 1e-9
            checked += 1
    assert checked == 240


def _random_shape_pair(rng: np.random.Generator, req) -> tuple:
    """Two random convex shapes at random poses, each a hull of 4-59 random points or a box (half of each): their
    vertex sets Va, Vb (local), V = both stacked, the poses (R, t) of each and coal's distance under `req`."""
    shapes = []
    for _ in range(2):
        if rng.random() < 0.5:
            P = rng.standard_normal((int(rng.integers(4, 60)), 3)) * rng.uniform(0.01, 0.1, 3)
            points = coal.StdVec_Vec3s()
            for x in P:
                points.append(x)
            shapes.append((coal.Convex.convexHull(points, False, ""), P))
        else:
            h = rng.uniform(0.005, 0.1, 3)
            shapes.append((coal.Box(*(2 * h)), np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1)
                                                         for z in (-1, 1)]) * h))
    (ga, Va), (gb, Vb) = shapes
    Ra, Rb = _random_rotation(rng), _random_rotation(rng)
    ta, tb = rng.uniform(-0.1, 0.1, 3), rng.uniform(-0.1, 0.1, 3)
    d = coal.distance(ga, coal.Transform3s(Ra, ta), gb, coal.Transform3s(Rb, tb), req, coal.DistanceResult())
    return Va, Vb, np.ascontiguousarray(np.concatenate([Va, Vb])), (Ra, ta), (Rb, tb), d


def test_hull_distance_bounds_on_random_shapes():
    """Convex point clouds and boxes at random poses, apart, touching and overlapping: lower <= coal's distance <=
    upper at every iterate where the iteration stops, and the bounds meet when it runs to convergence."""
    rng = np.random.default_rng(47)
    req = coal.DistanceRequest()
    overlapping = 0
    for trial in range(600):
        Va, _, V, (Ra, ta), (Rb, tb), d = _random_shape_pair(rng, req)
        PA, PB = np.column_stack([Ra, ta]), np.column_stack([Rb, tb])
        overlapping += d <= 0
        d = max(d, 0.0)
        lower, upper = hulls.distance_bounds_one(PA, V, 0, len(Va), PB, len(Va), len(V), np.inf, -np.inf, 64)
        assert lower <= d + 1e-9 and d <= upper + 1e-6 and upper - lower <= 1e-9, trial
        cut = rng.uniform(0.0, 0.1)  # stopped early at a margin: still a bracket, and on the right side of it
        lower, upper = hulls.distance_bounds_one(PA, V, 0, len(Va), PB, len(Va), len(V), cut, cut, 64)
        assert lower <= d + 1e-9 and d <= upper + 1e-6
        assert lower > cut or upper < cut or upper - lower <= 1e-9
    assert 50 < overlapping < 550


def test_closest_points_on_random_shapes():
    """Random hulls and boxes as in the test above: where they are apart, `closest_points` gives coal's distance, and
    its witness points certify it: they are |b - a| = distance apart, and the plane through each, normal to b - a,
    supports its own set (no vertex of A beyond a along b - a, none of B before b), which makes them closest points
    whatever pair of them (on parallel faces there are many) it returns. Touching or overlapping sets give -1; with
    `beyond` below the distance, inf."""
    rng = np.random.default_rng(48)
    req = coal.DistanceRequest()
    req.gjk_tolerance = 1e-9
    apart = 0
    for trial in range(600):
        Va, Vb, V, (Ra, ta), (Rb, tb), d = _random_shape_pair(rng, req)
        PA, PB = np.column_stack([Ra, ta]), np.column_stack([Rb, tb])
        out = np.empty((2, 3))
        got = hulls.closest_points(PA, V, 0, len(Va), PB, len(Va), len(V), np.inf, 64, np.empty((5, 6)),
                                   np.empty(10), out)
        if d <= 1e-9:
            assert got == -1.0, trial
            continue
        apart += 1
        a, b = out
        assert got == pytest.approx(d, abs=1e-9), trial
        assert np.linalg.norm(b - a) == pytest.approx(got, abs=1e-12)
        n = (b - a) / got
        assert np.max((Va @ Ra.T + ta) @ n) <= a @ n + 1e-9, trial
        assert np.min((Vb @ Rb.T + tb) @ n) >= b @ n - 1e-9, trial
        # `beyond`: inf once the sets are certainly farther apart than it, else the same answer
        scratch = (np.empty((5, 6)), np.empty(10), np.empty((2, 3)))
        assert hulls.closest_points(PA, V, 0, len(Va), PB, len(Va), len(V), 0.5 * d, 64, *scratch) == np.inf, trial
        assert hulls.closest_points(PA, V, 0, len(Va), PB, len(Va), len(V), d + 1e-3, 64, *scratch) == got, trial
    assert 50 < apart < 550


def test_cover_of_a_slab_shaped_hull():
    """A long thin box and a flat-ended cylinder: a few primitives cover every vertex; the box is covered exactly
    (its slabs are boxes), the cylinder's primitives reach less than half its radius beyond it."""
    from workbench.spheres import _SPHERE_DIRECTIONS, _overshoot, box_corners

    rng = np.random.default_rng(3)
    for mesh, allowed in ((trimesh.creation.box((0.3, 0.08, 0.05)), 1e-6),
                          (trimesh.creation.cylinder(0.05, 0.3, sections=32), 0.025)):
        V = mesh.vertices @ trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3].T
        hull = trimesh.convex.convex_hull(V)
        cover = cover_hull(V)
        n = len(cover.radii) + len(cover.box_halves)
        assert 3 <= n <= 40
        d = np.full(len(V), np.inf)
        reach = 0.0
        for c, r in zip(cover.centres, cover.radii, strict=True):
            d = np.minimum(d, np.linalg.norm(V - c, axis=1) - r)
            reach = max(reach, _overshoot(hull, c + r * _SPHERE_DIRECTIONS))
        for R, c, h in zip(cover.box_rotations, cover.box_centres, cover.box_halves, strict=True):
            d = np.minimum(d, np.max(np.abs((V - c) @ R) - h, axis=1))
            reach = max(reach, _overshoot(hull, c + box_corners(h) @ R.T))
        assert d.max() <= 1e-12
        assert reach < allowed


def test_a_shrunk_primitive_is_detected(ws):
    """The coverage checks fail when one sphere or one box of a link is made 20 % smaller: the test above can fail."""
    cc = ws.collision
    geo = cc.fast_model.geometry
    names = [go.name for go in cc.geom_model.geometryObjects]
    g = names.index("left_panda_link1_0")
    s_lo, s_hi, k_lo, k_hi = geo.body_info[geo.geom_body[g], :4]
    assert s_hi > s_lo and k_hi > k_lo
    rng = np.random.default_rng(13)
    sph = geo.sph_local.copy()
    big = s_lo + int(np.argmax(sph[s_lo:s_hi, 3]))
    sph[big, 3] *= 0.8
    assert _worst_excess(dataclasses.replace(geo, sph_local=sph), cc, g, rng) > 1e-3
    half = geo.box_half.copy()
    half[k_lo] *= 0.8
    shrunk = dataclasses.replace(geo, box_half=half)
    assert _worst_excess(shrunk, cc, g, rng) > 1e-3
    with pytest.raises(RuntimeError, match="does not cover"):
        fingers = geo.box_half.copy()
        fingers[geo.body_info[geo.geom_body[names.index("left_panda_leftfinger_0")], 2]] *= 0.8
        verify_cover(dataclasses.replace(geo, box_half=fingers), cc)


def test_shrunk_model_breaks_conservativeness(ws):
    """With every covering primitive at half size the fast checker calls colliding states free, with the hull vertex
    sets grown it calls free states colliding, and with them shrunk colliding states free: the tests below have
    teeth."""
    cc = ws.collision
    model = cc.fast_model
    g = model.geometry
    sph = g.sph_local.copy()
    sph[:, 3] *= 0.5
    small = dataclasses.replace(g, sph_local=sph, box_half=g.box_half * 0.5)
    args = dataclasses.replace(model, geometry=small).args
    Q = _near_states(ws, np.random.default_rng(5), 3000, 0.1)
    free = kern.certainly_free_batch(Q, *args)
    assert sum(not cc.coal_free(q) for q in Q[free]) > 0
    for scale, wrong in ((1.5, "colliding"), (0.6, "free")):  # hull vertex sets grown or shrunk about their frames
        grown = list(model.hulls)
        grown[2] = model.hulls[2] * scale
        c = kern.classify_batch(Q, *dataclasses.replace(model, hulls=tuple(grown)).classify_args)
        if wrong == "colliding":
            assert sum(cc.coal_free(q) for q in Q[c < 0]) > 0
        else:
            assert sum(not cc.coal_free(q) for q in Q[c > 0]) > 0


# ------------------------------------------------------------------------------------------------ conservativeness
def test_conservative_on_1e5_random_states(ws):
    """10^5 uniform joint-box states: coal agrees with every state the fast checker decides (free or colliding)."""
    cc = ws.collision
    lim = ws.robot.limits
    Q = np.random.default_rng(2026).uniform(lim.q_lo, lim.q_hi, size=(100_000, 14))
    decided, bad = _violations(cc, Q)
    assert bad == 0
    assert decided > 80_000  # and it decides most states without coal


def test_conservative_near_the_compartments(ws):
    """Where obstacles are close: the stored configurations with noise from 5 mrad to 0.15 rad, and the contact
    checker (margin 0), a wide margin and the FR3 scene's self-collision margin."""
    rng = np.random.default_rng(17)
    cc = ws.collision
    decided = []
    for sigma in (0.005, 0.02, 0.05, 0.15):
        Q = _near_states(ws, rng, 6000, sigma)
        free, bad = _violations(cc, Q)
        assert bad == 0, sigma
        decided.append(free / len(Q))
    assert decided[0] > 0.9  # near the stored configurations almost every state is decided without coal
    for checker in (ws.contact, CollisionChecker(ws.robot, margin=0.03)):
        free, bad = _violations(checker, _near_states(ws, rng, 4000, 0.05))
        assert bad == 0 and free > 0


def test_conservative_with_a_self_collision_margin(ws):
    from workbench.scene import DEFAULT_SCENE
    from workbench.workspace import Workspace

    fr3 = Workspace.load(DEFAULT_SCENE.with_name("bimanual_shelf_fr3.toml"))
    cc = fr3.collision
    assert fr3.scene.self_collision_margin > cc.margin
    model = cc.fast_model
    names = [b.name for b in model.geometry.bodies]
    same_arm = [names[a].split("_")[0] == names[b].split("_")[0] for a, b in model.pair_ab[:, :2]]
    assert np.allclose(model.pair_margin[same_arm], fr3.scene.self_collision_margin + MARGIN_TOLERANCE)
    rng = np.random.default_rng(23)
    lim = fr3.robot.limits
    Q = np.concatenate([rng.uniform(lim.q_lo, lim.q_hi, size=(6000, 14)), _near_states(fr3, rng, 3000, 0.1)])
    free, bad = _violations(cc, Q)
    assert bad == 0 and free > 100


def test_conservative_along_planner_edges(ws):
    """States on the explicit planning space's edges from each compartment towards random chart points."""
    from workbench.planning.space import make_space

    space = make_space(ws.geometry("explicit", "euclidean"), ws.collision, bound_samples=20)
    rng = np.random.default_rng(29)
    cc = ws.collision
    states = []
    for c in "BMT":
        u0 = ws.explicit.chart(ws.scene.compartments[c].q)
        for _ in range(40):
            Q = space.edge_states(u0, u0 + 0.4 * rng.standard_normal(8) / np.sqrt(8))
            if Q is not None:
                states.append(Q)
    Q = np.concatenate(states)
    assert len(Q) > 500
    free = cc.certainly_free(Q)
    coal = np.array([cc.coal_free(q) for q in Q])
    assert not np.any(free & ~coal)
    assert free.sum() > 0.8 * coal.sum()  # most free edge states are decided without coal
    c = cc.classify(Q)
    assert np.all(c[free] > 0) and not np.any(coal[c < 0]) and not np.any((c > 0) & ~coal)
    assert np.count_nonzero(c == 0) <= 0.01 * len(Q)  # the hull distances decide what the spheres cannot


# ------------------------------------------------------------------------------------------------ exact answers
def test_fast_paths_answer_exactly_like_coal(ws):
    cc = ws.collision
    plain = CollisionChecker(ws.robot, fast=False)
    lim = ws.robot.limits
    rng = np.random.default_rng(31)
    Q = np.concatenate([rng.uniform(lim.q_lo, lim.q_hi, size=(1500, 14)), _near_states(ws, rng, 1500, 0.05),
                        _near_margin_states(cc, _near_states(ws, rng, 400, 0.05))])
    ref = np.array([plain.collision_free(q) for q in Q])
    cc.reset_fast_stats()
    np.testing.assert_array_equal(cc.free_batch(Q), ref)
    assert cc.fast_stats["states"] == len(Q) and 0 < cc.fast_stats["coal"] < 0.1 * len(Q)
    np.testing.assert_array_equal([cc.collision_free(q) for q in Q[:500]], ref[:500])
    np.testing.assert_array_equal(cc.valid_batch(Q), plain.valid_batch(Q))
    for k in range(0, 3000, 100):  # edges of 20 consecutive states: some valid, some not
        E = Q[k:k + 20] if k % 200 else np.linspace(Q[k], Q[k] + 0.01, 20)
        assert cc.edge_valid(E) == plain.edge_valid(E)
    beyond = rng.uniform(lim.q_lo - 0.1, lim.q_hi + 0.1, size=(300, 14))
    beyond[0, 3] = np.nan
    assert [cc.valid(q) for q in beyond] == [plain.valid(q) for q in beyond]
    for margin in (0.0, 0.02):  # coal on the undecided pairs only, under other margins
        fast, exact = CollisionChecker(ws.robot, margin=margin), CollisionChecker(ws.robot, margin=margin, fast=False)
        np.testing.assert_array_equal(fast.free_batch(Q), [exact.coal_free(q) for q in Q])
    qa, qb = ws.scene.compartments["B"].q, ws.scene.compartments["T"].q
    edge = np.linspace(qa, qb, 64)
    assert cc.edge_valid(edge) == plain.edge_valid(edge) is False
    assert cc.edge_valid(np.linspace(qa, qa + 1e-3, 16)) is True


def test_first_uncertain_resumes(ws):
    cc = ws.collision
    args = cc.fast_model.args
    qa, qb = ws.scene.compartments["B"].q, ws.scene.compartments["T"].q
    Q = np.linspace(qa, qb, 40)
    free = cc.certainly_free(Q)
    expected = list(np.flatnonzero(~free))
    found, i = [], 0
    while (j := kern.first_uncertain(Q, i, *args)) < len(Q):
        found.append(j)
        i = j + 1
    assert found == expected and expected


def test_run_skipping_changes_no_decision(ws):
    """Skipping a run of pairs when a body clears the other group's box decides exactly as testing every pair."""
    cc = ws.collision
    model = cc.fast_model
    assert np.any(model.pair_ab[:, 2] > np.arange(1, len(model.pair_ab) + 1))  # there are runs to skip
    flat = model.pair_ab.copy()
    flat[:, 2] = np.arange(1, len(flat) + 1)
    plain = dataclasses.replace(model, pair_ab=flat)
    rng = np.random.default_rng(43)
    lim = ws.robot.limits
    Q = np.concatenate([rng.uniform(lim.q_lo, lim.q_hi, size=(5000, 14)), _near_states(ws, rng, 5000, 0.1)])
    np.testing.assert_array_equal(kern.classify_batch(Q, *model.classify_args),
                                  kern.classify_batch(Q, *plain.classify_args))


# ------------------------------------------------------------------------------------------------ primitives
def test_world_spheres_follow_pinocchio(ws):
    """Sphere centres placed by the kernel's own forward kinematics sit where pinocchio puts their joint frames."""
    cc = ws.collision
    g = cc.fast_model.geometry
    rng = np.random.default_rng(37)
    data = ws.robot.model.createData()
    for _ in range(20):
        q = rng.uniform(ws.robot.limits.q_lo, ws.robot.limits.q_hi)
        W, WB = kern.world_spheres(q, g.placements, g.parents, g.sph_parent, g.sph_local, g.box_parent, g.box_local)
        T = joint_transforms(q, g.placements, g.parents)
        pin.forwardKinematics(ws.robot.model, data, q)
        for s in range(len(g.sph_parent)):
            j = int(g.sph_parent[s])
            M = np.eye(4) if j < 0 else data.oMi[j + 1].homogeneous
            assert np.allclose(W[s, :3], M[:3, :3] @ g.sph_local[s, :3] + M[:3, 3], atol=1e-12)
            assert j < 0 or np.allclose(T[j], M, atol=1e-12)
        k = int(g.box_body.tolist().index([b.name for b in g.bodies].index("book")))
        book = pin.updateFramePlacement(ws.robot.model, data, ws.robot.book_frame).homogeneous
        assert np.allclose(WB[k, :, :3], book[:3, :3], atol=1e-12) and np.allclose(WB[k, :, 3], book[:3, 3])


def test_the_scratch_holds_the_world_placed_once(ws):
    """checker_scratch starts with every sphere and box of the world where placing them would put them, the world
    groups' boxes as the per-state group boxes would be, and `placed` True for the world's bodies alone; the bodies
    marked as the world's are those without a joint, and the shelf is a whole group of them (its placing is skipped
    per state, so a wrong preset would lose its collisions: `test_conservative_on_1e5_random_states`)."""
    g = ws.collision.fast_model.geometry
    _, W, WB, _, _, placed = kern.checker_scratch(g.placements, g.sph_local, g.body_info, g.box_local)
    q = 0.5 * (ws.robot.limits.q_lo + ws.robot.limits.q_hi)
    Wq, WBq = kern.world_spheres(q, g.placements, g.parents, g.sph_parent, g.sph_local, g.box_parent, g.box_local)
    primitives = g.sphere_body >= 0
    np.testing.assert_array_equal(W[primitives & (g.sph_parent < 0)], Wq[primitives & (g.sph_parent < 0)])
    np.testing.assert_array_equal(WB[g.box_parent < 0], WBq[g.box_parent < 0])
    fixed = g.body_info[:, 7]
    np.testing.assert_array_equal(fixed != kern.MOVING, g.sph_parent[g.body_info[:, 4]] < 0)
    np.testing.assert_array_equal(placed, fixed != kern.MOVING)
    names = [b.name for b in g.bodies]
    world_group = {names[b] for b in np.flatnonzero(fixed == kern.WORLD_GROUP)}
    assert world_group == {n for n in names if n.startswith("shelf_")}
    for group in np.unique(g.body_info[fixed == kern.WORLD_GROUP, 5]):
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for b in np.flatnonzero(g.body_info[:, 5] == group):
            k = g.body_info[b, 2]  # the shelf's bodies are boxes
            reach = np.abs(g.box_local[k, :, :3]) @ g.box_half[k]
            lo, hi = np.minimum(lo, g.box_local[k, :, 3] - reach), np.maximum(hi, g.box_local[k, :, 3] + reach)
        row = g.body_info[np.flatnonzero(g.body_info[:, 5] == group)[0], 6]
        np.testing.assert_allclose(W[row, :3], lo, atol=1e-15)
        np.testing.assert_allclose(W[row + 1, :3], hi, atol=1e-15)


def _random_rotation(rng):
    Qm, R = np.linalg.qr(rng.standard_normal((3, 3)))
    return Qm * np.sign(np.diag(R))


def test_box_box_and_sphere_box_lower_bounds_against_coal():
    """boxes_apart(margin) only when coal's distance exceeds margin, and it finds most well-separated pairs; the same
    for the point-box distance of the sphere test."""
    rng = np.random.default_rng(41)
    req, found, far = coal.DistanceRequest(), 0, 0
    for _ in range(3000):
        ha, hb = rng.uniform(0.005, 0.2, 3), rng.uniform(0.005, 0.2, 3)
        Ra, Rb = _random_rotation(rng), _random_rotation(rng)
        if rng.random() < 0.2:
            Rb = Ra.copy()  # parallel axes: the degenerate cross products
        ca, cb = rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.3, 0.3, 3)
        res = coal.DistanceResult()
        d = coal.distance(coal.Box(*(2 * ha)), coal.Transform3s(Ra, ca), coal.Box(*(2 * hb)),
                          coal.Transform3s(Rb, cb), req, res)
        margin = rng.uniform(0.0, 0.05)
        apart = kern.boxes_apart(Ra, ca, ha, Rb, cb, hb, margin)
        assert not apart or d > margin - 1e-9
        far += d > margin + 0.05
        found += apart and d > margin + 0.05
    assert found > 0.5 * far
    # sphere vs box: the kernel's test is exact (up to rounding)
    ws_half = np.array([0.1, 0.05, 0.02])
    R = _random_rotation(rng)
    c = np.array([0.1, -0.2, 0.3])
    box = dict(box_parent=np.array([-1]), box_local=np.concatenate([R, c[:, None]], axis=1)[None],
               box_half=ws_half[None])
    for _ in range(500):
        x = c + rng.uniform(-0.3, 0.3, 3)
        r, margin = rng.uniform(0.0, 0.1), 0.005
        res = coal.DistanceResult()
        d = coal.distance(coal.Sphere(r), coal.Transform3s(np.eye(3), x), coal.Box(*(2 * ws_half)),
                          coal.Transform3s(R, c), req, res)
        W = np.array([[*x, r]])
        WB = box["box_local"].copy()
        apart = kern._sphere_box_apart(W, 0, WB, box["box_half"], 0, margin)
        if abs(d - margin) > 1e-9:
            assert apart == (d > margin)


def test_model_pairs_are_the_checkers_pairs(ws):
    cc = ws.collision
    model = sphere_model(cc)
    geo = model.geometry
    body_pairs = {frozenset(p) for p in model.pair_ab[:, :2].tolist()}
    from_coal = {frozenset((int(geo.geom_body[a]), int(geo.geom_body[b]))) for a, b in cc.pairs}
    assert body_pairs == from_coal
    names = [b.name for b in geo.bodies]
    assert frozenset((names.index("book"), names.index("left_panda_hand"))) not in body_pairs
    assert frozenset((names.index("book"), names.index("shelf_board_1"))) in body_pairs
    assert np.allclose(model.pair_margin, cc.margin + MARGIN_TOLERANCE)


def test_disk_cache_is_verified_before_use(ws, tmp_path, monkeypatch):
    """A damaged cache file is rebuilt; one whose spheres no longer cover the hulls is rejected and rebuilt."""
    from workbench import spheres

    monkeypatch.setenv("WORKBENCH_CACHE", str(tmp_path))
    cc = CollisionChecker(ws.robot)
    reference = cc.fast_model.geometry
    path = tmp_path / f"{spheres._cache_key(cc)}.npz"
    path.write_bytes(b"not a zip file")
    monkeypatch.setattr(spheres, "_CACHE", spheres.weakref.WeakKeyDictionary())
    rebuilt = spheres.sphere_geometry(cc)
    np.testing.assert_array_equal(rebuilt.sph_local, reference.sph_local)
    assert path.exists()
    small = {k: getattr(rebuilt, k) for k in spheres._ARRAYS}
    small["sph_local"] = small["sph_local"] * 0.5
    np.savez(path, body_names=np.array([b.name for b in rebuilt.bodies]), **small)
    monkeypatch.setattr(spheres, "_CACHE", spheres.weakref.WeakKeyDictionary())
    np.testing.assert_array_equal(spheres.sphere_geometry(cc).sph_local, reference.sph_local)


def _nearest_point_of_simplex(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The point of conv(P) (n <= 4 rows) nearest the origin and its barycentric coordinates over P's rows, by trying
    every face: the origin's projection onto each face's affine hull, kept when its coordinates are all >= 0 (numpy
    least squares)."""
    best, best_lam = None, None
    n = len(P)
    for mask in range(1, 1 << n):
        rows = [i for i in range(n) if mask >> i & 1]
        F = P[rows]
        E = (F[1:] - F[0]).T
        mu = np.linalg.lstsq(E, -F[0], rcond=None)[0] if len(F) > 1 else np.zeros(0)
        lam = np.concatenate([[1.0 - mu.sum()], mu])
        if lam.min() < -1e-12:
            continue
        x = F[0] + E @ mu
        if best is None or x @ x < best @ best:
            best, best_lam = x, np.zeros(n)
            best_lam[rows] = lam
    return best, best_lam


def test_simplex_reduction_keeps_the_nearest_face():
    """`hulls._closest` tries only the faces that hold the newest point. On simplices made as GJK makes them (a face
    whose nearest point to the origin is v, its coordinates in lam, then a point w with v . w < |v|^2), the face it
    keeps holds the nearest point of the whole simplex, as trying every face finds it, and contains w."""
    rng = np.random.default_rng(5)
    checked = 0
    for trial in range(3000):
        m = int(rng.integers(1, 4))  # the face before w: 1 to 3 points
        F = rng.normal(size=(m, 3)) + rng.normal(scale=2.0, size=3)
        v, lam_v = _nearest_point_of_simplex(F)
        if np.any(lam_v <= 1e-9):  # GJK's faces hold their nearest point inside
            continue
        w = rng.normal(scale=2.0, size=3)
        if not v @ w < v @ v - 1e-6:
            continue
        S = np.zeros((5, 6))
        S[:m, :3], S[m, :3] = F, w
        S[:m + 1, 3:] = rng.normal(size=(m + 1, 3))  # columns that move with their rows
        before = S.copy()
        lam = np.zeros(10)
        lam[:m] = lam_v
        k = hulls._closest(S, m + 1, lam)
        expected, _ = _nearest_point_of_simplex(before[:m + 1, :3])
        assert lam[:k] @ S[:k, :3] == pytest.approx(expected, abs=1e-9), trial
        assert np.all(lam[:k] > 0.0) and lam[:k].sum() == pytest.approx(1.0)
        assert any(np.array_equal(row, before[m]) for row in S[:k]), trial  # w is in the kept face
        for row in S[:k]:  # each kept row is one of the simplex's rows, with its own extra columns
            assert any(np.array_equal(row, b) for b in before[:m + 1])
        checked += 1
    assert checked > 1000
