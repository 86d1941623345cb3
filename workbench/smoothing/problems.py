"""The two problems the SCP loop optimizes over: what a representation contributes to one linearization.

A problem turns control points P (n, d) of the clamped cubic B-spline and the basis rows of the sample parameters into
an `Evaluation`: the Gauss-Newton residuals of the paper's lifted energy with their Jacobians, and the inequality rows
(clearance, joint limits, the chart's singularity margin or the grasp band). It also says which spline samples can be
linearized, which returned states are invalid (the dense check) and what the returned path is.

- `ExplicitProblem`: P in the chart's parameters u (d = 8), x_i = phi(P_i); states and Dphi from the compiled chart.
- `ImplicitProblem`: P in joint space q (d = 14), samples projected onto the grasp manifold.

Geometry is asked once per array of points (the compiled `phi_batch`, `dphi_batch`, `project_batch`,
`constraint_batch`, and `valid_batch` for the dense check); only the clearance rows (coal's witness points) and the
kinetic metric's derivative (pinocchio's Coriolis matrix) are per point. `lifted_energy` evaluates the objective
directly from phi and the metric, independent of the residuals.
Units: radians (joints, chart parameters), metres (distances). Frames: world for every clearance row.
"""

from __future__ import annotations

import itertools

import numpy as np
import pinocchio as pin

from workbench.clearance import ClearanceModel
from workbench.errors import ChartError
from workbench.geometry.explicit import A4, BETA, D3
from workbench.smoothing.evaluation import Evaluation, Rows
from workbench.smoothing.settings import SCPSettings
from workbench.workspace import Workspace

CtrlTerms = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]


def singularity_and_gradient(q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The follower's singularity measure sigma(q) = |sin q2 sin(q4 - beta) w(q4, q5)| (m) of arm configurations
    q_arm (M, 7), and its gradient (M, 7) in m/rad (analytic; zero for joints 1, 3, 6, 7)."""
    q2, q4, q5 = q_arm[:, 1], q_arm[:, 3], q_arm[:, 4]
    s2, c2 = np.sin(q2), np.cos(q2)
    sb, cb = np.sin(q4 - BETA), np.cos(q4 - BETA)
    g = A4 * (1.0 - np.cos(q4)) - D3 * np.sin(q4)
    w = np.cos(q5) * g
    f = s2 * sb * w
    sign = np.where(f >= 0.0, 1.0, -1.0)
    grad = np.zeros_like(q_arm)
    grad[:, 1] = c2 * sb * w
    grad[:, 3] = s2 * (cb * w + sb * np.cos(q5) * (A4 * np.sin(q4) - D3 * np.cos(q4)))
    grad[:, 4] = -s2 * sb * np.sin(q5) * g
    return np.abs(f), sign[:, None] * grad


class Problem:
    """What the SCP loop needs from a representation: evaluation, validity and output of splines."""

    dim: int
    representation: str
    lower: np.ndarray
    upper: np.ndarray

    def __init__(self, ws: Workspace, objective: str, settings: SCPSettings) -> None:
        self.ws = ws
        self.objective = objective
        self.settings = settings
        self.clearance = ClearanceModel(ws.collision, settings.check_distance)
        lim = ws.robot.limits
        self.q_lo = lim.q_lo + settings.limit_margin
        self.q_hi = lim.q_hi - settings.limit_margin
        self.last_failure = ""
        self._pin_data = ws.robot.model.createData()

    def metric_gradient(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """grad_q (v^T M(q) v) (14,) = 2 C(q, v)^T v, with C pinocchio's Coriolis matrix (the Lagrangian identity
        dT/dq = C^T v for T = v^T M v / 2)."""
        C = pin.computeCoriolisMatrix(self.ws.robot.model, self._pin_data, q, v)
        return 2.0 * C.T @ v

    def start(self, X0: np.ndarray) -> None:
        """Called once with the seed spline's samples X0 (M, d) before the first evaluation (nothing to do here)."""

    # -------------------------------------------------------------------------------------- objective
    def ctrl_terms(self, P: np.ndarray, rows: Rows) -> CtrlTerms | None:
        """Energy residuals (n-1, m), their Jacobians with respect to P_{i-1} and P_i (n-1, m, d), the extra
        gradient (n, d) or None, after adding the control points' own rows; None outside the chart."""
        raise NotImplementedError

    def sample_rows(self, X: np.ndarray, idx: np.ndarray, w: np.ndarray, rows: Rows) -> bool:
        """Add the rows of the spline samples X (M, d) (basis indices/weights (M, 4)); False when one cannot be
        linearized."""
        raise NotImplementedError

    def sample_ok(self, X: np.ndarray) -> np.ndarray:
        """(M,) bool: the samples X (M, d) can be linearized (inside the chart / projectable)."""
        raise NotImplementedError

    def dense_invalid(self, X: np.ndarray) -> np.ndarray:
        """(M,) bool: the spline samples X (M, d) whose returned state is invalid."""
        raise NotImplementedError

    def output(self, X: np.ndarray) -> np.ndarray | None:
        """The returned states of spline samples X (M, d), or None when one cannot be produced."""
        raise NotImplementedError

    def evaluate(self, P: np.ndarray, idx: np.ndarray, w: np.ndarray) -> Evaluation | None:
        """Linearization at control points P (n, d) with the sample rows given by basis indices/weights (M, 4);
        None when a control point or a sample leaves the chart (explicit) or its projection fails (implicit)."""
        rows = Rows(self.dim)
        terms = self.ctrl_terms(P, rows)
        if terms is None:
            self.last_failure = "a control point left the chart"
            return None
        residual, jac_prev, jac_next, extra = terms
        X = np.einsum("mk,mkd->md", w, P[idx])
        if not self.sample_rows(X, idx, w, rows):
            self.last_failure = "a sample point left the chart or its projection failed"
            return None
        r_idx, r_w, r_val, r_grad = rows.arrays()
        return Evaluation(P, float(np.sum(residual**2)), residual, jac_prev, jac_next, r_idx, r_w, r_val, r_grad,
                          np.zeros_like(P) if extra is None else extra)

    def collision_rows(self, q: np.ndarray, T: np.ndarray, idx: np.ndarray, w: np.ndarray, rows: Rows) -> None:
        """Clearance rows of one sample at configuration q (14,), with T (14, d) the sample's dq/dx."""
        c = self.clearance.query(q)
        k = len(c.value)
        if k:
            rows.add(np.repeat(idx[None], k, 0), np.repeat(w[None], k, 0), c.value - self.settings.margin,
                     c.gradient @ T)


