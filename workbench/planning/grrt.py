"""G-RRT*: bidirectional anytime RRT* with greedy connection and the greedy informed set (Kyaw et al. 2024).

Two trees grow from the start and the goal. Each iteration samples a point (uniformly, or once a solution exists
from the greedy informed set: points whose admissible estimate |x - start|_A + |goal - x|_A is at most the largest
such estimate over the states of the current solution; A is the space's constant lower-bound matrix, so the set is a
prolate hyperspheroid sampled directly), extends the smaller tree towards it, chooses the new node's parent among its
k nearest neighbours by cost-to-come, rewires them, and greedily connects the other tree to the new node
(RRT-Connect style repeated extension). Until the first solution the trees grow greedily, each new node hanging from
its nearest neighbour (typical metric) without rewiring and with its edge cost deferred; at the first solution the
deferred costs are computed, and from then on every insertion chooses the best parent and rewires, so later samples
keep improving the early nodes' costs. Nearest neighbours (within the local radius), parents and rewiring
use the exact induced midpoint distance on candidates preselected under the typical (mean) metric, evaluated in
ascending order of the admissible lower bound and stopped as soon as the bound cannot beat the best exact value
(lower-bound-first pruning). Anytime: runs to the budget, keeping the best path and its cost history.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from workbench.errors import WorkbenchError
from workbench.kernels import greedy as greedy_kernels
from workbench.kernels import improve as improve_kernels
from workbench.planning import DEFAULT_RESTARTS
from workbench.planning.space import CONSTRAINT_TOLERANCE, PlanningSpace

GREEDY_CHUNK = 256  # compiled greedy iterations between budget, cancellation and progress checks
GREEDY_SAMPLES = 8192  # box samples of u drawn at a time for the compiled greedy phase


class PlanningError(WorkbenchError):
    """The planning problem is ill-posed: an invalid start or goal, or no path within the budget."""


@dataclass
class PlannerSettings:
    """G-RRT* settings.

    `range`: the steering step (rad; Euclidean norm in u for explicit, max-abs in q for implicit; None takes the
    space's default: 1.2 and 0.3, see the spaces) until the first solution; `improve_range` the step after it (None
    takes the space's `default_improve_range`: 1.2 and 0.6). `rewire_factor` scales the neighbour count
    k = rewire_factor * 2e(1 + 1/d) log n. `goal_bias`: probability of sampling the other tree's root before a
    solution exists. `stop_at_first`: end the run at the first solution. `improve_for`: once a solution exists,
    end the run at this many seconds (None: run to the budget); `budget` still bounds the search for a first one.
    `improve_iterations`: the same in iterations (the `max_iterations` of `solve` still bounds the search).
    `compiled_greedy_iterations`: run up to this many iterations of the greedy phase in one compiled kernel first
    (`kernels.greedy`: the same steps and checks, coal called back for the states the sphere checker leaves
    undecided), then go on in Python if the trees have not met; 0 turns it off. `compiled_improvement`: after the
    first solution, run each iteration's nearest node, steering, insertion, rewiring and connection in one compiled
    call (`kernels.improve`: the same steps, prunings and checks as the Python methods, which stay the reference and
    run when this is False, the checker has no sphere model or the kernels do not know the metric)."""

    budget: float = 10.0
    range: float | None = None
    improve_range: float | None = None
    rewire_factor: float = 1.0
    goal_bias: float = 0.05
    max_nodes: int = 200_000
    nearest_candidates: int = 3
    progress_interval: float = 0.1
    stop_at_first: bool = False
    improve_for: float | None = None
    improve_iterations: int | None = None
    compiled_greedy_iterations: int = 20_000
    compiled_improvement: bool = True


@dataclass
class PlanResult:
    """A planner's answer. `path` (N, dim) in planning coordinates, `configurations` (N, 14); `cost` is its induced
    length under the planning metric (sum of midpoint distances); `history` lists (seconds, cost) improvements.
    `candidates`: every independent run's best path (`solve_with_restarts`; the one path for a single run).
    Progress messages carry iterations, elapsed (s), best_cost and nodes, and `best_q` (the current best path's
    configurations, (N, 14) as lists) whenever the best cost improved since the previous message."""

    success: bool
    path: np.ndarray
    configurations: np.ndarray
    cost: float
    first_solution_time: float
    iterations: int
    elapsed: float
    history: list[tuple[float, float]] = field(default_factory=list)
    stats: dict[str, int] = field(default_factory=dict)
    message: str = ""
    candidates: list[np.ndarray] = field(default_factory=list)


class _Tree:
    """A tree with preallocated arrays: points X (cap, dim), parent (cap,), cost-to-come g (cap,), the edge cost to
    the parent (cap,), child lists (first_child, next_sibling, prev_sibling (cap,), -1 for none) and the points
    times the typical metric's factor W (cap, dim), as the compiled improvement iteration takes them (`arrays`)."""

    def __init__(self, root: np.ndarray, cap: int, typical: np.ndarray) -> None:
        self.X = np.empty((cap, len(root)))
        self.parent = np.full(cap, -1, dtype=np.int64)
        self.g = np.empty(cap)
        self.edge = np.empty(cap)  # cost of the edge to the parent
        self.first_child = np.full(cap, -1, dtype=np.int64)
        self.next_sibling = np.full(cap, -1, dtype=np.int64)
        self.prev_sibling = np.full(cap, -1, dtype=np.int64)
        self.W = np.empty((cap, len(root)))
        self.typical = typical
        self.n = 0
        self.add(root, -1, 0.0)

    @property
    def arrays(self) -> tuple:
        """(X, parent, g, edge, first_child, next_sibling, prev_sibling, W): the tree of `kernels.improve`."""
        return (self.X, self.parent, self.g, self.edge, self.first_child, self.next_sibling, self.prev_sibling,
                self.W)

    def add(self, x: np.ndarray, parent: int, edge_cost: float) -> int:
        i = self.n
        self.X[i] = x
        self.W[i] = x @ self.typical
        self.parent[i] = parent
        self.edge[i] = edge_cost
        self.g[i] = 0.0 if parent < 0 else self.g[parent] + edge_cost  # NaN while the edge cost is deferred
        if parent >= 0:
            self._link(i, parent)
        self.n += 1
        return i

    def _link(self, i: int, parent: int) -> None:
        """Put node i first in parent's child list."""
        head = self.first_child[parent]
        self.prev_sibling[i], self.next_sibling[i] = -1, head
        if head >= 0:
            self.prev_sibling[head] = i
        self.first_child[parent] = i

    def children(self, i: int) -> list[int]:
        out, c = [], int(self.first_child[i])
        while c >= 0:
            out.append(c)
            c = int(self.next_sibling[c])
        return out

    def reparent(self, i: int, parent: int, edge_cost: float) -> None:
        prev, nxt = self.prev_sibling[i], self.next_sibling[i]
        if prev >= 0:
            self.next_sibling[prev] = nxt
        else:
            self.first_child[self.parent[i]] = nxt
        if nxt >= 0:
            self.prev_sibling[nxt] = prev
        self.parent[i] = parent
        self.edge[i] = edge_cost
        self._link(i, parent)
        stack = [i]
        while stack:  # propagate the new cost-to-come through the subtree
            j = stack.pop()
            self.g[j] = self.g[self.parent[j]] + self.edge[j]
            stack.extend(self.children(j))

    def branch(self, i: int) -> list[int]:
        out = []
        while i >= 0:
            out.append(i)
            i = int(self.parent[i])
        return out


class _Bridges:
    """The edges that join the two trees: (node in the start tree, node in the goal tree, edge cost) rows in arrays
    that grow by doubling, so that adding one is O(1) and the cheapest path through them is one compiled pass
    (`best`)."""

    def __init__(self, cap: int = 64) -> None:
        self.a = np.empty(cap, dtype=np.int64)
        self.b = np.empty(cap, dtype=np.int64)
        self.c = np.empty(cap)
        self.n = 0

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, k: int) -> tuple[int, int, float]:
        if not 0 <= k < self.n:
            raise IndexError(k)
        return int(self.a[k]), int(self.b[k]), float(self.c[k])

    def append(self, bridge: tuple[int, int, float]) -> None:
        if self.n == len(self.a):
            for name in ("a", "b", "c"):
                old = getattr(self, name)
                grown = np.empty(2 * len(old), dtype=old.dtype)
                grown[: self.n] = old
                setattr(self, name, grown)
        self.a[self.n], self.b[self.n], self.c[self.n] = bridge
        self.n += 1

    def best(self, trees: list[_Tree]) -> tuple[int, float]:
        """(k, cost) of the bridge with the cheapest path cost g_start + edge + g_goal (the first of equal ones),
        under the trees' current costs-to-come (rewiring may have lowered any of them)."""
        k, cost = improve_kernels.best_bridge(trees[0].g, trees[1].g, self.a, self.b, self.c, self.n)
        return int(k), float(cost)


