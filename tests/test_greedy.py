"""The compiled greedy phase (`kernels.greedy`) against the planner's own Python pieces: the same trees from the same
random arrays when undecided states count as invalid, every state it accepts certainly free, and the planner's
results verified independently."""

import math

import numpy as np
import pytest

from workbench.kernels import greedy as greedy_kernels
from workbench.planning.grrt import GREEDY_SAMPLES, GRRTStar, PlannerSettings
from workbench.planning.space import make_space
from workbench.planning.verify import verify_path


@pytest.fixture(scope="module", params=["explicit", "implicit"])
def space(ws, request):
    return make_space(ws.geometry(request.param, "euclidean"), ws.collision, seed=0)


def _next_sample(space, samples, k):
    """The first sample from index k on that the space admits (explicit: phi exists; implicit: its projection
    converges within the joint box), as the space admits it, and the index after it."""
    while True:
        X, ok = space.admit_batch(samples[k:k + 64])
        if ok.any():
            j = int(np.argmax(ok))
            return X[j], k + j + 1
        k += 64


def _python_greedy(space, x0, x1, coins, samples, goal_bias, eta, exact):
    """The greedy phase written with the planning space's Python methods (coal for undecided states, or with
    `exact` False undecided states counted as invalid), consuming the same coins and samples; returns the trees
    (points, parents), the bridge and the iterations used."""
    checker = space.checker
    coal = checker._coal_free_undecided
    if not exact:
        checker._coal_free_undecided = lambda q: False  # conservative: only what the sphere checker proves free
    try:
        trees = [([x0], [-1]), ([x1], [-1])]
        k = 0
        for it in range(len(coins)):
            a = 0 if len(trees[0][0]) <= len(trees[1][0]) else 1
            (Xa, Pa), (Xb, Pb) = trees[a], trees[1 - a]
            if coins[it] < goal_bias:
                x_rand = Xb[0]
            else:
                x_rand, k = _next_sample(space, samples, k)
            near = int(np.argmin(space.typical_distances(x_rand, np.array(Xa))))
            x_new = space.steer(Xa[near], x_rand, eta)
            if x_new is None or not space.point_valid(x_new) or not space.edge_valid(Xa[near], x_new):
                continue
            Xa.append(x_new)
            Pa.append(near)
            i = len(Xa) - 1
            nb = int(np.argmin(space.typical_distances(x_new, np.array(Xb))))
            while True:
                step = space.steer(Xb[nb], x_new, eta)
                if step is None or not space.edge_valid(Xb[nb], step):
                    break
                if np.array_equal(step, x_new):
                    return trees, ((i, nb) if a == 0 else (nb, i)), it + 1
                Xb.append(step)
                Pb.append(nb)
                nb = len(Xb) - 1
        return trees, None, len(coins)
    finally:
        checker._coal_free_undecided = coal


def _kernel_greedy(space, x0, x1, coins, samples, goal_bias, eta, exact, cap=5000):
    planner = GRRTStar(space)
    chart, _, _, *args = planner._greedy_kernel_args()
    typical = np.ascontiguousarray(space.typical_factor)
    X = [np.empty((cap, space.dim)), np.empty((cap, space.dim))]
    Q = [np.empty((cap, 14)), np.empty((cap, 14))]
    P = [np.full(cap, -1, dtype=np.int64), np.full(cap, -1, dtype=np.int64)]
    W = [np.empty((cap, space.dim)), np.empty((cap, space.dim))]
    for t, x in enumerate((x0, x1)):
        X[t][0], Q[t][0], W[t][0] = x, space.configuration(x), x @ typical
    counts = np.ones(2, dtype=np.int64)
    asked = []

    def free(q):
        asked.append(q.copy())
        return space.checker.exact_free(q)

    with greedy_kernels.exact_checker(free):
        status, it, _, a, b = greedy_kernels.greedy_connect(
            chart, X[0], Q[0], P[0], W[0], X[1], Q[1], P[1], W[1], counts, coins, 0, len(coins), samples, 0, goal_bias,
            eta, typical, exact, space.resolution, 14, cap, *args)
    assert exact or not asked  # without the exact checker nothing is asked
    trees = [(X[t][: counts[t]], P[t][: counts[t]]) for t in range(2)]
    return trees, ((int(a), int(b)) if status == greedy_kernels.CONNECTED else None), it, Q, counts


@pytest.mark.parametrize("exact", [True, False], ids=["coal for undecided", "undecided invalid"])
@pytest.mark.parametrize(("start", "goal", "seed"), [("M", "T", 0), ("B", "T", 1), ("T", "B", 2)])
def test_the_kernel_grows_the_python_loops_trees(ws, space, start, goal, seed, exact):
    rng = np.random.default_rng(seed)
    x0, x1 = (space.point_of(ws.scene.compartments[c].q) for c in (start, goal))
    coins = rng.uniform(size=600)
    _, lower, upper, *_ = GRRTStar(space)._greedy_kernel_args()
    samples = rng.uniform(lower, upper, size=(GREEDY_SAMPLES * 4, space.dim))
    eta = space.default_range
    py_trees, py_bridge, py_it = _python_greedy(space, x0, x1, coins, samples, 0.05, eta, exact)
    k_trees, k_bridge, k_it, Q, counts = _kernel_greedy(space, x0, x1, coins, samples, 0.05, eta, exact)
    assert (k_bridge, k_it) == (py_bridge, py_it)
    for (px, pp), (kx, kp) in zip(py_trees, k_trees, strict=True):
        assert len(px) == len(kx) > 1
        np.testing.assert_array_equal(np.array(px), kx)
        np.testing.assert_array_equal(np.array(pp), kp)
    for t in range(2):  # every stored configuration is phi of its point, free (certainly, without coal)
        np.testing.assert_allclose(Q[t][: counts[t]], space.geometry.manifold.configurations(k_trees[t][0]),
                                   atol=1e-12)
        assert ws.collision.valid_batch(Q[t][: counts[t]]).all()
        if not exact:
            assert (ws.collision.classify(Q[t][: counts[t]]) == 1).all()


def test_planner_paths_from_the_compiled_phase_pass_the_independent_check(ws, space):
    for seed, (start, goal) in enumerate([("B", "M"), ("M", "T"), ("T", "B")]):
        x0, x1 = (space.point_of(ws.scene.compartments[c].q) for c in (start, goal))
        r = GRRTStar(space, PlannerSettings(budget=600, stop_at_first=True)).solve(
            x0, x1, np.random.default_rng(seed), max_iterations=30_000)
        assert r.success, r.message
        assert math.isfinite(r.cost) and r.iterations < 30_000
        check = verify_path(space.geometry.manifold, ws.collision, r.path)
        assert check.valid, check.failure
        np.testing.assert_array_equal(r.path[[0, -1]], np.stack([x0, x1]))


def test_the_compiled_phase_is_deterministic_and_can_be_turned_off(ws, space):
    x0, x1 = (space.point_of(ws.scene.compartments[c].q) for c in "MT")

    def solve(iterations):
        return GRRTStar(space, PlannerSettings(budget=600, stop_at_first=True,
                                               compiled_greedy_iterations=iterations)).solve(
            x0, x1, np.random.default_rng(5), max_iterations=30_000)

    a, b, off = solve(20_000), solve(20_000), solve(0)
    np.testing.assert_array_equal(a.path, b.path)
    assert a.iterations == b.iterations and off.success and a.success