class ExplicitProblem(Problem):
    """Control points in the chart's parameters u (8,)."""

    dim = 8
    representation = "explicit"

    def __init__(self, ws: Workspace, objective: str, settings: SCPSettings) -> None:
        super().__init__(ws, objective, settings)
        self.chart = self.manifold = ws.explicit
        self.lower, self.upper = self.chart.lower, self.chart.upper
        self.metric = None if objective == "flat" else ws.geometry("explicit", objective).metric
        margin = self.chart.singularity_margin
        self.sigma_sample = margin + settings.singularity_buffer
        self.sigma_ctrl = margin + settings.feasibility_tolerance

    def _states(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """phi (M, 14) and Dphi (M, 14, 8) of the chart parameters X (M, 8); None when one lies outside the chart."""
        Q, ok = self.chart.phi_batch(X)
        if not ok.all():
            return None
        return Q, self._dphi(Q)

    def _dphi(self, Q: np.ndarray) -> np.ndarray:
        """Dphi (M, 14, 8) at configurations Q (M, 14) on the chart: the compiled batch, and pinocchio's LAPACK
        answer (as `dphi_at`) where the follower's J6 is exactly singular."""
        D = self.chart.dphi_batch(Q)
        for j in np.flatnonzero(np.isnan(D).any(axis=(1, 2))):
            D[j] = self.chart.dphi_at_pinocchio(Q[j])
        return D

    def _chart_rows(self, Q: np.ndarray, D: np.ndarray, idx: np.ndarray, w: np.ndarray, sigma_min: float,
                    limit_margin: float, rows: Rows) -> None:
        """Follower joint-limit rows (joints 7..12 of q; joint 13 is u[7], boxed) and singularity rows."""
        s = self.settings
        lo = self.ws.robot.limits.q_lo[7:13] + limit_margin
        hi = self.ws.robot.limits.q_hi[7:13] - limit_margin
        F = Q[:, 7:13]
        DF = D[:, 7:13, :]
        for value, sign in ((F - lo, 1.0), (hi - F, -1.0)):
            j, k = np.nonzero(value < s.limit_window)
            rows.add(idx[j], w[j], value[j, k], sign * DF[j, k])
        sigma, dsigma = singularity_and_gradient(Q[:, 7:14])
        value = sigma - sigma_min
        j = np.flatnonzero(value < s.singularity_window)
        rows.add(idx[j], w[j], value[j], np.einsum("mi,mid->md", dsigma[j], D[j, 7:14, :]))

    def ctrl_terms(self, P: np.ndarray, rows: Rows) -> CtrlTerms | None:
        n = len(P)
        if self.metric is None:
            eye = np.broadcast_to(np.eye(8), (n - 1, 8, 8))
            return np.diff(P, axis=0), -eye, eye, None
        states = self._states(P)
        if states is None:
            return None
        Q, D = states
        dq = np.diff(Q, axis=0)
        extra = None
        if self.objective == "kinetic":
            M, extra = self._kinetic_midpoints(P, Q, D, dq)
            Lt = np.swapaxes(np.linalg.cholesky(M), 1, 2)  # G = L L^T, residual L^T dq
            residual = np.einsum("nij,nj->ni", Lt, dq)
            jac_next = Lt @ D[1:]
            jac_prev = -(Lt @ D[:-1])
        else:
            residual, jac_next, jac_prev = dq, D[1:].copy(), -D[:-1]
        free = np.arange(1, n - 1)
        cidx = np.zeros((len(free), 4), dtype=np.int64)
        cidx[:, 0] = free
        cw = np.zeros((len(free), 4))
        cw[:, 0] = 1.0
        self._chart_rows(Q[free], D[free], cidx, cw, self.sigma_ctrl, self.settings.ctrl_limit_margin, rows)
        return residual, jac_prev, jac_next, extra

    def _kinetic_midpoints(self, P: np.ndarray, Q: np.ndarray, D: np.ndarray, dq: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray]:
        """The mass matrices M(qbar_i) (n-1, 14, 14) at the segments' midpoints phi((P_{i-1} + P_i) / 2) (the chord
        midpoint where the parameter midpoint leaves the chart) and the energy gradient (n, 8) through them, with
        Q (n, 14), D (n, 14, 8) phi and Dphi at the control points P (n, 8) and dq (n-1, 14) the segments."""
        n = len(P)
        Qm, ok = self.chart.phi_batch(0.5 * (P[:-1] + P[1:]))
        Qm[~ok] = 0.5 * (Q[:-1] + Q[1:])[~ok]
        d_prev, d_next = 0.5 * D[:-1], 0.5 * D[1:]  # d qbar / d P_{i-1}, d P_i for chord midpoints
        d_prev[ok] = d_next[ok] = 0.5 * self._dphi(Qm[ok])
        extra = np.zeros((n, 8))
        for i in range(n - 1):
            g = self.metric_gradient(Qm[i], dq[i])  # d (dq^T M dq) / d qbar
            extra[i] += g @ d_prev[i]
            extra[i + 1] += g @ d_next[i]
        return self.metric.matrix_batch(Qm), extra

    def sample_rows(self, X: np.ndarray, idx: np.ndarray, w: np.ndarray, rows: Rows) -> bool:
        states = self._states(X)
        if states is None:
            return False
        Q, D = states
        self._chart_rows(Q, D, idx, w, self.sigma_sample, self.settings.limit_margin, rows)
        for j in range(len(X)):
            self.collision_rows(Q[j], D[j], idx[j], w[j], rows)
        return True

    def sample_ok(self, X: np.ndarray) -> np.ndarray:
        return self.chart.phi_batch(X)[1]

    def dense_invalid(self, X: np.ndarray) -> np.ndarray:
        Q, ok = self.chart.phi_batch(X)
        bad = ~ok
        bad[ok] = ~self.ws.contact.valid_batch(Q[ok])
        return bad

    def output(self, X: np.ndarray) -> np.ndarray | None:
        return X.copy()


class ImplicitProblem(Problem):
    """Control points in joint space q (14,); samples projected onto the manifold."""

    dim = 14
    representation = "implicit"

    def __init__(self, ws: Workspace, objective: str, settings: SCPSettings) -> None:
        super().__init__(ws, objective, settings)
        self.manifold = ws.implicit
        self.lower, self.upper = ws.robot.limits.q_lo.copy(), ws.robot.limits.q_hi.copy()
        self.metric = ws.geometry("implicit", objective).metric
        self.band = settings.h_band

    def start(self, X0: np.ndarray) -> None:
        """With `widen_band`, widen the grasp band to the seed spline's own largest |h| over its samples X0 (M, 14)."""
        self.band = self.settings.h_band
        if self.settings.widen_band:
            h0 = float(np.abs(self.manifold.constraint_batch(X0)[0]).max()) if len(X0) else 0.0
            self.band = max(self.settings.h_band, h0)

    def ctrl_terms(self, P: np.ndarray, rows: Rows) -> CtrlTerms | None:
        n = len(P)
        dq = np.diff(P, axis=0)
        eye = np.broadcast_to(np.eye(14), (n - 1, 14, 14))
        if self.objective == "kinetic":
            mids = 0.5 * (P[1:] + P[:-1])
            M = self.metric.matrix_batch(mids)
            g = np.stack([self.metric_gradient(q, v) for q, v in zip(mids, dq, strict=True)])
            extra = np.zeros((n, 14))
            extra[:-1] += 0.5 * g
            extra[1:] += 0.5 * g
            Lt = np.swapaxes(np.linalg.cholesky(M), 1, 2)
            return np.einsum("nij,nj->ni", Lt, dq), -Lt, Lt.copy(), extra
        return dq, -eye, eye, None

    def sample_rows(self, X: np.ndarray, idx: np.ndarray, w: np.ndarray, rows: Rows) -> bool:
        s = self.settings
        Pq, converged, _ = self.manifold.project_batch(X)
        if not converged.all():
            return False
        stride = s.band_stride
        hb, Hb = self.manifold.constraint_batch(X[::stride], jacobian=True)  # the band at the spline's samples
        _, Hp = self.manifold.constraint_batch(Pq, jacobian=True)
        T = np.empty((len(X), 14, 14))
        for j in range(len(X)):
            if j % stride == 0:
                h, H = hb[j // stride], Hb[j // stride]
                rows.add(np.repeat(idx[j][None], 12, 0), np.repeat(w[j][None], 12, 0),
                         np.concatenate([self.band - h, self.band + h]), np.concatenate([-H, H]))
            # the projection's differential at a point on the manifold: the tangent projector I - H^+ H
            T[j] = np.eye(14) - Hp[j].T @ np.linalg.solve(Hp[j] @ Hp[j].T, Hp[j])
            self.collision_rows(Pq[j], T[j], idx[j], w[j], rows)
        for value, sign in ((Pq - self.q_lo, 1.0), (self.q_hi - Pq, -1.0)):
            j, k = np.nonzero(value < s.limit_window)
            rows.add(idx[j], w[j], value[j, k], sign * T[j, k])
        return True

    def sample_ok(self, X: np.ndarray) -> np.ndarray:
        return self.manifold.project_batch(X)[1]

    def dense_invalid(self, X: np.ndarray) -> np.ndarray:
        Q, converged, _ = self.manifold.project_batch(X)
        bad = ~converged
        bad[converged] = ~self.ws.contact.valid_batch(Q[converged])
        return bad

    def output(self, X: np.ndarray) -> np.ndarray | None:
        out, converged, _ = self.manifold.project_batch(X)
        if not converged.all():
            return None
        out[0], out[-1] = X[0], X[-1]
        return out


def lifted_energy(ws: Workspace, representation: str, objective: str, P: np.ndarray) -> float:
    """The paper's lifted energy (unscaled) of control points P (n, 8 | 14), evaluated directly from the manifold's
    configurations and the metric (an evaluation independent of the optimizer's residuals): sum over consecutive
    control points of dq^T G(q_mid) dq, q_mid the configuration of their midpoint (the average of their
    configurations where it has none). Raises ChartError when a control point is outside the chart."""
    P = np.asarray(P, dtype=float)
    geometry = ws.geometry(representation, objective)
    if geometry.flat:
        return float(np.sum(np.diff(P, axis=0) ** 2))
    manifold, metric = geometry.manifold, geometry.metric
    total = 0.0
    for a, b in itertools.pairwise(P):
        qa, qb = manifold.configuration(a), manifold.configuration(b)
        try:
            qm = manifold.configuration(0.5 * (a + b))
        except ChartError:
            qm = 0.5 * (qa + qb)
        d = qb - qa
        total += float(d @ metric.matrix(qm) @ d)
    return total