class GRRTStar:
    """G-RRT* over a PlanningSpace. `solve` is deterministic for a given seed (and stops on the budget, so the
    number of iterations, hence the path, can vary with machine speed; pass `max_iterations` for exact repeats)."""

    def __init__(self, space: PlanningSpace, settings: PlannerSettings | None = None) -> None:
        self.space = space
        settings = settings or PlannerSettings()
        if settings.range is None:
            settings = PlannerSettings(**{**settings.__dict__, "range": space.default_range})
        if settings.improve_range is None:
            settings = PlannerSettings(**{**settings.__dict__, "improve_range": space.default_improve_range})
        self.settings = settings
        self._step = settings.range  # the steering step now: `range`, then `improve_range` once a solution exists

    # --------------------------------------------------------------------------------------------- queries
    def _candidates(self, tree: _Tree, x: np.ndarray, m: int) -> np.ndarray:
        """The m nodes closest to x under the typical metric (cheap, vectorized over the whole tree)."""
        d = self.space.typical_distances(x, tree.X[: tree.n])
        if tree.n <= m:
            return np.argsort(d)
        idx = np.argpartition(d, m - 1)[:m]
        return idx[np.argsort(d[idx])]

    def _nearest(self, tree: _Tree, x: np.ndarray) -> tuple[int, float]:
        """Nearest node to x. Candidates come from the typical metric; those within the local radius (twice the
        steering range, under the admissible bound) are ranked by the exact induced distance, lower-bound-first.
        A far sample has no meaningful midpoint distance (the approximation is local and the implicit inverse
        retraction diverges), so it is steered towards from the typical-metric nearest node."""
        cand = self._candidates(tree, x, self.settings.nearest_candidates)
        lb = self.space.lower_bounds(x, tree.X[cand])
        local = 2.0 * self._step
        best, best_c = int(cand[0]), math.inf
        for j in np.argsort(lb):
            if lb[j] >= min(best_c, local):
                break
            c = self.space.cost(x, tree.X[cand[j]])
            if c < best_c:
                best, best_c = int(cand[j]), c
        return best, best_c

    def _neighbours(self, tree: _Tree, x: np.ndarray) -> np.ndarray:
        """The k nearest nodes under the typical metric, k from the RRT* rule k = f 2e(1 + 1/d) log n."""
        k = min(tree.n, max(1, math.ceil(self.settings.rewire_factor * 2 * math.e * (1 + 1 / self.space.dim)
                                         * math.log(tree.n + 1))))
        return self._candidates(tree, x, k)

    # --------------------------------------------------------------------------------------------- growth
    def _insert(self, tree: _Tree, x_new: np.ndarray) -> int | None:
        """Add x_new with the best valid parent among its neighbours, then rewire them; None if no valid parent.
        Exact edge costs are computed only where the admissible bound can still beat the current choice."""
        nbrs = self._neighbours(tree, x_new)
        lb = self.space.lower_bounds(x_new, tree.X[nbrs])
        g = tree.g[nbrs]
        exact = np.full(len(nbrs), np.inf)
        best_through = math.inf
        for j in np.argsort(g + lb):
            if g[j] + lb[j] >= best_through:
                break
            exact[j] = self.space.cost(tree.X[nbrs[j]], x_new)
            best_through = min(best_through, g[j] + exact[j])
        parent = -1
        for j in np.argsort(g + exact):
            if not math.isfinite(exact[j]):
                break
            if self.space.edge_valid(tree.X[nbrs[j]], x_new):
                parent = int(j)
                break
        if parent < 0:
            return None
        i = tree.add(x_new, int(nbrs[parent]), float(exact[parent]))
        for j in np.argsort(lb):
            node = int(nbrs[j])
            if node == tree.parent[i] or tree.g[i] + lb[j] >= tree.g[node]:
                continue
            c = exact[j] if math.isfinite(exact[j]) else self.space.cost(x_new, tree.X[node])
            if tree.g[i] + c < tree.g[node] and self.space.edge_valid(x_new, tree.X[node]):
                tree.reparent(node, i, float(c))
        return i

    def _connect(self, tree: _Tree, target: np.ndarray, greedy: bool) -> tuple[int, float] | None:
        """Greedily extend `tree` towards `target` until it reaches it (returns the last node and the cost of the
        final edge onto target, NaN in the greedy phase) or is blocked (None)."""
        near = self._nearest_typical(tree, target) if greedy else self._nearest(tree, target)[0]
        while True:
            x = tree.X[near]
            step = self.space.steer(x, target, self._step)
            if step is None or not self.space.edge_valid(x, step):
                return None
            if np.array_equal(step, target):
                return near, math.nan if greedy else self.space.cost(x, target)
            if tree.n >= len(tree.X):
                return None
            near = tree.add(step, near, math.nan if greedy else self.space.cost(x, step))

    def _greedy_kernel_args(self) -> tuple | None:
        """(chart, sample box lower, upper, the compiled greedy phase's arguments after `max_nodes`: chart,
        projection, joint box, sphere checker), or None when the checker has no sphere model. `chart`: the space
        plans on the explicit chart (its manifold has the compiled phi), else on Q by projection."""
        space = self.space
        if not space.checker.fast:
            return None
        manifold = space.geometry.manifold
        lim = space.robot.limits
        tail = (lim.q_lo, lim.q_hi, *space.checker.classify_args)
        if hasattr(manifold, "kernel_args"):
            none = np.zeros(5)
            return (True, manifold.lower, manifold.upper, *manifold.kernel_args, np.empty((2, 4, 4)), np.eye(4), none,
                    none, 0.0, *tail)
        tcp, grasp_inv, proj = manifold.projection_kernel_args
        sample_proj = proj.copy()  # the space's admission of samples: 50 Newton steps, its sample displacement
        sample_proj[1], sample_proj[4] = 50, space.sample_displacement
        return (False, lim.q_lo, lim.q_hi, np.empty((3, 4, 4)), np.empty((6, 8)), 1, 1, 0.0, tcp, grasp_inv, proj,
                sample_proj, CONSTRAINT_TOLERANCE, *tail)

    def edges_free(self, X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The planner's compiled edge check (`kernels.greedy.edges_free_batch`, the `edge_free` its compiled loops
        call, with coal for the states the sphere checker leaves undecided) of the local curves X[i] -> Y[i] (N, dim),
        their end configurations computed first as the planner keeps them at its nodes: (free (N,) bool, states
        classified per edge (N,) int), or None without the sphere checker. The same answers as
        `PlanningSpace.edge_valid`."""
        args = self._greedy_kernel_args()
        if args is None:
            return None
        chart, _, _, frames, limits, shoulder, wrist, margin, tcp, grasp_inv, proj, _, _, *tail = args
        space = self.space
        if len(X) != len(Y):
            raise ValueError(f"edges_free needs as many end points as start points ({len(Y)} and {len(X)})")
        X = np.ascontiguousarray(X, dtype=float).reshape(len(X), space.dim)
        Y = np.ascontiguousarray(Y, dtype=float).reshape(len(Y), space.dim)
        QA, QB = ([space.configuration(x) for x in P] for P in (X, Y))
        if any(q is None for q in QA + QB):
            raise ValueError("an edge's end point has no configuration (outside the chart)")
        QA, QB = (np.array(Q, dtype=float).reshape(len(X), 14) for Q in (QA, QB))
        with greedy_kernels.exact_checker(space.checker.exact_free):
            return greedy_kernels.edges_free_batch(chart, X, Y, QA, QB, True, space.resolution, 14, frames, limits,
                                                   shoulder, wrist, margin, tcp, grasp_inv, proj, *tail)

    def _compiled_greedy(self, trees: list[_Tree], rng: np.random.Generator, t0: float,
                         progress: Callable[[dict], None] | None, cancel: Callable[[], bool] | None,
                         max_iterations: int | None) -> tuple[int, tuple[int, int] | None]:
        """The greedy phase (either representation) in compiled chunks of GREEDY_CHUNK iterations
        (`kernels.greedy.greedy_connect`) until the trees meet, `compiled_greedy_iterations` or `max_iterations`
        pass, the budget ends or `cancel()`; its nodes are added to `trees`. Returns (iterations used, the bridge
        (node in tree 0, node in tree 1) or None)."""
        s, space = self.settings, self.space
        chart, lower, upper, *args = self._greedy_kernel_args()
        cap = min(s.max_nodes, s.compiled_greedy_iterations + 2)
        X = [np.empty((cap, space.dim)), np.empty((cap, space.dim))]
        Q = [np.empty((cap, 14)), np.empty((cap, 14))]
        P = [np.full(cap, -1, dtype=np.int64), np.full(cap, -1, dtype=np.int64)]
        W = [np.empty((cap, space.dim)), np.empty((cap, space.dim))]
        typical = np.ascontiguousarray(space.typical_factor)
        for t, tree in enumerate(trees):
            X[t][0], Q[t][0], W[t][0] = tree.X[0], space.configuration(tree.X[0]), tree.X[0] @ typical
        counts = np.ones(2, dtype=np.int64)
        total = s.compiled_greedy_iterations if max_iterations is None else min(max_iterations,
                                                                                s.compiled_greedy_iterations)
        samples, k = rng.uniform(lower, upper, size=(GREEDY_SAMPLES, space.dim)), 0
        it, link, last_report = 0, None, 0.0
        while it < total:
            elapsed = time.perf_counter() - t0
            if elapsed >= s.budget or (cancel and cancel()):
                break
            if progress and elapsed - last_report >= s.progress_interval:
                last_report = elapsed
                progress({"iterations": it, "elapsed": elapsed, "best_cost": math.inf, "nodes": int(counts.sum())})
            coins = rng.uniform(size=min(GREEDY_CHUNK, total - it))
            done = 0
            with greedy_kernels.exact_checker(space.checker.exact_free):
                while True:
                    status, done, k, a, b = greedy_kernels.greedy_connect(
                        chart, X[0], Q[0], P[0], W[0], X[1], Q[1], P[1], W[1], counts, coins, done, len(coins),
                        samples, k, s.goal_bias, s.range, typical, True, space.resolution, 14, cap, *args)
                    if status != greedy_kernels.SAMPLES_USED:
                        break
                    samples, k = rng.uniform(lower, upper, size=(GREEDY_SAMPLES, space.dim)), 0
            it += done
            if status == greedy_kernels.CONNECTED:
                link = (int(a), int(b))
                break
            if status == greedy_kernels.TREE_FULL:
                break
        for t, tree in enumerate(trees):
            for i in range(1, int(counts[t])):
                tree.add(X[t][i], int(P[t][i]), math.nan)
        return it, link

    def _improvement_kernel_args(self) -> tuple | None:
        """The compiled improvement iteration's arguments after `step` (`kernels.improve.improve_iteration`), or None
        when it does not apply (the setting is off, the checker has no sphere model, or the kernels do not know the
        metric)."""
        space = self.space
        greedy = self._greedy_kernel_args()
        costs = space.geometry.cost_kernel_args
        if not self.settings.compiled_improvement or greedy is None or costs is None:
            return None
        chart, _, _, *head = greedy
        edge_args = (*head[:8], *head[9:])  # the greedy phase's without its sample projection settings
        s = self.settings
        return (s.rewire_factor, s.nearest_candidates, space.resolution, 14, np.ascontiguousarray(space.L),
                np.ascontiguousarray(space.typical_factor), chart, costs, edge_args)

    def _compiled_iteration(self, trees: list[_Tree], a: int, x_rand: np.ndarray,
                            args: tuple) -> tuple[int, int, float] | None:
        """One improvement iteration (`_nearest`, steer, `_insert`, `_connect`) in one compiled call, tree a
        extended towards x_rand: the bridge (node in tree 0, node in tree 1, its cost) when the other tree reached
        the new node, else None. The space's and the checker's statistics count as the Python methods count."""
        space = self.space
        counts = np.array([trees[0].n, trees[1].n], dtype=np.int64)
        counters = np.zeros(5, dtype=np.int64)
        with greedy_kernels.exact_checker(space.checker.exact_free), \
                improve_kernels.cost_fallback(space.geometry.distance):
            status, i, j, c = improve_kernels.improve_iteration(
                a, np.ascontiguousarray(x_rand, dtype=float), (trees[0].arrays, trees[1].arrays), counts, self._step,
                *args, counters)
        trees[0].n, trees[1].n = int(counts[0]), int(counts[1])
        for key, k in (("edges_checked", improve_kernels.EDGES), ("states_checked", improve_kernels.EDGE_STATES),
                       ("cost_evaluations", improve_kernels.COSTS)):
            space.stats[key] += int(counters[k])
        space.checker.fast_stats["states"] += int(counters[improve_kernels.STATES])
        space.checker.fast_stats["colliding"] += int(counters[improve_kernels.COLLIDING])
        if status != improve_kernels.CONNECTED:
            return None
        return (int(i), int(j), float(c)) if a == 0 else (int(j), int(i), float(c))

    def load_kernels(self, start: np.ndarray, goal: np.ndarray) -> None:
        """Run the best-bridge pass and one compiled improvement iteration on two one-node trees (start, goal; the
        goal is the sample) so that numba loads, or compiles, their kernels now (`motion.load_kernels`). Nothing is
        kept; the space's statistics count the iteration."""
        typical = np.ascontiguousarray(self.space.typical_factor)
        trees = [_Tree(start, 4, typical), _Tree(goal, 4, typical)]
        bridges = _Bridges()
        bridges.append((0, 0, 0.0))
        bridges.best(trees)
        args = self._improvement_kernel_args()
        if args is not None:
            self._compiled_iteration(trees, 0, goal, args)

    def _nearest_typical(self, tree: _Tree, x: np.ndarray) -> int:
        """The node closest to x under the typical metric (the first of `_candidates(tree, x, 1)`, by argmin)."""
        return int(np.argmin(self.space.typical_distances(x, tree.X[: tree.n])))

    def _fill_costs(self, trees: list[_Tree], bridges: _Bridges) -> None:
        """Compute the exact edge costs deferred during the greedy phase (parents precede children)."""
        for tree in trees:
            for i in range(1, tree.n):
                if math.isnan(tree.edge[i]):
                    tree.edge[i] = self.space.cost(tree.X[tree.parent[i]], tree.X[i])
                tree.g[i] = tree.g[tree.parent[i]] + tree.edge[i]
        for k in range(len(bridges)):
            a, b, c = bridges[k]
            if math.isnan(c):
                bridges.c[k] = self.space.cost(trees[0].X[a], trees[1].X[b])

    # --------------------------------------------------------------------------------------------- solve
    def solve(self, start: np.ndarray, goal: np.ndarray, rng: np.random.Generator,
              progress: Callable[[dict], None] | None = None, cancel: Callable[[], bool] | None = None,
              max_iterations: int | None = None) -> PlanResult:
        """Plan from start to goal (planning coordinates). Raises PlanningError for an invalid start or goal."""
        space, s = self.space, self.settings
        space.reset()
        self._step = s.range
        for name, x in (("start", start), ("goal", goal)):
            q = space.configuration(x)
            if q is None:
                raise PlanningError(f"the {name} lies outside the explicit chart")
            if not space.checker.valid(q):
                pairs = space.checker.colliding_pairs(q)
                why = f"collides ({', '.join(f'{a}/{b}' for a, b in pairs[:3])})" if pairs else "violates joint limits"
                raise PlanningError(f"the {name} configuration {why}")
        t0 = time.perf_counter()
        typical = np.ascontiguousarray(space.typical_factor)
        trees = [_Tree(start, s.max_nodes, typical), _Tree(goal, s.max_nodes, typical)]
        bridges = _Bridges()
        best_cost, best_bridge, first_time = math.inf, None, math.nan
        informed_c = math.inf
        history: list[tuple[float, float]] = []
        it = 0
        last_report = 0.0
        reported_cost = math.inf
        greedy = True  # until the first solution: RRT-Connect growth, edge costs deferred
        improvement = self._improvement_kernel_args()
        if space.edge_valid(start, goal):
            bridges.append((0, 0, space.cost(start, goal)))
        if not bridges and s.compiled_greedy_iterations > 0 and self._greedy_kernel_args() is not None:
            it, link = self._compiled_greedy(trees, rng, t0, progress, cancel, max_iterations)
            if link is not None:
                bridges.append((*link, math.nan))
        while True:
            elapsed = time.perf_counter() - t0
            if elapsed >= s.budget or (cancel and cancel()) or (max_iterations is not None and it >= max_iterations) \
                    or (best_bridge is not None and (s.stop_at_first
                                                     or (s.improve_for is not None and elapsed >= s.improve_for)
                                                     or (s.improve_iterations is not None
                                                         and it >= s.improve_iterations))):
                break
            # best solution so far (rewiring may have lowered any bridge's cost)
            if bridges and greedy:
                greedy = False
                self._step = s.improve_range
                self._fill_costs(trees, bridges)
            if bridges:
                k, cost = bridges.best(trees)
                if cost < best_cost - 1e-12:
                    best_cost, best_bridge = cost, bridges[k]
                    if math.isnan(first_time):
                        first_time = elapsed
                    history.append((elapsed, best_cost))
                    informed_c = self._informed_threshold(trees, best_bridge, start, goal)
            if progress and elapsed - last_report >= s.progress_interval:
                last_report = elapsed
                info = {"iterations": it, "elapsed": elapsed, "best_cost": best_cost, "nodes": trees[0].n + trees[1].n}
                if best_cost < reported_cost:  # the anytime path, sent whenever it improved since the last report
                    reported_cost = best_cost
                    info["best_q"] = [space.configuration(x).tolist() for x in self._path(trees, best_bridge)]
                progress(info)
            it += 1
            a = 0 if trees[0].n <= trees[1].n else 1  # balanced growth: extend the smaller tree
            ta, tb = trees[a], trees[1 - a]
            if math.isfinite(informed_c):
                x_rand = space.sample_informed(rng, start, goal, informed_c)
            elif rng.uniform() < s.goal_bias:
                x_rand = tb.X[0].copy()
            else:
                x_rand = space.sample_uniform(rng)
            if x_rand is None or ta.n >= s.max_nodes - 1:
                continue
            if not greedy and improvement is not None:
                bridge = self._compiled_iteration(trees, a, x_rand, improvement)
                if bridge is not None:
                    bridges.append(bridge)
                continue
            near = self._nearest_typical(ta, x_rand) if greedy else self._nearest(ta, x_rand)[0]
            x_new = space.steer(ta.X[near], x_rand, self._step)
            if x_new is None or not space.point_valid(x_new):
                continue
            if not greedy:
                i = self._insert(ta, x_new)
            elif space.edge_valid(ta.X[near], x_new):  # greedy phase: extend like RRT-Connect
                i = ta.add(x_new, near, math.nan)
            else:
                i = None
            if i is None:
                continue
            link = self._connect(tb, x_new, greedy)
            if link is not None:
                j, c = link
                bridges.append((i, j, c) if a == 0 else (j, i, c))
        elapsed = time.perf_counter() - t0
        stats = dict(space.stats, nodes=trees[0].n + trees[1].n)
        if best_bridge is None:
            return PlanResult(False, np.empty((0, space.dim)), np.empty((0, 14)), math.inf, math.nan, it, elapsed,
                              history, stats, f"no path found in {elapsed:.1f} s ({it} iterations)")
        path = self._path(trees, best_bridge)
        Q = np.array([space.configuration(x) for x in path])
        return PlanResult(True, path, Q, best_cost, first_time, it, elapsed, history, stats, "solved", [path])

    @staticmethod
    def _path(trees: list[_Tree], bridge: tuple[int, int, float]) -> np.ndarray:
        a, b, _ = bridge
        left = trees[0].branch(a)[::-1]
        right = trees[1].branch(b)
        return np.concatenate([trees[0].X[left], trees[1].X[right]])

    def _informed_threshold(self, trees: list[_Tree], bridge: tuple[int, int, float], start: np.ndarray,
                            goal: np.ndarray) -> float:
        """Greedy informed set: the largest admissible estimate over the states of the current solution."""
        P = self._path(trees, bridge)
        est = self.space.lower_bounds(start, P) + self.space.lower_bounds(goal, P)
        return float(est.max())


