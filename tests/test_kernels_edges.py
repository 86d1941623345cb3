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


def _counted(space, fn):
    """(result, states counted, coal calls) of fn() on the space's checker."""
    space.checker.reset_fast_stats()
    got = fn()
    return got, space.checker.fast_stats["states"], space.checker.fast_stats["coal"]


@pytest.mark.parametrize("representation", ["explicit", "implicit"])
def test_compiled_edges_count_the_states_they_classify(ws, representation):
    """An edge counts every state it classified, up to an invalid edge's first colliding state, as the Python
    bisection does (there each level is checked in order and the check stops at the first collision): the edge
    rates of `bench kernels` count the same states for the compiled edge and for coal alone. Compared on the edges
    whose curve exists within the joint limits and whose states the sphere checker decided alone."""
    space = spaces.make_space(ws.geometry(representation, "euclidean"), ws.collision, seed=0)
    lim = ws.robot.limits
    rng = np.random.default_rng(8)
    compared = colliding = 0
    for a, b in _edges(space, rng, 150 if representation == "explicit" else 60):
        states = spaces.PlanningSpace._bisect(space, a, b, check=False)
        if states is None or not all(np.all((q >= lim.q_lo) & (q <= lim.q_hi)) for _, q in states):
            continue
        valid, count, coal = _counted(space, lambda a=a, b=b: space.edge_valid(a, b))
        reference, reference_count, reference_coal = _counted(
            space, lambda a=a, b=b: spaces.PlanningSpace._bisect(space, a, b, check=True) is not None)
        assert valid == reference
        if coal or reference_coal:
            continue
        assert count == reference_count
        assert count <= len(states) - 1
        compared += 1
        colliding += not valid
    assert compared > 20 and colliding > 5  # both kinds of edge are compared


@pytest.mark.parametrize("representation", ["explicit", "implicit"])
def test_the_planners_batched_edge_check_equals_edge_valid(ws, representation):
    """`GRRTStar.edges_free` (the compiled loops' edge check, all edges in one call, end configurations given) answers
    as `PlanningSpace.edge_valid` edge by edge and counts the states it classifies as the space's check does: the
    `_compiled` edge rates of `bench kernels` measure the same work."""
    from workbench.planning.grrt import GRRTStar, PlannerSettings

    space = spaces.make_space(ws.geometry(representation, "euclidean"), ws.collision, seed=0)
    edges = _edges(space, np.random.default_rng(13), 90 if representation == "explicit" else 45)
    edges = [(a, b) for a, b in edges if space.point_valid(a)]
    space.checker.reset_fast_stats()
    expected = [space.edge_valid(a, b) for a, b in edges]
    counted = space.checker.fast_stats["states"]
    free, states = GRRTStar(space, PlannerSettings()).edges_free(np.array([a for a, _ in edges]),
                                                                  np.array([b for _, b in edges]))
    assert free.tolist() == expected and 0 < sum(expected) < len(edges)
    assert int(states.sum()) == counted
    with pytest.raises(ValueError, match="as many end points"):
        GRRTStar(space, PlannerSettings()).edges_free(np.array([a for a, _ in edges]), np.array([edges[0][1]]))
