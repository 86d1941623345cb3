"""The clearance model's sphere gate changes nothing: the same near pairs and rows with and without it."""

import numpy as np

from workbench.clearance import ClearanceModel
from workbench.collision import CollisionChecker


def _states(ws, rng, n):
    lim = ws.robot.limits
    stored = np.array([c.q for c in ws.scene.compartments.values()])
    near = stored[rng.integers(len(stored), size=n)] + rng.normal(scale=0.05, size=(n, 14))
    return np.concatenate([rng.uniform(lim.q_lo, lim.q_hi, size=(n, 14)), near])


def test_gated_near_pairs_equal_coal_alone(ws):
    rng = np.random.default_rng(11)
    gated = ClearanceModel(ws.collision, check_distance=0.015)
    plain = ClearanceModel(CollisionChecker(ws.robot, fast=False), check_distance=0.015)
    assert gated._gate is not None and plain._gate is None
    ruled_out = 0
    for q in _states(ws, rng, 1000):
        a, b = sorted(gated.near_pairs(q)), sorted(plain.near_pairs(q))
        assert a == b
        ruled_out += gated._gate.certainly_free(q)[0]
    assert 0 < ruled_out < 2000  # the gate decides some states and leaves others to coal
    for q in ws.scene.compartments["B"].q + rng.normal(scale=0.02, size=(20, 14)):
        ra, rb = gated.query(q), plain.query(q)
        np.testing.assert_array_equal(ra.pairs, rb.pairs)
        np.testing.assert_allclose(ra.value, rb.value, atol=1e-12)
        np.testing.assert_allclose(ra.gradient, rb.gradient, atol=1e-12)