def solve_with_restarts(planner: GRRTStar, start: np.ndarray, goal: np.ndarray, rng: np.random.Generator,
                        restarts: int = DEFAULT_RESTARTS, progress: Callable[[dict], None] | None = None,
                        cancel: Callable[[], bool] | None = None,
                        max_iterations: int | None = None) -> PlanResult:
    """Split the budget among `restarts` independent G-RRT* runs (fresh trees; the first draws from `rng` itself,
    so with one restart this is `planner.solve`, the others from generators spawned from it) and
    return the cheapest run's result, with every run's best path in `candidates` for post-processing to choose
    from. Why: within one run the raw cost says little about the route's homotopy class (measured on B->M under
    the kinetic metric: a raw cost of 24 post-processed to 1.72, one of 11 to 4.6), and one run rarely leaves
    the class of its first solution, so independent runs are the cheap way to see several classes.

    The runs are at most `restarts` and at most one per `space.min_run_seconds` of the budget (the implicit
    space's runs need about a second to leave the class of their first solution; `runs` in the progress reports
    is their number). Run k may use what the earlier runs left of the budget, but once it has a solution it stops
    at its share, remaining / (runs - k); so a slow first solution borrows from the later runs rather than failing.
    `max_iterations` (exact repeats) is shared the same way. Times, iterations and the cost history are for the whole
    search (history times offset by the earlier runs); `first_solution_time` is the first run's that found one."""
    budget = planner.settings.budget
    if planner.space.min_run_seconds > 0.0:  # no more runs than the space's least useful run fits in the budget
        restarts = max(1, min(restarts, int(budget / planner.space.min_run_seconds)))
    results: list[PlanResult] = []
    spent, iterations, best = 0.0, 0, math.inf
    history: list[tuple[float, float]] = []
    first = math.nan
    for k, run_rng in enumerate([rng, *rng.spawn(restarts - 1)]):  # run 0 is the plain planner's run
        remaining = budget - spent
        if remaining <= 0.0 or (cancel and cancel()):
            break
        left = None if max_iterations is None else max_iterations - iterations
        if left is not None and left <= 0:
            break
        settings = PlannerSettings(**{**planner.settings.__dict__, "budget": remaining,
                                      "improve_for": remaining / (restarts - k),
                                      "improve_iterations": None if left is None else -(-left // (restarts - k))})

        def report(d: dict, offset=spent, done=iterations, best_before=best, run=k) -> None:
            if progress:
                if d["best_cost"] >= best_before:  # an earlier run's path is still the best: keep showing it
                    d = {key: value for key, value in d.items() if key != "best_q"}
                progress({**d, "elapsed": offset + d["elapsed"], "iterations": done + d["iterations"],
                          "best_cost": min(best_before, d["best_cost"]), "run": run, "runs": restarts})

        result = GRRTStar(planner.space, settings).solve(
            start, goal, run_rng, progress=report, cancel=cancel,
            max_iterations=left)
        results.append(result)
        if result.success:
            if math.isnan(first):
                first = spent + result.first_solution_time
            history += [(spent + t, c) for t, c in result.history if c < best]
            best = min(best, result.cost)
        spent += result.elapsed
        iterations += result.iterations
    solved = [r for r in results if r.success]
    stats = {key: sum(r.stats.get(key, 0) for r in results) for key in results[0].stats} if results else {}
    if not solved:
        return PlanResult(False, np.empty((0, planner.space.dim)), np.empty((0, 14)), math.inf, math.nan,
                          iterations, spent, [], stats, f"no path found in {spent:.1f} s ({iterations} iterations)")
    top = min(solved, key=lambda r: r.cost)
    return PlanResult(True, top.path, top.configurations, top.cost, first, iterations, spent, history, stats,
                      "solved", [r.path for r in solved])
