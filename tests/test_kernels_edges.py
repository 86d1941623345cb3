"""The compiled edges (one call for the whole bisection) against the planning spaces' Python bisection: the same
states and the same validity on random edges of both representations, free and colliding."""

import numpy as np
import pytest

from workbench.collision import CollisionChecker
from workbench.planning import space as spaces


def _edges(space, rng, n):
    out = []
    while len(out) < n:
        a, b = space.sample_uniform(rng), space.sample_uniform(rng)
        if a is None or b is None:
            continue
        for eta in (0.2, 0.5, 1.5):
            c = space.steer(a, b, eta)
            if c is not None:
                out.append((a, c))
    return out


@pytest.mark.parametrize("representation", ["explicit", "implicit"])
def test_compiled_edges_equal_the_python_bisection(ws, representation):
    space = spaces.make_space(ws.geometry(representation, "euclidean"), ws.collision, seed=0)
    assert space.checker.fast
    rng = np.random.default_rng(21)
    valid = 0
    n = 300 if representation == "explicit" else 100
    for a, b in _edges(space, rng, n):
        reference = spaces.PlanningSpace._bisect(space, a, b, check=True) is not None
        assert space.edge_valid(a, b) == reference
        valid += reference
        expected = spaces.PlanningSpace._bisect(space, a, b, check=False)
        got = space._bisect(a, b, check=False)
        assert (expected is None) == (got is None)
        if got is not None:
            np.testing.assert_array_equal([t for t, _ in got], [t for t, _ in expected])
            np.testing.assert_allclose(np.array([q for _, q in got]), np.array([q for _, q in expected]),
                                       rtol=0, atol=1e-12)
    assert 0 < valid < n  # both outcomes occur


@pytest.mark.parametrize("representation", ["explicit", "implicit"])
def test_without_the_sphere_checker_the_python_bisection_runs(ws, representation):
    space = spaces.make_space(ws.geometry(representation, "euclidean"), CollisionChecker(ws.robot, fast=False),
                              seed=0)
    rng = np.random.default_rng(5)
    for a, b in _edges(space, rng, 20):
        assert space.edge_valid(a, b) == (spaces.PlanningSpace._bisect(space, a, b, check=True) is not None)
