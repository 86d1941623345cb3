"""Planning spaces: what G-RRT* needs from a manifold representation, a metric and a validity checker.

A planning point x is a chart parameter u (8,) for the explicit representation and a configuration q (14,) on Q for
the implicit one. Each space provides uniform and informed sampling, steering, the local planner's discretized edge
(checked at a fixed joint resolution for collision, limits and chart validity or projection success), exact edge
costs (the induced midpoint distance) and an admissible lower bound |y - x|_A with a constant SPD matrix A below
the induced metric (estimated by sampling, times a safety factor).
"""

from __future__ import annotations

import itertools
import weakref

import numpy as np

from workbench.collision import CollisionChecker
from workbench.geometry.explicit import PARAMETER_JOINTS, ExplicitManifold
from workbench.geometry.induced import InducedGeometry
from workbench.geometry.metrics import Flat
from workbench.kernels import edges as edge_kernels

CONSTRAINT_TOLERANCE = 1e-8  # |h| accepted on edge states (max-abs)
CHART_DRAWS = 1024  # u drawn at a time by `ImplicitSpace.chart_informed_points`
_BALL8_VOLUME = np.pi**4 / 24  # of the unit ball of R^8


# geometry -> {(space type, seed, samples, safety): (A, T)}: each space's metric bounds, computed once (`PlanningSpace`)
_METRIC_BOUNDS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def metric_bounds(matrices: np.ndarray, safety: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, T) for sampled SPD matrices M (k, d, d): T = mean(M), the typical metric used to order candidates, and
    A = safety * c * T with c the smallest generalized eigenvalue of (M, T) over the samples, so A <= safety * M."""
    mean = matrices.mean(axis=0)
    Linv = np.linalg.inv(np.linalg.cholesky(mean))
    c = min(float(np.linalg.eigvalsh(Linv @ M @ Linv.T)[0]) for M in matrices)
    return safety * c * mean, mean


class PlanningSpace:
    """Common machinery; subclasses fill in the representation-specific pieces."""

    geometry: InducedGeometry
    dim: int
    default_range: float  # the steering step until the first solution (`PlannerSettings.range`)
    default_improve_range: float  # the steering step after it (`PlannerSettings.improve_range`)
    informed_batch: int  # informed samples drawn and admitted at a time (`sample_informed`)
    uniform_batch: int  # uniform draws admitted at a time (`sample_uniform`)
    uniform_attempts: int  # batches `sample_uniform` draws before it gives up
    min_run_seconds = 0.0  # the least budget one of `solve_with_restarts`'s runs gets (fewer runs when it is short)

    def __init__(self, geometry: InducedGeometry, checker: CollisionChecker, resolution: float = 0.02,
                 bound_samples: int = 300, bound_safety: float = 0.5, seed: int = 0) -> None:
        self.geometry = geometry
        self.checker = checker
        self.robot = geometry.robot
        self.resolution = resolution
        self.bound_safety = bound_safety
        self.A, typical = self._shared_metric_bounds(seed, bound_samples)
        self.L = np.linalg.cholesky(self.A)  # A = L L^T; whitened coordinates y = L^T x
        self._typical = np.linalg.cholesky(typical)  # typical_distances(x, Y) = |(Y - x) @ _typical|^2 per row
        self.stats = {"edges_checked": 0, "states_checked": 0, "cost_evaluations": 0}
        self._informed_frame: tuple | None = None
        self._informed_key: tuple | None = None
        self._informed_pending: list[tuple[np.ndarray, np.ndarray]] = []  # (drawn, admitted) points
        self._uniform_pending: list[np.ndarray] = []  # admitted uniform points
        self._edge_tail: tuple | None = None  # (checker, the compiled edge kernel's arguments after `check`)

    def _shared_metric_bounds(self, seed: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(A, T) of `_metric_bounds` on a generator seeded with `seed`, computed once per geometry, space type, seed,
        sample count and safety and copied out: every plan makes its space anew, and the explicit chart's 300 metric
        matrices (~26 ms) would otherwise delay each plan's start."""
        shared = _METRIC_BOUNDS.setdefault(self.geometry, {})
        key = (type(self), seed, n, self.bound_safety)
        if key not in shared:
            shared[key] = self._metric_bounds(np.random.default_rng(seed), n)
        A, T = shared[key]
        return A.copy(), T.copy()

    def reset(self) -> None:
        """Forget per-run state (sample buffers, counters) so that a run depends only on its seed."""
        self.stats = dict.fromkeys(self.stats, 0)
        self._informed_key, self._informed_pending, self._uniform_pending = None, [], []

    # ---------------------------------------------------------------------------------------------- costs
    def lower_bounds(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """Admissible lower bounds |y - x|_A (N,) of the edge costs from x to each row of Y (N, dim)."""
        D = (Y - x) @ self.L
        return np.sqrt(np.einsum("ij,ij->i", D, D))

    @property
    def typical_factor(self) -> np.ndarray:
        """T (dim, dim) with `typical_distances(x, Y)` = |(y - x) T|^2 per row: for compiled nearest queries."""
        return self._typical

    def typical_distances(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """|y - x|_T (N,) under the typical (mean) metric: a cheap proxy that orders nearest-neighbour candidates."""
        D = (Y - x) @ self._typical
        return np.einsum("ij,ij->i", D, D)

    def costs(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """Exact edge costs: induced midpoint distances (N,) from x to each row of Y (N, dim)."""
        self.stats["cost_evaluations"] += len(Y)
        return self.geometry.distances(x, Y)

    def cost(self, x: np.ndarray, y: np.ndarray) -> float:
        self.stats["cost_evaluations"] += 1
        return self.geometry.distance(x, y)

    # ---------------------------------------------------------------------------------------------- edges
    def edge_valid(self, x: np.ndarray, y: np.ndarray) -> bool:
        """True when the local planner's curve from x to y is valid at every check state (x itself is assumed
        valid). States are checked coarse to fine, so an invalid edge usually fails after a few states."""
        self.stats["edges_checked"] += 1
        return self._bisect(x, y, check=True) is not None

    def edge_states(self, x: np.ndarray, y: np.ndarray) -> np.ndarray | None:
        """Joint states (K, 14) along the local planner's curve from x to y, no joint moving more than `resolution`
        between consecutive states; None when the curve leaves the chart or its projection fails or jumps."""
        states = self._bisect(x, y, check=False)
        return None if states is None else np.array([q for _, q in states])

    def _bisect(self, x: np.ndarray, y: np.ndarray, check: bool, max_depth: int = 14) -> list | None:
        """Bisect the curve level by level until every interval moves no joint more than `resolution`; with
        `check`, every new state must also be valid. Each level's midpoints are computed and checked in one batch
        (`_curve_points`, `states_valid`), coarse to fine, so an invalid edge usually fails at a shallow level.
        Returns sorted (t, q) or None."""
        qa, qb = self.configuration(x), self.configuration(y)
        if qa is None or qb is None or (check and not self.state_valid(qb)):
            return None
        T = np.array([0.0, 1.0])
        Q = np.stack([qa, qb])
        left, right = np.array([0]), np.array([1])  # intervals still to split, as indices into T and Q
        for depth in range(max_depth + 1):
            long = np.max(np.abs(Q[right] - Q[left]), axis=1) > self.resolution
            left, right = left[long], right[long]
            if not len(left):
                break
            if depth == max_depth:
                return None
            tm = 0.5 * (T[left] + T[right])
            Qm, ok = self._curve_points(x, y, tm)
            if not ok.all():
                return None
            self.stats["states_checked"] += len(tm)
            if check and not self.states_valid(Qm):
                return None
            mid = np.arange(len(T), len(T) + len(tm))
            T = np.concatenate([T, tm])
            Q = np.concatenate([Q, Qm])
            left, right = np.concatenate([left, mid]), np.concatenate([mid, right])
        order = np.argsort(T, kind="stable")
        return list(zip(T[order].tolist(), Q[order], strict=True))

    def _kernel_head(self) -> tuple:
        """The representation's arguments of its compiled edge kernel (`kernels.edges`) before the joint box."""
        raise NotImplementedError

    def _edge_kernel_tail(self) -> tuple:
        """The compiled edge kernel's arguments after `check`: the representation's, the joint box and the checker's,
        built once per checker (the bench swaps the checker)."""
        if self._edge_tail is None or self._edge_tail[0] is not self.checker:
            lim = self.robot.limits
            self._edge_tail = (self.checker, (*self._kernel_head(), lim.q_lo, lim.q_hi, *self.checker.classify_args))
        return self._edge_tail[1]

    def _compiled_edge(self, check: bool, status: int, T: np.ndarray, Q: np.ndarray, cls: np.ndarray,
                       n: int) -> list | None:
        """`_bisect`'s answer from a compiled edge (`kernels.edges`: the same states, with the sphere checker's
        classes): coal decides the states the sphere checker left undecided, coarse to fine. With `check` a valid
        edge returns [] (`edge_valid` needs no states)."""
        self.stats["states_checked"] += max(n - 2, 0)
        if check:  # rows 1..n-1 were classified (an invalid edge's too: up to its failing state)
            self.checker.fast_stats["states"] += max(n - 1, 0)
        if status != edge_kernels.COMPUTED:
            return None
        if check:
            for i in np.flatnonzero(cls[1:n] == 0) + 1:
                if not self.checker.exact_free(Q[i]):
                    return None
            return []
        order = np.argsort(T[:n], kind="stable")
        return list(zip(T[order].tolist(), Q[order], strict=True))

    def point_valid(self, x: np.ndarray) -> bool:
        q = self.configuration(x)
        return q is not None and self.state_valid(q)

    def state_valid(self, q: np.ndarray) -> bool:
        """Collision-free and within the joint limits."""
        return self.checker.valid(q)

    def states_valid(self, Q: np.ndarray) -> bool:
        """True when every row of Q (K, 14) is `state_valid`, in one batch that stops at the first invalid state."""
        return self.checker.edge_valid(Q)

    # ---------------------------------------------------------------------------------------------- sampling
    def sample_uniform(self, rng: np.random.Generator) -> np.ndarray | None:
        """A uniform planning point: `uniform_batch` raw draws (`uniform_draws`) admitted in one batch (`admit_batch`),
        the admitted ones handed out last first; None when `uniform_attempts` whole batches are refused."""
        for _ in range(self.uniform_attempts):
            if self._uniform_pending:
                return self._uniform_pending.pop()
            X, ok = self.admit_batch(self.uniform_draws(rng, self.uniform_batch))
            self._uniform_pending = list(X[ok])
        return self._uniform_pending.pop() if self._uniform_pending else None

    def informed_set(self, a: np.ndarray, b: np.ndarray, c: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The informed set {x : |x - a|_A + |b - x|_A <= c} as an ellipsoid {centre + F (r * z) : |z| <= 1}:
        (F (dim, dim), centre (dim,), radii r (dim,)), a prolate hyperspheroid in the whitened coordinates
        y = L^T x. c below the ends' own bound |b - a|_A is raised to it. F depends on a and b only and is kept
        between calls."""
        key = (a.tobytes(), b.tobytes())
        if self._informed_frame is None or self._informed_frame[0] != key:
            ya, yb = self.L.T @ a, self.L.T @ b
            d = float(np.linalg.norm(yb - ya))
            e1 = (yb - ya) / d if d > 0 else np.eye(self.dim)[0]
            U, _, Vt = np.linalg.svd(np.outer(e1, np.eye(self.dim)[0]))
            C = U @ np.diag([1.0] * (self.dim - 1) + [np.linalg.det(U) * np.linalg.det(Vt.T)]) @ Vt  # C e_0 = e1
            Linv_T = np.linalg.inv(self.L.T)
            self._informed_frame = (key, d, Linv_T @ C, Linv_T @ (0.5 * (ya + yb)))
        _, d, frame, centre = self._informed_frame
        c = max(c, d * (1 + 1e-9))
        r = np.full(self.dim, 0.5 * np.sqrt(c * c - d * d))
        r[0] = 0.5 * c
        return frame, centre, r

    def in_informed_set(self, a: np.ndarray, b: np.ndarray, c: float, X: np.ndarray) -> np.ndarray:
        """(N,) bool: which rows of X (N, dim) lie in the informed set, |x - a|_A + |b - x|_A <= c."""
        return self.lower_bounds(a, X) + self.lower_bounds(b, X) <= c

    def informed_points(self, rng: np.random.Generator, a: np.ndarray, b: np.ndarray, c: float,
                        n: int) -> np.ndarray:
        """n points (n, dim) drawn uniformly from the informed set (`informed_set`), before any manifold
        constraint."""
        frame, centre, r = self.informed_set(a, b, c)
        ball = rng.standard_normal((n, self.dim))
        ball *= (rng.uniform(size=n) ** (1.0 / self.dim) / np.linalg.norm(ball, axis=1))[:, None]
        return (ball * r) @ frame.T + centre

    def sample_informed(self, rng: np.random.Generator, a: np.ndarray, b: np.ndarray,
                        c: float) -> np.ndarray | None:
        """A planning point drawn uniformly from the informed set of `informed_points` and admitted (`admit`):
        `informed_batch` points are drawn and admitted in one batch (`admit_batch`) and the admitted ones handed out
        last first. When c shrinks, the pending points whose draw lies outside the new set are dropped (the others
        are uniform in it); when c grows or a or b changes, all are. None when a whole batch is refused."""
        ends = (a.tobytes(), b.tobytes())
        if self._informed_key is None or self._informed_key[0] != ends or c > self._informed_key[1]:
            self._informed_pending = []
        elif c < self._informed_key[1] and self._informed_pending:
            inside = self.in_informed_set(a, b, c, np.array([x for x, _ in self._informed_pending]))
            self._informed_pending = [p for p, keep in zip(self._informed_pending, inside, strict=True) if keep]
        self._informed_key = (ends, c)
        if not self._informed_pending:
            drawn = self.informed_points(rng, a, b, c, self.informed_batch)
            X, ok = self.admit_batch(drawn)
            self._informed_pending = [(drawn[i], X[i]) for i in np.flatnonzero(ok)]
        return self._informed_pending.pop()[1] if self._informed_pending else None

    # ---------------------------------------------------------------------------------------------- hooks
    def _metric_bounds(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def configuration(self, x: np.ndarray) -> np.ndarray | None:
        raise NotImplementedError

    def point_of(self, q: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def uniform_draws(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n raw draws (n, dim), uniform in the representation's box, before `admit_batch`."""
        raise NotImplementedError

    def admit(self, x: np.ndarray) -> np.ndarray | None:
        """Turn a raw sample into a planning point (project it, or check it lies in the chart), or None."""
        raise NotImplementedError

    def admit_batch(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`admit` of each row of X (K, dim) in one batch: the planning points (K, dim) and a (K,) bool mask of the
        rows admitted (the others are undefined)."""
        raise NotImplementedError

    def steer(self, x: np.ndarray, y: np.ndarray, eta: float) -> np.ndarray | None:
        raise NotImplementedError

    def _curve_points(self, x: np.ndarray, y: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The local planner's configurations (K, 14) at parameters t (K,) in (0, 1) between x and y, and a (K,)
        bool mask of the rows that exist (in the chart, or projected)."""
        raise NotImplementedError

    def path_states(self, path: np.ndarray) -> np.ndarray | None:
        """Joint states (K, 14) of a whole path (N, dim) at the edge resolution, or None if an edge is broken."""
        parts = []
        for a, b in itertools.pairwise(path):
            Q = self.edge_states(a, b)
            if Q is None:
                return None
            parts.append(Q if not parts else Q[1:])
        return np.concatenate(parts) if parts else np.array([self.configuration(path[0])])


class ExplicitSpace(PlanningSpace):
    """Planning in the chart's parameters u: samples in the domain box, straight chords in u."""

    # rad, Euclidean norm in u. Measured (2026-12-17, stop at the first solution, then post-processing, Euclidean
    # metric): against 0.5, fewer greedy iterations to a first solution (median 1,729 against 2,156 over the six
    # problems x 10 seeds) and the short homotopy class at least as often (B->T 5 of 6 runs against 3 of 6,
    # B->M 5 of 6 both). The implicit space's 0.3 stays: at 0.5-0.8 its first solutions slow down (p95 4.5x the
    # median at 0.5, median 1.0 s at 0.8) for at most 4 of 12 runs in B->M's short class.
    default_range = 1.2
    default_improve_range = default_range
    # Measured (2026-12-17, B->M and B->T, thresholds 1.2-4x the ends' lower bound): 0-32 % of informed draws lie
    # in the chart, admitted at 0.2-1.6 us each; a batch of 512 still holds a few chart points at 1 %.
    informed_batch = 512
    uniform_batch, uniform_attempts = 256, 64  # ~4.6 % of box draws lie in the chart (bench first-solutions)

    def __init__(self, geometry: InducedGeometry, checker: CollisionChecker, **kw) -> None:
        assert isinstance(geometry.manifold, ExplicitManifold)
        self.manifold: ExplicitManifold = geometry.manifold
        self.dim = 8
        super().__init__(geometry, checker, **kw)

    def _bisect(self, x: np.ndarray, y: np.ndarray, check: bool, max_depth: int = 14) -> list | None:
        """The base class's bisection as one compiled call (`kernels.edges.explicit_edge`), see `_compiled_edge`."""
        if not self.checker.fast:
            return super()._bisect(x, y, check, max_depth)
        return self._compiled_edge(check, *edge_kernels.explicit_edge(
            np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(y, dtype=float), self.resolution, max_depth,
            check, *self._edge_kernel_tail()))

    def _kernel_head(self) -> tuple:
        return self.manifold.kernel_args

    def _metric_bounds(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        if isinstance(self.geometry.metric, Flat):
            return np.eye(8), np.eye(8)
        U = self.manifold.sample(rng, n)
        return metric_bounds(np.stack([self.geometry.metric_matrix(u) for u in U]), self.bound_safety)

    def configuration(self, x: np.ndarray) -> np.ndarray | None:
        return self.manifold.try_phi(x)

    def point_of(self, q: np.ndarray) -> np.ndarray:
        return self.manifold.chart(q)

    def uniform_draws(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.uniform(self.manifold.lower, self.manifold.upper, size=(n, 8))

    def admit(self, x: np.ndarray) -> np.ndarray | None:
        return x if self.manifold.try_phi(x) is not None else None

    def admit_batch(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X = np.asarray(X, dtype=float)
        return X, self.manifold.phi_draws(X)[1]

    def steer(self, x: np.ndarray, y: np.ndarray, eta: float) -> np.ndarray | None:
        """The chord point at distance min(eta, |y - x|) from x, halved up to three times until it lies in the chart."""
        d = y - x
        n = float(np.linalg.norm(d))
        if n <= eta:
            if self.manifold.try_phi(y) is not None:
                return y
            eta = 0.5 * n
        for _ in range(4):
            z = x + d * (eta / n)
            if self.manifold.try_phi(z) is not None:
                return z
            eta *= 0.5
        return None

    def _curve_points(self, x: np.ndarray, y: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.manifold.phi_batch(x + t[:, None] * (y - x))

    def state_valid(self, q: np.ndarray) -> bool:
        """Collision-free; phi already keeps both arms within their joint limits."""
        return self.checker.collision_free(q)


class ImplicitSpace(PlanningSpace):
    """Planning on Q in joint space: joint-box samples projected onto Q, projected chords (CBiRRT style)."""

    default_range = 0.3  # rad, max-abs in q
    # Measured (2026-12-22, B->T, 10 s, eight runs, seeds 0-2, informed draws from the chart, u then drawn from the
    # chart's whole box): the kinetic-energy planner's paths 2.65-3.02 long under its metric at 0.6 against
    # 5.47-6.15 at 0.3, the Euclidean planner's short class in 2 of 3 trials against 1 of 3; at 0.6 without the
    # chart's draws 5.27-6.16. The 10 x 10 s protocol at 080d9a7 (README) measures the two together.
    default_improve_range = 0.6
    # Measured as the explicit space's: 3-100 % of informed draws project onto Q, at 13-68 us each.
    informed_batch = 64
    uniform_batch, uniform_attempts = 64, 1
    # Of the informed draws, when the space has a chart. B->T (10 s, seeds 0-2, improve range 0.6): the same
    # classes with half as with all of them (Euclidean short class 2 of 3; kinetic 2.65-2.96 against 2.65-3.02);
    # the projected half keeps all of Q in reach (the chart covers only its own IK branch).
    chart_informed_fraction = 0.5
    # Measured (2026-12-22, 2 s budgets, seeds 100-103, B->M, B->T, M->B, T->B): with eight runs of 0.25 s the
    # Euclidean planner's post-processed path was in the long class (6.1-6.8) in 16 of 16 plans, with at most one
    # run per second (two runs) in the short one (3.1-5.0) in 9 of 16; its runs need that long to leave the class of
    # their first solution. The explicit planner's runs do not (eight runs of 0.25 s: explicit kinetic-energy B->M
    # 1.56 in 4 of 4, with two runs 1.71 in 3 of 4), so its space sets no minimum. At 10 s both make eight runs.
    min_run_seconds = 1.0

    def __init__(self, geometry: InducedGeometry, checker: CollisionChecker, sample_displacement: float = 3.0,
                 chart: ExplicitManifold | None = None, **kw) -> None:
        self.manifold = geometry.manifold
        self.dim = 14
        self.sample_displacement = sample_displacement
        self.chart = chart
        super().__init__(geometry, checker, **kw)
        self.lo, self.hi = self.robot.limits.q_lo, self.robot.limits.q_hi

    def _bisect(self, x: np.ndarray, y: np.ndarray, check: bool, max_depth: int = 14) -> list | None:
        """The base class's bisection as one compiled call (`kernels.edges.implicit_edge`), see `_compiled_edge`."""
        if not self.checker.fast:
            return super()._bisect(x, y, check, max_depth)
        return self._compiled_edge(check, *edge_kernels.implicit_edge(
            np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(y, dtype=float), self.resolution, max_depth,
            check, *self._edge_kernel_tail()))

    def _kernel_head(self) -> tuple:
        return self.manifold.projection_kernel_args

    def _metric_bounds(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        # The induced length of a curve on Q is its ambient G-length, and a chord is never longer than the curve, so
        # the Euclidean chord bounds the Euclidean induced distance; 0.95 absorbs the midpoint rule's O(h^3) error.
        # For a configuration-dependent G, a constant A <= G(q) sampled over the joint box (times the safety).
        if self.geometry.metric.name == "euclidean":
            return 0.95 * np.eye(14), np.eye(14)
        Q = rng.uniform(self.robot.limits.q_lo, self.robot.limits.q_hi, size=(n, 14))
        return metric_bounds(np.stack([self.geometry.metric.matrix(q) for q in Q]), self.bound_safety)

    def configuration(self, x: np.ndarray) -> np.ndarray | None:
        return x

    def point_of(self, q: np.ndarray) -> np.ndarray:
        return np.asarray(q, dtype=float)

    def informed_points(self, rng: np.random.Generator, a: np.ndarray, b: np.ndarray, c: float,
                        n: int) -> np.ndarray:
        """n informed draws (n', 14), n' <= n: with a `chart`, a `chart_informed_fraction` of them are chart
        configurations in the informed set (`chart_informed_points`), the rest the hyperspheroid's draws to be
        projected (the base class's), in random order. Why: projected draws land where the joint box's volume
        projects, and rarely on the routes near the joint limits the chart reaches (B->M, 10 s, seeds 0-3: the
        short class in 0 of 4 trials with projected draws alone, in 4 of 4 with the chart's)."""
        m = 0 if self.chart is None else round(self.chart_informed_fraction * n)
        X = super().informed_points(rng, a, b, c, n - m)
        if m == 0:
            return X
        X = np.concatenate([X, self.chart_informed_points(rng, a, b, c, m)])
        return X[rng.permutation(len(X))]

    def chart_informed_points(self, rng: np.random.Generator, a: np.ndarray, b: np.ndarray, c: float,
                              n: int, rounds: int = 8) -> np.ndarray:
        """Up to n configurations (n', 14) phi(u) of the chart inside the informed set: u uniform in the
        intersection of the chart's box with the set's shadow on u (`chart_informed_shadow`), kept when phi(u)
        exists and lies in the set (so uniform in u over the set's preimage). u is drawn in the smaller of the
        shadow and the box narrowed to the shadow's extent, and the draws outside the other one are dropped:
        `CHART_DRAWS` u at a time for at most `rounds` rounds. (Under the kinetic-energy metric the admissible
        bound is loose and the shadow ~1e9 times the box, under the Euclidean one often far smaller.)"""
        centre, factor = self.chart_informed_shadow(a, b, c)
        half = np.linalg.norm(factor, axis=1)  # the shadow's half-widths along u's coordinates
        lo, hi = np.maximum(self.chart.lower, centre - half), np.minimum(self.chart.upper, centre + half)
        if np.any(lo >= hi):
            return np.empty((0, 14))
        from_box = np.prod(hi - lo) <= _BALL8_VOLUME * abs(np.linalg.det(factor))
        found: list[np.ndarray] = []
        count = 0
        for _ in range(rounds):
            if from_box:
                U = rng.uniform(lo, hi, size=(CHART_DRAWS, 8))
                U = U[np.linalg.norm(np.linalg.solve(factor, (U - centre).T), axis=0) <= 1.0]
            else:  # uniform in the shadow; phi refuses the draws outside the chart's box
                w = rng.standard_normal((CHART_DRAWS, 8))
                w *= (rng.uniform(size=CHART_DRAWS) ** (1.0 / 8) / np.linalg.norm(w, axis=1))[:, None]
                U = centre + w @ factor.T
            Q, ok = self.chart.phi_draws(U)
            Q = Q[ok]
            Q = Q[self.in_informed_set(a, b, c, Q)][: n - count]
            found.append(Q)
            count += len(Q)
            if count >= n:
                break
        return np.concatenate(found)

    def chart_informed_shadow(self, a: np.ndarray, b: np.ndarray, c: float) -> tuple[np.ndarray, np.ndarray]:
        """The informed ellipsoid's shadow on u = q[PARAMETER_JOINTS], an ellipsoid {centre + factor w : |w| <= 1}
        of R^8: (centre (8,) rad, factor (8, 8)), its shape matrix factor factor^T = (F R^2 F^T) restricted to u's
        joints (`informed_set`). Every configuration of the informed set has its u inside it."""
        frame, centre, r = self.informed_set(a, b, c)
        rows = (frame * r)[PARAMETER_JOINTS]
        return centre[PARAMETER_JOINTS], np.linalg.cholesky(rows @ rows.T)

    def admit(self, x: np.ndarray) -> np.ndarray | None:
        Q, ok = self.admit_batch(np.asarray(x, dtype=float)[None])
        return Q[0] if ok[0] else None

    def admit_batch(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        saved = self.manifold.max_displacement
        self.manifold.max_displacement = self.sample_displacement
        try:
            Q, converged, _ = self.manifold.project_batch(X, max_iterations=50)
        finally:
            self.manifold.max_displacement = saved
        return Q, converged & self.robot.within_limits_batch(Q)

    def uniform_draws(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.uniform(self.lo, self.hi, size=(n, 14))

    def steer(self, x: np.ndarray, y: np.ndarray, eta: float) -> np.ndarray | None:
        d = y - x
        n = float(np.max(np.abs(d)))
        if n <= eta:
            return y
        res = self.manifold.project(x + d * (eta / n))
        return res.q if res.converged and res.residual <= CONSTRAINT_TOLERANCE else None

    def _curve_points(self, x: np.ndarray, y: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Q, converged, residual = self.manifold.project_batch((1.0 - t)[:, None] * x + t[:, None] * y)
        return Q, converged & (residual <= CONSTRAINT_TOLERANCE)


def make_space(geometry: InducedGeometry, checker: CollisionChecker, chart: ExplicitManifold | None = None,
               **kw) -> PlanningSpace:
    """The planning space of a geometry's representation. `chart`: the scene's explicit chart, from which the
    implicit space draws part of its informed samples (`ImplicitSpace.informed_points`); the explicit space plans
    on its own."""
    if geometry.explicit:
        return ExplicitSpace(geometry, checker, **kw)
    return ImplicitSpace(geometry, checker, chart=chart, **kw)
