import coal
import numpy as np
import pinocchio as pin


def test_agrees_with_pinocchio_compute_collisions(ws, rng):
    """valid() against pinocchio's computeCollisions on a fresh GeometryData, and against coal called pair by pair."""
    from workbench.collision import CollisionChecker

    cc = CollisionChecker(ws.robot, margin=0.0)  # fresh GeometryData requests have no security margin
    gd = pin.GeometryData(cc.geom_model)
    data = ws.robot.model.createData()
    lim = ws.robot.limits
    free = hit = 0
    for k in range(1000):
        q = rng.uniform(lim.q_lo, lim.q_hi)
        ours = cc.collision_free(q)
        theirs = not pin.computeCollisions(ws.robot.model, data, cc.geom_model, gd, q, False)
        assert ours == theirs
        if k < 100:  # independent of pinocchio's pair loop: coal on the placed geometries
            pin.updateGeometryPlacements(ws.robot.model, data, cc.geom_model, gd, q)
            req = coal.CollisionRequest()
            any_hit = False
            for p in cc.geom_model.collisionPairs:
                res = coal.CollisionResult()
                ga, gb = cc.geom_model.geometryObjects[p.first], cc.geom_model.geometryObjects[p.second]
                Ta, Tb = gd.oMg[p.first], gd.oMg[p.second]
                any_hit |= coal.collide(ga.geometry, coal.Transform3s(Ta.rotation, Ta.translation), gb.geometry,
                                        coal.Transform3s(Tb.rotation, Tb.translation), req, res) > 0
            assert any_hit == (not ours)
        free += ours
        hit += not ours
    assert free > 20 and hit > 20  # both outcomes exercised


def test_resolved_configurations_are_valid(ws):
    for c in "BMT":
        q = ws.scene.compartments[c].q
        assert ws.collision.valid(q)
        assert np.max(np.abs(ws.implicit.constraint(q))) <= 1e-10


def test_batch_matches_single(ws, rng):
    qa, qb = ws.scene.compartments["B"].q, ws.scene.compartments["T"].q
    edge = np.linspace(qa, qb, 32)
    np.testing.assert_array_equal(ws.collision.valid_batch(edge), [ws.collision.valid(q) for q in edge])
    assert ws.collision.edge_valid(edge) == all(ws.collision.valid(q) for q in edge)


def test_distances_have_witnesses(ws):
    q = ws.scene.compartments["M"].q
    dists = ws.collision.distances(q, max_distance=0.1)
    assert dists
    for d in dists:
        assert np.isclose(np.linalg.norm(d.point_b - d.point_a), abs(d.distance), atol=1e-6)
        assert np.isclose(np.linalg.norm(d.normal), 1.0, atol=1e-9)
    assert min(d.distance for d in dists) > 0


def test_margin_makes_near_contacts_invalid(ws, rng):
    from workbench.collision import CollisionChecker

    q = ws.scene.compartments["M"].q
    clearance = ws.collision.min_distance(q)
    assert CollisionChecker(ws.robot, margin=clearance * 0.5).valid(q)
    assert not CollisionChecker(ws.robot, margin=clearance * 1.5).valid(q)
    wide = CollisionChecker(ws.robot, margin=0.03)  # the broad phase honours the margin like the pair loop
    data = ws.robot.model.createData()
    for _ in range(200):
        qq = q + 0.3 * rng.standard_normal(14)
        loop = pin.computeCollisions(ws.robot.model, data, wide.geom_model, wide.geom_data, qq, False)
        assert wide.collision_free(qq) == (not loop)


def test_book_and_hands_are_not_a_pair_but_book_and_shelf_are(ws):
    names = {(ws.collision.names[a], ws.collision.names[b]) for a, b in ws.collision.pairs}
    assert not any("book" in p and ("hand" in p[0] + p[1] or "finger" in p[0] + p[1]) for p in names)
    assert any(set(p) == {"book", "shelf_board_1"} for p in names)
    assert any("left_panda_link4" in p[0] and "right_panda_link4" in p[1] for p in names)
