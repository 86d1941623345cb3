"""The compiled improvement iteration (`kernels.improve`) against the planner's Python methods (`GRRTStar._nearest`,
`_insert`, `_connect`): the same paths, costs and statistics from the same seed and iterations, in both
representations and under every metric the kernels know; its subtree propagation against the Python tree's."""

import numpy as np
import pytest

from workbench.kernels import improve as improve_kernels
from workbench.planning.grrt import GRRTStar, PlannerSettings, _Tree
from workbench.planning.space import make_space
from workbench.planning.verify import verify_path

# (representation, metric, start, goal, iterations): each spends hundreds of iterations after its first solution
CASES = [("explicit", "euclidean", "B", "M", 3000), ("explicit", "kinetic", "B", "M", 2500),
         ("explicit", "flat", "M", "T", 3000), ("implicit", "euclidean", "B", "M", 2000)]


def _solve(ws, space, start, goal, iterations, compiled):
    ws.collision.reset_fast_stats()
    planner = GRRTStar(space, PlannerSettings(budget=600.0, compiled_improvement=compiled))
    assert (planner._improvement_kernel_args() is not None) == compiled
    a, b = (space.point_of(ws.scene.compartments[name].q) for name in (start, goal))
    result = planner.solve(a, b, np.random.default_rng(0), max_iterations=iterations)
    return result, dict(ws.collision.fast_stats)


@pytest.mark.parametrize("representation, metric, start, goal, iterations", CASES)
def test_compiled_iterations_equal_the_python_ones(ws, representation, metric, start, goal, iterations):
    """Both runs draw the same samples, so equal trees give equal paths, costs and counts of edges, edge states,
    cost evaluations and checked states; the improvement phase does real work in each case (edges checked after
    the greedy phase, which counts none) and the compiled run's path passes the independent check."""
    space = make_space(ws.geometry(representation, metric), ws.collision, seed=0)
    python, python_checks = _solve(ws, space, start, goal, iterations, compiled=False)
    compiled, compiled_checks = _solve(ws, space, start, goal, iterations, compiled=True)
    assert python.success and compiled.success
    assert python.stats["edges_checked"] > 30
    assert compiled.stats == python.stats and compiled_checks == python_checks
    assert compiled.iterations == python.iterations
    assert compiled.cost == pytest.approx(python.cost, rel=1e-12)
    assert compiled.path.shape == python.path.shape and np.allclose(compiled.path, python.path, rtol=0, atol=1e-12)
    assert verify_path(space.geometry.manifold, ws.collision, compiled.path).valid


def test_compiled_reparent_equals_the_python_tree():
    """Random trees, random reparentings (never under a node's own subtree): the compiled `reparent` leaves the
    same parents, costs-to-come (sums of edge costs along each branch) and children as `_Tree.reparent`."""
    rng = np.random.default_rng(3)
    python = _Tree(np.zeros(3), 200, np.eye(3))
    for i in range(1, 120):
        python.add(rng.standard_normal(3), int(rng.integers(i)), float(rng.uniform(0.1, 1.0)))
    compiled = _Tree(np.zeros(3), 200, np.eye(3))
    for i in range(1, python.n):
        compiled.add(python.X[i], int(python.parent[i]), float(python.edge[i]))
    stack = np.empty(python.n, dtype=np.int64)
    moved = 0
    while moved < 60:
        i, p = (int(k) for k in rng.integers(1, python.n, size=2))
        if i in _subtree(python, p) or p in _subtree(python, i):
            continue
        c = float(rng.uniform(0.1, 1.0))
        python.reparent(i, p, c)
        improve_kernels.reparent(compiled.arrays, i, p, c, stack)
        moved += 1
    n = python.n
    assert np.array_equal(compiled.parent[:n], python.parent[:n]) and np.array_equal(compiled.g[:n], python.g[:n])
    assert all(sorted(compiled.children(i)) == sorted(python.children(i)) for i in range(n))
    for i in range(1, n):
        assert python.g[i] == pytest.approx(sum(python.edge[j] for j in python.branch(i)[:-1]), rel=1e-12)
        assert i in python.children(int(python.parent[i]))


def _subtree(tree, i):
    out, stack = set(), [i]
    while stack:
        j = stack.pop()
        out.add(j)
        stack.extend(tree.children(j))
    return out


def test_the_cheapest_bridge_is_numpys_argmin_of_the_path_costs():
    """_Bridges keeps every added row through its growth, and `best` gives np.argmin's bridge and path cost of
    g_start[a] + c + g_goal[b] (the same sums, the first of equal ones, the first NaN) as the trees' costs change."""
    from workbench.planning.grrt import _Bridges

    rng = np.random.default_rng(5)
    typical = np.eye(3)
    trees = [_Tree(np.zeros(3), 400, typical), _Tree(np.ones(3), 400, typical)]
    for tree in trees:
        for i in range(1, 300):
            tree.add(rng.standard_normal(3), int(rng.integers(i)), float(rng.uniform(0.1, 1.0)))
    bridges, rows = _Bridges(cap=4), []
    for _ in range(200):
        row = (int(rng.integers(300)), int(rng.integers(300)), float(rng.choice([0.5, 1.0, rng.uniform()])))
        bridges.append(row)
        rows.append(row)
        a, b, c = (np.array(col) for col in zip(*rows, strict=True))
        costs = trees[0].g[a] + c + trees[1].g[b]
        k, cost = bridges.best(trees)
        assert k == int(np.argmin(costs)) and cost == costs[k]
        assert bridges[k] == rows[k]
        trees[int(rng.integers(2))].g[int(rng.integers(1, 300))] *= 0.9  # as rewiring lowers costs-to-come
    assert len(bridges) == 200 and [bridges[k] for k in range(200)] == rows
    bridges.c[7] = np.nan
    assert bridges.best(trees)[0] == 7
    with pytest.raises(IndexError):
        bridges[200]
