"""InducedGeometry(manifold, metric): the metric that Q inherits, its midpoint distance, lengths and energies.

Points are chart parameters u (8,) for the explicit manifold and configurations q (14,) for the implicit one.
- Explicit: g(u) = Dphi^T G(phi(u)) Dphi (the pullback), or I_8 for the flat metric; c(u, u') = |u' - u|_g(mid).
- Implicit: G_Q(q) = B^T G(q) B in an orthonormal basis B of ker H; the midpoint distance of paper eq. 12,
  q_mid = R_x(R_x^-1(y) / 2), c = |R_mid^-1(y) - R_mid^-1(x)|_G(q_mid).
Theorem 1 makes both give the same length for the same physical path.
"""

from __future__ import annotations

import numpy as np

from workbench.errors import WorkbenchError
from workbench.geometry.explicit import ExplicitManifold
from workbench.geometry.implicit import ImplicitManifold
from workbench.geometry.metrics import Euclidean, Flat, KineticEnergy
from workbench.kernels import midpoint as _midpoint
from workbench.kernels.dynamics import NO_BODIES


class InducedGeometry:
    """The induced Riemannian geometry of one manifold representation under one metric."""

    def __init__(self, manifold: ExplicitManifold | ImplicitManifold, metric,
                 inverse_retraction_tolerance: float = 1e-8) -> None:
        if isinstance(metric, Flat) and not isinstance(manifold, ExplicitManifold):
            raise WorkbenchError("the flat metric lives in the explicit chart's parameters: use --repr explicit")
        self.manifold = manifold
        self.metric = metric
        self.explicit = isinstance(manifold, ExplicitManifold)
        self.flat = isinstance(metric, Flat)
        self.robot = manifold.robot
        # max-abs error (rad) of the implicit inverse retractions inside a midpoint distance: far below the midpoint
        # rule's own O(h^3) error, and each factor of 10 saves ~2 projections per retraction at planner edge lengths
        self.inverse_retraction_tolerance = inverse_retraction_tolerance
        # the compiled explicit distance knows G = I and G = M(q) only; any other AmbientMetric takes the numpy path
        self._chart_metric_args: tuple | None = None
        if self.explicit and isinstance(metric, (Euclidean, KineticEnergy)):
            kinetic = isinstance(metric, KineticEnergy)
            bodies = metric.robot.inertia_arrays if kinetic else NO_BODIES
            self._chart_metric_args = (*manifold.dphi_kernel_args, kinetic, *bodies)

    @property
    def cost_kernel_args(self) -> tuple | None:
        """The midpoint distance's arguments for compiled callers (`kernels.improve`): (flat, the chart distance's
        after the pair (`kernels.midpoint.chart_distance_pair`), the implicit distance's after the pair
        (`kernels.projection.midpoint_distance_pair`)), the representation not planned on given placeholders of the
        same types (one compiled specialization for both); None for a metric the kernels do not know."""
        kinetic = isinstance(self.metric, KineticEnergy)
        if not (self.flat or kinetic or isinstance(self.metric, Euclidean)):
            return None
        bodies = self.metric.robot.inertia_arrays if kinetic else NO_BODIES
        if self.explicit:
            kin = self.manifold.dphi_kernel_args
            chart = (*self.manifold.kernel_args, *kin, kinetic, *bodies)
            implicit = (*kin[:3], np.eye(4), np.zeros(5), 0.0, 0, False, *NO_BODIES)
        else:
            implicit = (*self.manifold.midpoint_kernel_args(self.inverse_retraction_tolerance), kinetic, *bodies)
            chart = (np.zeros((3, 4, 4)), np.zeros((6, 8)), 1, 1, 0.0, *implicit[:3], np.eye(6), False, *NO_BODIES)
        return self.flat, chart, implicit

    @property
    def name(self) -> str:
        return f"{self.manifold.representation}-{self.metric.name}"

    # ------------------------------------------------------------------------------------------ points
    def configuration(self, x: np.ndarray) -> np.ndarray:
        """Joint configuration q (14,) of a point x (u for explicit, q for implicit)."""
        return self.manifold.configuration(x)

    def configurations(self, X: np.ndarray) -> np.ndarray:
        """Joint configurations (N, 14) of points X (N, dim); WorkbenchError when one is outside the chart."""
        return self.manifold.configurations(X)

    # ------------------------------------------------------------------------------------------ metric
    def metric_matrix(self, x: np.ndarray) -> np.ndarray:
        """The induced metric at x: g(u) (8x8) explicit, G_Q(q) = B^T G B (8x8) implicit."""
        if self.explicit:
            if self.flat:
                return np.eye(8)
            q, D = self.manifold.phi_dphi(x)
            return D.T @ self.metric.matrix(q) @ D
        B = self.manifold.tangent_basis(x)
        return B.T @ self.metric.matrix(x) @ B

    def tangent_frame(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q (14,), T (14x8)): the configuration at x and the basis in which `metric_matrix` is written
        (Dphi for explicit, B for implicit)."""
        if self.explicit:
            return self.manifold.phi_dphi(x)
        return x, self.manifold.tangent_basis(x)

    # ------------------------------------------------------------------------------------------ distance
    def distance(self, x: np.ndarray, y: np.ndarray) -> float:
        """Midpoint distance c(x, y) (paper eq. 12); inf when the retraction or chart fails on the way. One row of the
        compiled `pair_distances` (`chart_distance_reference` and `distance_reference` compute the same in numpy)."""
        if self.explicit and self.flat:
            d = y - x
            return float(np.sqrt(d @ d))
        return float(self.pair_distances(np.asarray(x, dtype=float)[None], np.asarray(y, dtype=float)[None])[0])

    def _chart_distances(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """Explicit midpoint distances (N,) of paired rows of X, Y (N, 8) under the ambient metric, in one compiled
        call (`workbench.kernels.midpoint`): |Dphi(m) d|_G(phi(m)); where the follower's J6 is exactly singular at
        phi(m), Dphi from LAPACK (`dphi_at`) instead. A metric the kernel does not know: `phi_batch`, `dphi_batch`
        and the metric's `matrix_batch`."""
        if self._chart_metric_args is None:
            return self._chart_distances_numpy(X, Y)
        out, singular = _midpoint.chart_distances_batch(
            np.ascontiguousarray(X, dtype=np.float64).reshape(-1, 8),
            np.ascontiguousarray(Y, dtype=np.float64).reshape(-1, 8), *self.manifold.kernel_args,
            *self._chart_metric_args)
        if not singular:
            return out
        for k in np.flatnonzero(np.isnan(out)):
            q = self.manifold.phi(0.5 * (X[k] + Y[k]))
            Dd = self.manifold.dphi_at(q) @ (Y[k] - X[k])
            out[k] = np.sqrt(Dd @ self.metric.matrix(q) @ Dd)
        return out

    def chart_curve_costs(self, X: np.ndarray, Y: np.ndarray, step: float, budgets: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int] | None:
        """The sub-step midpoint distances of the chart's chords X[k] -> Y[k] (K, 8) rad, each cut into equal steps
        of at most `step` rad in every parameter, in one compiled call (`kernels.midpoint.chart_curve_costs`: its
        costs (sum m_k,) edge after edge, m (K,), status (K,) and the number of costs computed), with the steps
        whose midpoint is exactly singular measured by `pair_distances`. A curve stops at its first inner point
        outside the chart, or once its running cost is certainly above budgets[k] (K,). None when the compiled
        chart distance does not know the metric (flat, another AmbientMetric) or the geometry is implicit."""
        if self._chart_metric_args is None:
            return None
        X = np.ascontiguousarray(X, dtype=np.float64).reshape(-1, 8)
        Y = np.ascontiguousarray(Y, dtype=np.float64).reshape(-1, 8)
        costs, m, status, computed, singular = _midpoint.chart_curve_costs(
            X, Y, float(step), np.ascontiguousarray(budgets, dtype=np.float64), *self.manifold.kernel_args,
            *self._chart_metric_args)
        if singular:
            for s in np.flatnonzero(np.isnan(costs)):  # a step's cost is NaN only where it was computed
                a, b = curve_step(X, Y, m, int(s))
                costs[s] = self.pair_distances(a[None], b[None])[0]
        return costs, m, status, computed

    def _chart_distances_numpy(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """`_chart_distances` for any AmbientMetric, on the batched chart and the metric's `matrix_batch`."""
        Q, ok = self.manifold.phi_batch(0.5 * (X + Y))
        out = np.full(len(ok), np.inf)
        if not ok.any():
            return out
        Dd = np.einsum("kij,kj->ki", self.manifold.dphi_batch(Q[ok]), Y[ok] - X[ok])
        for j in np.flatnonzero(np.isnan(Dd).any(axis=1)):  # J6 exactly singular: LAPACK's Dphi
            Dd[j] = self.manifold.dphi_at(Q[ok][j]) @ (Y[ok][j] - X[ok][j])
        out[ok] = np.sqrt(np.einsum("ki,kij,kj->k", Dd, self.metric.matrix_batch(Q[ok]), Dd))
        return out

    def chart_distance_reference(self, x: np.ndarray, y: np.ndarray) -> float:
        """The explicit midpoint distance of one pair in numpy (`try_phi`, `dphi_at`, the metric's matrix): the
        reference of the compiled one."""
        d = y - x
        if self.flat:
            return float(np.sqrt(d @ d))
        q = self.manifold.try_phi(0.5 * (x + y))
        if q is None:
            return np.inf
        Dd = self.manifold.dphi_at(q) @ d
        return float(np.sqrt(Dd @ self.metric.matrix(q) @ Dd))

    def distance_reference(self, x: np.ndarray, y: np.ndarray) -> float:
        """The implicit midpoint distance (paper eq. 12) of one pair on the manifold's numpy retractions
        (`inverse_retract`, `retract`, `tangent_basis`): the reference the compiled one is tested against."""
        if self.explicit:
            raise WorkbenchError("distance_reference is the implicit representation's; use distance")
        man = self.manifold
        tol = self.inverse_retraction_tolerance
        vx = man.inverse_retract(x, y, tolerance=tol)
        if vx is None:
            return np.inf
        res = man.retract(x, 0.5 * vx)
        if not res.converged:
            return np.inf
        mid = res.q
        Bm = man.tangent_basis(mid)
        a = man.inverse_retract(mid, y, tolerance=tol, basis=Bm)
        b = man.inverse_retract(mid, x, tolerance=tol, basis=Bm)
        if a is None or b is None:
            return np.inf
        d = a - b
        return float(np.sqrt(d @ self.metric.matrix(mid) @ d))

    def distances(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """Midpoint distances (N,) from x to each row of Y (N, dim)."""
        Y = np.asarray(Y, dtype=float)
        return self.pair_distances(np.broadcast_to(np.asarray(x, dtype=float), Y.shape), Y)

    def pair_distances(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """Midpoint distances c(x_i, y_i) (N,) of paired rows of X and Y (N, dim), in compiled batches: the metric
        at phi of the chord midpoint along Dphi d (explicit), or at the retraction midpoint between the inverse
        retractions (implicit); inf where the chart or a retraction fails. Equal to `distance` (explicit) and
        `distance_reference` (implicit) row by row."""
        X, Y = np.asarray(X, dtype=float), np.asarray(Y, dtype=float)
        if self.explicit:
            D = Y - X
            if self.flat:
                return np.sqrt(np.einsum("ij,ij->i", D, D))
            return self._chart_distances(X, Y)
        metric = None if isinstance(self.metric, Euclidean) else self.metric
        return self.manifold.midpoint_distance_batch(X, Y, metric, tolerance=self.inverse_retraction_tolerance)

    def length(self, path: np.ndarray) -> float:
        """Induced length of a discretized path (N, dim): the sum of midpoint distances of its steps."""
        return float(np.sum(self.step_lengths(path)))

    def step_lengths(self, path: np.ndarray) -> np.ndarray:
        """Midpoint distances (N-1,) of a path's steps, each measured from its first point, or from its second where
        that fails: the implicit distance is not symmetric (its first inverse retraction starts at one end and can
        fail on a long step one way only), and a planner's goal tree measured its edges towards the start. inf
        where both directions fail."""
        path = np.asarray(path, dtype=float)
        c = self.pair_distances(path[:-1], path[1:])
        failed = ~np.isfinite(c)
        if failed.any():
            c[failed] = self.pair_distances(path[1:][failed], path[:-1][failed])
        return c

    def energy(self, path: np.ndarray) -> float:
        """Discrete energy E = (1/2) sum_i c_i^2 / dt with dt = 1/(N-1): the path traversed in unit time."""
        c = self.step_lengths(path)
        return float(0.5 * len(c) * np.sum(c**2))

    # ------------------------------------------------------------------------------------------ paths
    def interpolate(self, x: np.ndarray, y: np.ndarray, t: float) -> np.ndarray:
        """The local planner's point at t in [0, 1]: the chord in u (explicit) or the projected chord (implicit)."""
        p, ok = self.manifold.curve_points(x, y, np.array([t]))
        if not ok[0]:
            raise WorkbenchError("the projected chord left the manifold's projection basin")
        return p[0]

    def reparameterize(self, path: np.ndarray, n: int) -> np.ndarray:
        """Resample a path (N, dim) at n points uniformly spaced in induced arclength (along its local chords)."""
        path = np.asarray(path, dtype=float)
        c = self.step_lengths(path)
        if not np.all(np.isfinite(c)):
            raise WorkbenchError("a step of the path has no finite induced length")
        s = np.concatenate([[0.0], np.cumsum(c)])
        if s[-1] <= 0:
            return np.repeat(path[:1], n, axis=0)
        targets = np.linspace(0.0, s[-1], n)
        idx = np.clip(np.searchsorted(s, targets, side="right") - 1, 0, len(c) - 1)
        out = np.empty((n, path.shape[1]))
        for k, (i, st) in enumerate(zip(idx, targets, strict=True)):
            t = 0.0 if c[i] == 0 else (st - s[i]) / c[i]
            out[k] = self.interpolate(path[i], path[i + 1], min(max(t, 0.0), 1.0))
        out[0], out[-1] = path[0], path[-1]
        return out

    # ------------------------------------------------------------------------------------------ overlays
    def book_velocity_ellipsoid(self, x: np.ndarray) -> np.ndarray:
        """E (3x3, m^2 per unit induced length squared): the book centre's world velocities reachable by unit-speed
        motions under the induced metric, {J v : |v|_G <= 1, v in T_qQ} = {p : p^T E^-1 p <= 1}, E = J_Q G_Q^-1 J_Q^T
        with J_Q = J T the book's translation Jacobian in the metric's tangent basis T."""
        q, T = self.tangent_frame(x)
        JQ = self.robot.book_translation_jacobian(q) @ T
        g = np.eye(8) if self.flat else T.T @ self.metric.matrix(q) @ T
        return JQ @ np.linalg.solve(g, JQ.T)


def curve_step(X: np.ndarray, Y: np.ndarray, m: np.ndarray, s: int) -> tuple[np.ndarray, np.ndarray]:
    """The ends (dim,), (dim,) of step s of `InducedGeometry.chart_curve_costs`' concatenated steps (the chords
    X[k] -> Y[k] (K, dim) cut into m (K,) steps), with the kernel's arithmetic."""
    k = int(np.searchsorted(np.cumsum(m), s, side="right"))
    i, n = s - int(np.sum(m[:k])), int(m[k])
    a = X[k] if i == 0 else X[k] + (Y[k] - X[k]) * (i / n)
    b = Y[k] if i + 1 == n else X[k] + (Y[k] - X[k]) * ((i + 1) / n)
    return a, b
