"""The objective that post-processing's L-BFGS minimizes: a path's discrete induced energy plus clearance and
joint-limit penalties, as a function of offsets of its interior vertices from an anchor path, with its analytic
gradient; and the whitening that makes its Hessian close to the identity.

Variables: offsets z_i (8,) of the n interior vertices from the anchor's vertices a_i: u_i = a_i + z_i (explicit) or
q_i = R_{a_i}(B_i z_i) with B_i an orthonormal basis of T_{a_i}Q (implicit, so every iterate lies on Q).

Energy: sum_k dx_k^T G_k dx_k / E_0 over the lifted steps dx_k = q_{k+1} - q_k (flat: du_k, G = I), G_k the ambient
metric at the anchor's step midpoints (frozen while one L-BFGS run lasts), E_0 the anchor's value. For short steps
the lifted chord's G-length equals the local curve's induced length to second order, and a path of least discrete
energy is one of least discrete length, at constant speed.

Penalties, PENALTY * gap^2 each: every clearance row (`workbench.clearance`: witness and box-corner rows) of a vertex
closer than its pair's margin plus BUFFER, gap = (margin + BUFFER - d) / BUFFER; every joint closer than JOINT_BUFFER
to a limit, gap = (limit distance deficit) / JOINT_BUFFER. They keep L-BFGS off the walls of validity (collision,
the follower's limits that bound the chart), which a line search cannot see coming.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_triangular

from workbench.clearance import CLOSEST_ITERATIONS, ClearanceModel
from workbench.collision import CollisionChecker
from workbench.kernels.greedy import exact_checker
from workbench.kernels.objective import INVALID, OK, explicit_objective, implicit_objective
from workbench.planning.space import CONSTRAINT_TOLERANCE, PlanningSpace
from workbench.spheres import MARGIN_TOLERANCE

BUFFER = 0.01  # m: a collision pair closer than its margin plus this pays the clearance penalty
JOINT_BUFFER = 0.05  # rad: a joint closer than this to a limit pays the joint-limit penalty
PENALTY = 0.01  # weight of one row at gap 1 (touching its margin), against the anchor's normalized energy of 1


class PathObjective:
    """Energy + penalties of the interior vertices of `anchor` (N, dim) moved by offsets z (n, 8), n = N - 2."""

    def __init__(self, space: PlanningSpace, anchor: np.ndarray, clearance: ClearanceModel) -> None:
        self.space = space
        self.anchor = np.asarray(anchor, dtype=float)
        self.clearance = clearance
        geo = space.geometry
        self.explicit, self.flat = geo.explicit, geo.metric.name == "flat"
        self.n = len(anchor) - 2
        self.shape = (self.n, 8)
        self.size = self.n * 8
        self.lo, self.hi = space.robot.limits.q_lo, space.robot.limits.q_hi
        self.margins = np.array([r.security_margin for r in space.checker.geom_data.collisionRequests])
        configurations = np.array([space.configuration(x) for x in self.anchor])
        self.bases = None if self.explicit else np.array([space.manifold.tangent_basis(q) for q in self.anchor[1:-1]])
        self.lifted = self.anchor if self.flat else configurations
        mids = 0.5 * (self.lifted[1:] + self.lifted[:-1])
        self.G = None if self.flat or geo.metric.name == "euclidean" else geo.metric.matrix_batch(mids)
        D = np.diff(self.lifted, axis=0)
        self.energy0 = float(np.einsum("ki,ki->", D, D if self.G is None else np.einsum("kij,kj->ki", self.G, D)))
        self._compiled = self._compiled_args()

    def _compiled_args(self) -> tuple | None:
        """(kernel, its arguments after z): the compiled objective of the representation
        (`kernels.objective.explicit_objective` or `implicit_objective`), or None without the sphere checker."""
        space, penalty = self.space, self.clearance.penalty_kernel_args
        if not space.checker.fast or penalty is None:
            return None
        manifold = space.manifold
        G = np.zeros((0, 14, 14)) if self.G is None else np.ascontiguousarray(self.G)
        shared = (G, self.energy0, self.lo, self.hi, JOINT_BUFFER, PENALTY, MARGIN_TOLERANCE, True,
                  (*penalty, np.ascontiguousarray(self.margins), BUFFER, CLOSEST_ITERATIONS))
        anchor = np.ascontiguousarray(self.anchor)
        if self.explicit:
            return explicit_objective, (anchor, np.ascontiguousarray(self.lifted[0]),
                                        np.ascontiguousarray(self.lifted[-1]), self.flat, tuple(manifold.kernel_args),
                                        tuple(manifold.dphi_kernel_args), *shared)
        return implicit_objective, (anchor, np.ascontiguousarray(self.bases), tuple(manifold.constraint_kernel_args),
                                    manifold.projection_kernel_args[2], CONSTRAINT_TOLERANCE, *shared)

    @staticmethod
    def check_distance(checker: CollisionChecker) -> float:
        """The clearance model's check distance for a planning space's checker: its largest pair margin plus BUFFER
        (m)."""
        return max(r.security_margin for r in checker.geom_data.collisionRequests) + BUFFER

    def gauss_newton_hessian(self) -> np.ndarray:
        """The energy's Gauss-Newton Hessian (n*8, n*8) at the anchor (z = 0): block tridiagonal with diagonal
        blocks 2 J_i^T (G_i + G_{i+1}) J_i and off-diagonal blocks -2 J_i^T G_{i+1} J_{i+1} (over E_0), J_i the
        lifted vertex's Jacobian in z (Dphi, B_i or I for flat) and G_k the metric of step k (P_k -> P_{k+1})."""
        n = self.n
        if self.flat:
            J = np.broadcast_to(np.eye(8), (n, 8, 8))
        elif self.explicit:
            J = self.space.manifold.dphi_batch(self.lifted[1:-1])
        else:
            J = self.bases
        G = np.broadcast_to(np.eye(J.shape[1]), (n + 1, J.shape[1], J.shape[1])) if self.G is None else self.G
        H = np.zeros((n * 8, n * 8))
        for i in range(n):
            H[8 * i:8 * i + 8, 8 * i:8 * i + 8] = J[i].T @ (G[i] + G[i + 1]) @ J[i]
            if i + 1 < n:
                off = -J[i].T @ G[i + 1] @ J[i + 1]
                H[8 * i:8 * i + 8, 8 * i + 8:8 * i + 16] = off
                H[8 * i + 8:8 * i + 16, 8 * i:8 * i + 8] = off.T
        return (2.0 / self.energy0) * H

    def vertices(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(planning points X (n, dim), configurations Q (n, 14), Jacobians dQ/dz (n, 14, 8)) of the interior moved
        by z (n, 8), or None when a vertex leaves the chart or its projection fails. Implicit: dq/dz = P(q) B_i with
        P(q) = B(q) B(q)^T the tangent projector at the retracted point (the retraction's differential)."""
        space = self.space
        Z = np.reshape(z, self.shape)
        if self.explicit:
            X = self.anchor[1:-1] + Z
            Q, ok = space.manifold.phi_batch(X)
            if not ok.all():
                return None
            return X, Q, space.manifold.dphi_batch(Q)
        retracted = self.anchor[1:-1] + np.einsum("nij,nj->ni", self.bases, Z)
        Q, converged, residual = space.manifold.project_batch(retracted)
        if not (converged & (residual <= CONSTRAINT_TOLERANCE)).all():
            return None
        _, H = space.manifold.constraint_batch(Q, jacobian=True)
        # the tangent projector P = I - H^T (H H^T)^-1 H at each retracted point, applied to the anchor's basis
        HB = np.einsum("nij,njk->nik", H, self.bases)
        correction = np.einsum("nji,njk->nik", H, np.linalg.solve(np.einsum("nij,nkj->nik", H, H), HB))
        return Q, Q, self.bases - correction

    def path(self, z: np.ndarray) -> np.ndarray | None:
        """The whole path (N, dim) for offsets z, or None (see `vertices`)."""
        got = self.vertices(z)
        return None if got is None else np.concatenate([self.anchor[:1], got[0], self.anchor[-1:]])

    def value_and_gradient(self, z: np.ndarray) -> tuple[float, np.ndarray] | None:
        """(f, df/dz (n, 8)) at offsets z (n, 8), or None when a vertex is invalid (out of the chart, projection
        failed, in collision or out of limits). With the sphere checker: one compiled call (`kernels.objective`, the
        same terms), unless a gated pair touches or overlaps, where GJK gives no witness and the numpy code below
        asks coal."""
        if self._compiled is not None and "_clearance_penalty" not in vars(self):
            kernel, args = self._compiled
            with exact_checker(self.space.checker.exact_free):
                status, f, grad = kernel(np.ascontiguousarray(np.reshape(z, self.shape), dtype=float), *args)
            if status == OK:
                return f, grad
            if status == INVALID:
                return None
        got = self.vertices(z)
        if got is None:
            return None
        X, Q, JQ = got
        if not self.space.states_valid(Q):
            return None
        inner, J = (X, np.broadcast_to(np.eye(8), (self.n, 8, 8))) if self.flat else (Q, JQ)
        P = np.concatenate([self.lifted[:1], inner, self.lifted[-1:]])
        D = np.diff(P, axis=0)
        GD = D if self.G is None else np.einsum("kij,kj->ki", self.G, D)
        f = float(np.einsum("ki,ki->", D, GD)) / self.energy0
        grad = np.einsum("nij,ni->nj", J, (2.0 / self.energy0) * (GD[:-1] - GD[1:]))
        below = np.maximum((self.lo + JOINT_BUFFER - Q) / JOINT_BUFFER, 0.0)  # (n, 14)
        above = np.maximum((Q - self.hi + JOINT_BUFFER) / JOINT_BUFFER, 0.0)
        f += PENALTY * float(np.sum(below * below) + np.sum(above * above))
        grad += np.einsum("nij,ni->nj", JQ, (2.0 * PENALTY / JOINT_BUFFER) * (above - below))
        # the local curves' midpoints m_k (k = 0..n), with dm_k / d(either end) = Dphi(m_k) / 2 or I / 2
        ends = np.concatenate([self.anchor[:1], X, self.anchor[-1:]])
        M = self._midpoint_configurations(ends)
        if M is None:
            return None
        # clearance penalties of the vertices and the midpoints, in one batch (`ClearanceModel.penalty_batch`)
        f_c, G_c = self._clearance_penalties(np.concatenate([Q, M]))
        if f_c:
            f += f_c
            GQ, GM = G_c[:self.n], G_c[self.n:]
            near = np.flatnonzero(GQ.any(axis=1))
            if len(near):
                grad[near] += np.einsum("nij,ni->nj", JQ[near], GQ[near])
            near_m = np.flatnonzero(GM.any(axis=1))
            if len(near_m):
                # d penalty / d(either end's planning point) (explicit: u; implicit: q) of each near midpoint
                G_end = np.zeros((self.n + 1, JQ.shape[2] if self.explicit else 14))
                if self.explicit:
                    G_end[near_m] = 0.5 * np.einsum("kij,ki->kj", self.space.manifold.dphi_batch(M[near_m]),
                                                    GM[near_m])
                else:
                    G_end[near_m] = 0.5 * GM[near_m]
                both = G_end[:-1] + G_end[1:]  # interior vertex j is the end of midpoints j - 1 and j (k = j, j+1)
                grad += both if self.explicit else np.einsum("nij,ni->nj", JQ, both)
        return f, grad

    def _midpoint_configurations(self, ends: np.ndarray) -> np.ndarray | None:
        """The configurations M (n+1, 14) at the midpoints of the local curves between consecutive planning points
        `ends` (n+2, dim): phi of the chord midpoints (explicit), or the joint chords' midpoints themselves
        (implicit: within O(step^2) of the projected chord, ~1e-3 rad, and the edge check that follows is exact).
        None when a chord midpoint leaves the chart."""
        mids = 0.5 * (ends[1:] + ends[:-1])
        if not self.explicit:
            return mids
        M, ok = self.space.manifold.phi_batch(mids)
        return M if ok.all() else None

    def _clearance_penalties(self, S: np.ndarray) -> tuple[float, np.ndarray]:
        """(PENALTY * sum gap^2 over every witness row of the configurations S (K, 14) closer than its pair's margin
        plus BUFFER, the gradient (K, 14) of each state's share in its q), in one batch
        (`ClearanceModel.penalty_batch`): the sum over the states of `_clearance_penalty` (which, substituted on the
        instance, e.g. to switch clearance off, is used instead)."""
        if "_clearance_penalty" in vars(self):
            G = np.zeros((len(S), 14))
            f = 0.0
            for i in np.flatnonzero(self.clearance.maybe_near(S)):
                f_i, G[i] = self._clearance_penalty(S[i])
                f += f_i
            return f, G
        total, G = self.clearance.penalty_batch(S, self.margins, BUFFER)
        return PENALTY * total, PENALTY * G

    def _clearance_penalty(self, q: np.ndarray) -> tuple[float, np.ndarray]:
        """(PENALTY * sum gap^2, its gradient (14,) in q) over the witness rows of q closer than margin + BUFFER."""
        rows = self.clearance.query(q, support=False, gate=False)  # the callers gated q in a batch
        if not len(rows.value):
            return 0.0, np.zeros(14)
        gap = (self.margins[rows.pairs] + BUFFER - rows.value) / BUFFER
        act = gap > 0
        if not act.any():
            return 0.0, np.zeros(14)
        gap = gap[act]
        return PENALTY * float(gap @ gap), (-2.0 * PENALTY / BUFFER) * gap @ rows.gradient[act]


class Whitening:
    """Whitened variables w = L^T z for offsets z (n * 8,), with H = L L^T the energy's Gauss-Newton Hessian at the
    anchor (`PathObjective.gauss_newton_hessian`). Near the anchor the energy's Hessian in w is close to the
    identity whatever the metric's conditioning along the path (kinetic-energy: eigenvalue ratios of 10^3), so
    L-BFGS converges in tens of iterations rather than hundreds (the idea of CHOMP's covariant gradient, with the
    path's own metric in place of a constant one)."""

    def __init__(self, hessian: np.ndarray) -> None:
        L = np.linalg.cholesky(hessian)
        self.L_inv = solve_triangular(L, np.eye(len(L)), lower=True)  # explicit inverse: one product per call

    def offsets(self, w: np.ndarray) -> np.ndarray:
        """z = L^-T w, as (n, 8)."""
        return (self.L_inv.T @ w).reshape(-1, 8)

    def gradient(self, grad: np.ndarray) -> np.ndarray:
        """dF/dw = L^-1 dF/dz (n * 8,) for a gradient dF/dz (n, 8)."""
        return self.L_inv @ grad.ravel()
