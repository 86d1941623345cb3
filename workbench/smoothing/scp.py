"""Sequential convex programming (SCP) smoother: trust-region sequential QPs on B-spline control points.

The paper's trajectory optimization (§V-B), solved the trajopt way (Schulman et al. 2014) instead of with SNOPT.

Path. A clamped cubic B-spline x(s) = sum_i B_i(s) P_i, s in [0, 1], with n control points P (n, d): chart
parameters u (d = 8, `smooth_explicit`) or joint configurations q (d = 14, `smooth_implicit`). The first and last
control points are fixed to the seed's endpoints. The initial control points are the paper's P_i = gamma_0(i/(n-1))
on the seed gamma_0 parameterized by its arclength in its own coordinates (the flat arclength for the chart), so
every initial control point is a valid state and phi(P_i) exists.

Objective. The paper's lifted energy E(P) = lambda sum_i (x_i - x_{i-1})^T G(xbar_i) (x_i - x_{i-1}) with
x_i = phi(P_i) and xbar_i = phi((P_i + P_{i-1}) / 2) (explicit; the chord midpoint stands in where the parameter
midpoint leaves the chart) or x_i = P_i and the joint-space midpoint (implicit); the flat objective is
sum_i |P_i - P_{i-1}|^2. lambda = 1 / E(P^0), so the seed's spline costs 1. Each QP models E by Gauss-Newton: the
residuals r_i = L_i^T (x_i - x_{i-1}), G = L L^T, are linearized through Dphi with L_i frozen at the iterate; for
the kinetic metric the metric's own derivative enters the QP's linear term exactly
(grad_q (v^T M(q) v) = 2 C(q, v)^T v from pinocchio's Coriolis matrix), so the model is exact to first order.

Constraints, at >= 100 sample parameters s_j (rows touch the 4 control points of the basis row B(s_j)):
- clearance >= `margin` for every collision pair closer than `check_distance` (witness points and normal, plus the
  corners of moving boxes against the separating plane; see `clearance`), through the point Jacobians and Dphi
  (explicit) or the tangent projector at the projected sample (implicit);
- explicit: follower joint limits (joints 7..12 of phi, rows of Dphi) and the chart's singularity margin (analytic
  gradient of |det J_{1:6}| / (L24 L46)); the same two at every free control point, which keeps phi(P_i) defined;
- implicit: all joint limits at the projected samples, and the grasp constraint as a band
  |h(x_j) + H(x_j) B_j delta| <= eps on every `band_stride`-th sample (the returned states are projections of the
  spline samples, |h| <= 1e-12);
- box bounds on the control points: the leader's joint limits and the follower's q7 (explicit) or all joint
  limits (implicit), which bound the whole spline by the convex-hull property.

Steps. A box trust region |delta|_inf <= Delta (rad) and the exact l1 merit E + mu * sum(violations beyond
`feasibility_tolerance`). Rows that hold at delta = 0 are hard in the QP (delta = 0 stays feasible); violated rows
are elastic with an l1 slack. A step is accepted when the merit drops by more than `accept_ratio` of the predicted
drop, else a second-order correction QP at the candidate is tried before Delta shrinks. mu grows by
`penalty_factor` while the violation exceeds the tolerance after convergence. Every QP is assembled from vectorized
index arrays as CSC matrices (rows that cannot reach their bound inside the box are dropped, the rest screened and
added back as cutting planes) and solved with Clarabel's own API; a Clarabel failure (e.g. InsufficientProgress) is a
rejected step.

Validity. After convergence a dense check (>= 1,000 spline samples: chart or projection, joint limits, collisions
through `Workspace.contact.valid`, true contact) turns violated parameters into new sample rows and resumes
(`dense_rounds` rounds). The result is the cheapest iterate that passes the dense check and `verify_path` on its
returned samples (the seed's spline included), never one costing more than the seed's spline; if there is none, the
seed itself is returned (status 'seed'). An invalid path is never returned.

Units: radians (joints, chart parameters), metres (distances), the objective is dimensionless (seed spline = 1).
Frames: world frame for every witness point, normal and Jacobian. Deterministic: no randomness.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field

import clarabel
import numpy as np
import pinocchio as pin
import scipy.sparse as sp

from workbench.clearance import ClearanceModel
from workbench.context import Workspace
from workbench.errors import WorkbenchError
from workbench.geometry.explicit import A4, BETA, D3
from workbench.planning.verify import verify_path
from workbench.smoothing.bspline import arclength_parameter, basis_matrix, basis_rows

ROW_KINDS = ("collision", "limit", "singularity", "band", "ctrl_limit", "ctrl_singularity")
COLLISION, LIMIT, SINGULARITY, BAND, CTRL_LIMIT, CTRL_SINGULARITY = range(6)
EXPLICIT_OBJECTIVES = ("flat", "euclidean", "kinetic")
IMPLICIT_OBJECTIVES = ("euclidean", "kinetic")


@dataclass(frozen=True)
class SCPSettings:
    """Knobs of the SCP smoother. Distances in metres, joint quantities in radians.

    Spline and sampling:
        n_ctrl: control points of the cubic B-spline (both endpoints included and fixed).
        n_samples: interior sample parameters s_j (uniform in (0, 1)) carrying the constraint rows.
        n_dense: uniform parameters of the dense validity check (the `n_output` parameters are checked too).
        n_output: uniform spline samples returned as the path.
    Constraints:
        margin: required signed distance (m) of every collision pair at the sample points.
        check_distance: pairs closer than this (m) at the linearization point get a row.
        limit_margin: joint limits shrunk by this (rad) at the sample points.
        ctrl_limit_margin: the follower's joint limits shrunk by this (rad) at the control points (explicit,
            non-flat objectives): the linearized IK is least accurate there, and a control point past a follower
            limit leaves the chart (frankik returns no solution).
        limit_window: a joint-limit row exists only while the joint is within this (rad) of the limit (default:
            always; the QP drops every row that cannot reach its bound inside the trust region anyway).
        singularity_buffer: the sample points keep the follower's singularity measure above the chart's
            `singularity_margin` plus this (m); control points above the margin plus `feasibility_tolerance`.
        singularity_window: a singularity row exists only while the measure is within this of its bound (m;
            default: always).
        h_band: half-width of the band |h| <= eps the implicit spline's samples keep around the manifold (m, rad).
            The seed's spline cuts the seed's corners through the ambient space (|h| up to ~0.05 on long seeds),
            so its first steps pull it onto the band.
        band_stride: the band rows sit on every band_stride-th sample point (12 dense rows each).
        widen_band: widen the band to the seed spline's own largest |h| instead (a loose band: the spline may
            then cut through the ambient space that much everywhere).
    Trust region and penalty (trajopt's BasicTrustRegionSQP schedule):
        trust_region: initial box half-width Delta (rad) on each control-point step.
        trust_region_max, trust_region_min: Delta stays below the max; below the min the round stops.
        trust_region_min_step: after an accepted step Delta becomes `expand` (ratio > expand_ratio) or 1 times
            the step's size |delta|_inf, but never less than this, so the box tracks the steps actually taken.
        expand, shrink: Delta factors after a good step (ratio > expand_ratio) and after a rejected step.
        cap_fraction, cap_relax: a rejected step of size |delta|_inf caps later boxes at cap_fraction times that
            size; every accepted step relaxes the cap by cap_relax (back up to trust_region_max).
        correction: a rejected step whose candidate could be evaluated gets one second-order correction QP at
            the candidate with a box of this fraction of Delta; the pair is accepted when together they pass the
            ratio test against the first QP's prediction (0 disables it). Each correction counts as a QP.
        accept_ratio, expand_ratio: thresholds of actual / predicted merit decrease.
        penalty: initial l1 penalty mu (objective units per metre or radian of violation).
        penalty_factor, max_penalty_increases: mu grows by this factor while the violation exceeds
            `feasibility_tolerance` after a converged inner loop, at most this many times.
        feasibility_tolerance: per-row violation (m or rad) the merit does not charge. The QPs still aim at the
            full margins; this only stops second-order errors of many active rows (each a fraction of a
            millimetre) from rejecting good steps. Validity itself is decided by the dense check.
        min_relative_improvement: the inner loop stops when the predicted merit decrease is below this fraction
            of the merit.
        stall_window, stall_improvement: ... or when the last `stall_window` accepted steps together lowered the
            merit by less than this fraction (the linear tail of SCP along curved constraints).
        max_qps: total QP budget over all rounds.
        proximal: weight of the conditioning term proximal * |delta|^2 in every QP.
    Dense check and fallback:
        dense_rounds: re-solves after a failed dense check (violated parameters become sample rows).
        max_backtrack: earlier iterates dense-checked (cheapest first) when the last one fails the dense check.
        max_new_samples: cap on the sample parameters one dense round adds.
        verify: run `workbench.planning.verify.verify_path` on the returned samples before accepting a result.
        require_improvement: never return a spline that costs more than the seed's spline (objective > 1, which
            can happen when the seed's spline is invalid and repairing it costs energy); the seed is returned then.
    """

    n_ctrl: int = 20
    n_samples: int = 100
    n_dense: int = 1001
    n_output: int = 200
    margin: float = 0.005
    check_distance: float = 0.05
    limit_margin: float = 0.01
    ctrl_limit_margin: float = 0.01
    limit_window: float = math.inf
    singularity_buffer: float = 2e-3
    singularity_window: float = math.inf
    h_band: float = 1e-3
    band_stride: int = 4
    widen_band: bool = False
    trust_region: float = 0.2
    trust_region_max: float = 1.0
    trust_region_min: float = 1e-3
    trust_region_min_step: float = 5e-3
    expand: float = 2.0
    shrink: float = 0.4
    cap_fraction: float = 0.7
    cap_relax: float = 1.25
    correction: float = 0.25
    accept_ratio: float = 0.25
    expand_ratio: float = 0.75
    penalty: float = 10.0
    penalty_factor: float = 10.0
    max_penalty_increases: int = 5
    feasibility_tolerance: float = 1e-3
    min_relative_improvement: float = 1e-3
    stall_window: int = 3
    stall_improvement: float = 0.01
    max_qps: int = 60
    proximal: float = 1e-6
    dense_rounds: int = 3
    max_backtrack: int = 4
    max_new_samples: int = 40
    verify: bool = True
    require_improvement: bool = True


@dataclass
class SCPResult:
    """Outcome of one smoothing run.

    path: (n_output, 8) chart parameters (explicit) or (n_output, 14) configurations on the manifold (implicit,
        projected, |h| <= 1e-12 at every state); the seed itself when status is 'seed'.
    control_points: (n_ctrl, 8 | 14) B-spline control points of `path`, None when the path is the seed.
    objective: lifted energy of `control_points` divided by the seed spline's (dimensionless; the seed spline = 1;
        1.0 when the seed is returned).
    seed_objective: unscaled lifted energy E(P^0) of the seed spline (rad^2, or kg m^2 rad^2 for kinetic).
    iterations: QPs solved. solve_time: wall-clock seconds of the whole call, the final verification included.
    status: 'converged' | 'iteration_limit' | 'stalled' | 'margin_violated' | 'fallback_iterate' |
        'seed_spline' | 'seed'. message: a sentence saying why it stopped and what was returned.
    dense_rounds: dense checks that found violations and re-solved. accepted_steps: accepted trust-region steps.
    max_violation: largest linearized-constraint violation (m or rad) of the returned iterate at its sample
        points (the clearance `margin` and limit margins included; 0 when they all hold).
    verified: True when the returned path passed `verify_path` (always True for a spline result; False when the
        seed is returned unchecked).
    history: merit after every accepted step (scaled objective + penalty).
    qp_solves: Clarabel solves (a QP whose first solution violated a screened-out row is solved again).
    cpu_time: CPU seconds of this process during the call (less sensitive than solve_time to a loaded machine).
    trace: one dict per QP (mu, trust_region, merit, predicted, ratio, accepted, rows, step, energy,
        max_violation, qp_time, eval_time, failure) for diagnostics; times in seconds.
    """

    path: np.ndarray
    control_points: np.ndarray | None
    objective: float
    seed_objective: float
    iterations: int
    solve_time: float
    status: str
    message: str
    dense_rounds: int
    representation: str
    objective_name: str
    accepted_steps: int = 0
    max_violation: float = 0.0
    verified: bool = False
    history: list[float] = field(default_factory=list)
    qp_solves: int = 0
    cpu_time: float = 0.0
    trace: list[dict] = field(default_factory=list)


# ============================================================================================== evaluation records
@dataclass
class _Evaluation:
    """Everything the QP needs at one iterate P (n, d).

    energy: unscaled lifted energy sum |r_i|^2; residual (n-1, m), jac_prev / jac_next (n-1, m, d) the Jacobians
    of r_i with respect to P_{i-1} and P_i with the metric frozen; grad_extra (n, d) the rest of the energy's exact
    gradient (the metric's own dependence on the midpoints; zero for constant metrics). Inequality rows
    c_k(P + delta) ~ value_k + grad_k . sum_l w_kl delta[idx_kl] >= 0, with idx/w (R, 4) the control points and
    weights each row touches and kind (R,) the row's ROW_KINDS label.
    """

    P: np.ndarray
    energy: float
    residual: np.ndarray
    jac_prev: np.ndarray
    jac_next: np.ndarray
    row_idx: np.ndarray
    row_w: np.ndarray
    row_value: np.ndarray
    row_grad: np.ndarray
    row_kind: np.ndarray
    grad_extra: np.ndarray

    def violation_by_kind(self) -> dict[str, float]:
        v = np.maximum(0.0, -self.row_value)
        return {name: float(v[self.row_kind == k].sum()) for k, name in enumerate(ROW_KINDS)}

    def violation(self, tolerance: float = 0.0) -> float:
        """Sum over rows of the violation beyond `tolerance`, max(0, -value - tolerance)."""
        return float(np.sum(np.maximum(0.0, -self.row_value - tolerance)))

    @property
    def max_violation(self) -> float:
        return float(max(0.0, -self.row_value.min())) if len(self.row_value) else 0.0


class _Rows:
    """Accumulates inequality rows value + grad . (sum_l w_l delta[idx_l]) >= 0."""

    def __init__(self, dim: int) -> None:
        self.dim = dim
        self.idx: list[np.ndarray] = []
        self.w: list[np.ndarray] = []
        self.value: list[np.ndarray] = []
        self.grad: list[np.ndarray] = []
        self.kind: list[np.ndarray] = []

    def add(self, idx: np.ndarray, w: np.ndarray, value: np.ndarray, grad: np.ndarray, kind: int) -> None:
        """idx, w (k, 4), value (k,), grad (k, dim); kind labels the rows (ROW_KINDS)."""
        if len(value):
            self.kind.append(np.full(len(value), kind, dtype=np.int8))
            self.idx.append(idx)
            self.w.append(w)
            self.value.append(value)
            self.grad.append(grad)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if not self.value:
            return (np.zeros((0, 4), dtype=np.int64), np.zeros((0, 4)), np.zeros(0), np.zeros((0, self.dim)),
                    np.zeros(0, dtype=np.int8))
        return (np.concatenate(self.idx), np.concatenate(self.w), np.concatenate(self.value),
                np.concatenate(self.grad), np.concatenate(self.kind))


_CtrlTerms = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]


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


# ============================================================================================== problems
class _Problem:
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

    # -------------------------------------------------------------------------------------- objective
    def ctrl_terms(self, P: np.ndarray, rows: _Rows) -> _CtrlTerms | None:
        """Energy residuals (n-1, m), their Jacobians with respect to P_{i-1} and P_i (n-1, m, d), the extra
        gradient (n, d) or None, after adding the control points' own rows; None outside the chart."""
        raise NotImplementedError

    def sample_rows(self, X: np.ndarray, idx: np.ndarray, w: np.ndarray, rows: _Rows) -> bool:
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

    def evaluate(self, P: np.ndarray, idx: np.ndarray, w: np.ndarray) -> _Evaluation | None:
        """Linearization at control points P (n, d) with the sample rows given by basis indices/weights (M, 4);
        None when a control point or a sample leaves the chart (explicit) or its projection fails (implicit)."""
        rows = _Rows(self.dim)
        terms = self.ctrl_terms(P, rows)
        if terms is None:
            self.last_failure = "a control point left the chart"
            return None
        residual, jac_prev, jac_next, extra = terms
        X = np.einsum("mk,mkd->md", w, P[idx])
        if not self.sample_rows(X, idx, w, rows):
            self.last_failure = "a sample point left the chart or its projection failed"
            return None
        r_idx, r_w, r_val, r_grad, r_kind = rows.arrays()
        return _Evaluation(P, float(np.sum(residual**2)), residual, jac_prev, jac_next, r_idx, r_w, r_val, r_grad,
                           r_kind, np.zeros_like(P) if extra is None else extra)

    def collision_rows(self, q: np.ndarray, T: np.ndarray, idx: np.ndarray, w: np.ndarray, rows: _Rows) -> None:
        """Clearance rows of one sample at configuration q (14,), with T (14, d) the sample's dq/dx."""
        c = self.clearance.query(q)
        k = len(c.value)
        if k:
            rows.add(np.repeat(idx[None], k, 0), np.repeat(w[None], k, 0), c.value - self.settings.margin,
                     c.gradient @ T, COLLISION)


class _ExplicitProblem(_Problem):
    """Control points in the chart's parameters u (8,)."""

    dim = 8
    representation = "explicit"

    def __init__(self, ws: Workspace, objective: str, settings: SCPSettings) -> None:
        super().__init__(ws, objective, settings)
        self.chart = ws.explicit
        self.lower, self.upper = self.chart.lower, self.chart.upper
        self.metric = None if objective == "flat" else ws.geometry("explicit", objective).metric
        margin = self.chart.singularity_margin
        self.sigma_sample = margin + settings.singularity_buffer
        self.sigma_ctrl = margin + settings.feasibility_tolerance

    def _states(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        Q = np.empty((len(X), 14))
        D = np.empty((len(X), 14, 8))
        for j, x in enumerate(X):
            q = self.chart.try_phi(x)
            if q is None:
                return None
            Q[j] = q
            D[j] = self.chart.dphi_at(q)
        return Q, D

    def _chart_rows(self, Q: np.ndarray, D: np.ndarray, idx: np.ndarray, w: np.ndarray, sigma_min: float,
                    limit_margin: float, rows: _Rows, ctrl: bool) -> None:
        """Follower joint-limit rows (joints 7..12 of q; joint 13 is u[7], boxed) and singularity rows."""
        s = self.settings
        lo = self.ws.robot.limits.q_lo[7:13] + limit_margin
        hi = self.ws.robot.limits.q_hi[7:13] - limit_margin
        F = Q[:, 7:13]
        DF = D[:, 7:13, :]
        for value, sign in ((F - lo, 1.0), (hi - F, -1.0)):
            j, k = np.nonzero(value < s.limit_window)
            rows.add(idx[j], w[j], value[j, k], sign * DF[j, k], CTRL_LIMIT if ctrl else LIMIT)
        sigma, dsigma = singularity_and_gradient(Q[:, 7:14])
        value = sigma - sigma_min
        j = np.flatnonzero(value < s.singularity_window)
        rows.add(idx[j], w[j], value[j], np.einsum("mi,mid->md", dsigma[j], D[j, 7:14, :]),
                 CTRL_SINGULARITY if ctrl else SINGULARITY)

    def ctrl_terms(self, P: np.ndarray, rows: _Rows) -> _CtrlTerms | None:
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
            M = np.empty((n - 1, 14, 14))
            extra = np.zeros((n, 8))
            for i in range(n - 1):
                qm = self.chart.try_phi(0.5 * (P[i] + P[i + 1]))
                if qm is None:  # the parameter midpoint left the chart: the chord midpoint stands in
                    qm = 0.5 * (Q[i] + Q[i + 1])
                    d_prev, d_next = 0.5 * D[i], 0.5 * D[i + 1]
                else:
                    d_prev = d_next = 0.5 * self.chart.dphi_at(qm)
                M[i] = self.metric.matrix(qm)
                g = self.metric_gradient(qm, dq[i])  # d (dq^T M dq) / d qbar
                extra[i] += g @ d_prev
                extra[i + 1] += g @ d_next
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
        self._chart_rows(Q[free], D[free], cidx, cw, self.sigma_ctrl, self.settings.ctrl_limit_margin, rows,
                         ctrl=True)
        return residual, jac_prev, jac_next, extra

    def sample_rows(self, X: np.ndarray, idx: np.ndarray, w: np.ndarray, rows: _Rows) -> bool:
        states = self._states(X)
        if states is None:
            return False
        Q, D = states
        self._chart_rows(Q, D, idx, w, self.sigma_sample, self.settings.limit_margin, rows, ctrl=False)
        for j in range(len(X)):
            self.collision_rows(Q[j], D[j], idx[j], w[j], rows)
        return True

    def sample_ok(self, X: np.ndarray) -> np.ndarray:
        return np.array([self.chart.try_phi(x) is not None for x in X], dtype=bool)

    def dense_invalid(self, X: np.ndarray) -> np.ndarray:
        bad = np.zeros(len(X), dtype=bool)
        for j, x in enumerate(X):
            q = self.chart.try_phi(x)
            bad[j] = q is None or not self.ws.contact.valid(q)
        return bad

    def output(self, X: np.ndarray) -> np.ndarray | None:
        return X.copy()


class _ImplicitProblem(_Problem):
    """Control points in joint space q (14,); samples projected onto the manifold."""

    dim = 14
    representation = "implicit"

    def __init__(self, ws: Workspace, objective: str, settings: SCPSettings) -> None:
        super().__init__(ws, objective, settings)
        self.manifold = ws.implicit
        self.lower, self.upper = ws.robot.limits.q_lo.copy(), ws.robot.limits.q_hi.copy()
        self.metric = ws.geometry("implicit", objective).metric
        self.band = settings.h_band

    def ctrl_terms(self, P: np.ndarray, rows: _Rows) -> _CtrlTerms | None:
        n = len(P)
        dq = np.diff(P, axis=0)
        eye = np.broadcast_to(np.eye(14), (n - 1, 14, 14))
        if self.objective == "kinetic":
            mids = 0.5 * (P[1:] + P[:-1])
            M = np.stack([self.metric.matrix(q) for q in mids])
            g = np.stack([self.metric_gradient(q, v) for q, v in zip(mids, dq, strict=True)])
            extra = np.zeros((n, 14))
            extra[:-1] += 0.5 * g
            extra[1:] += 0.5 * g
            Lt = np.swapaxes(np.linalg.cholesky(M), 1, 2)
            return np.einsum("nij,nj->ni", Lt, dq), -Lt, Lt.copy(), extra
        return dq, -eye, eye, None

    def project(self, x: np.ndarray) -> np.ndarray | None:
        res = self.manifold.project(x)
        return res.q if res.converged else None

    def sample_rows(self, X: np.ndarray, idx: np.ndarray, w: np.ndarray, rows: _Rows) -> bool:
        s = self.settings
        m = len(X)
        Pq = np.empty((m, 14))
        T = np.empty((m, 14, 14))
        for j, x in enumerate(X):
            if j % s.band_stride == 0:
                h, H = self.manifold.constraint_and_jacobian(x)
                band = self.band
                rows.add(np.repeat(idx[j][None], 12, 0), np.repeat(w[j][None], 12, 0),
                         np.concatenate([band - h, band + h]), np.concatenate([-H, H]), BAND)
            p = self.project(x)
            if p is None:
                return False
            Hp = self.manifold.constraint_and_jacobian(p)[1]
            # the projection's differential at a point on the manifold: the tangent projector I - H^+ H
            T[j] = np.eye(14) - Hp.T @ np.linalg.solve(Hp @ Hp.T, Hp)
            Pq[j] = p
            self.collision_rows(p, T[j], idx[j], w[j], rows)
        for value, sign in ((Pq - self.q_lo, 1.0), (self.q_hi - Pq, -1.0)):
            j, k = np.nonzero(value < s.limit_window)
            rows.add(idx[j], w[j], value[j, k], sign * T[j, k], LIMIT)
        return True

    def sample_ok(self, X: np.ndarray) -> np.ndarray:
        return np.array([self.project(x) is not None for x in X], dtype=bool)

    def dense_invalid(self, X: np.ndarray) -> np.ndarray:
        bad = np.zeros(len(X), dtype=bool)
        for j, x in enumerate(X):
            p = self.project(x)
            bad[j] = p is None or not self.ws.contact.valid(p)
        return bad

    def output(self, X: np.ndarray) -> np.ndarray | None:
        out = np.empty_like(X)
        for j, x in enumerate(X):
            p = self.project(x)
            if p is None:
                return None
            out[j] = p
        out[0], out[-1] = X[0], X[-1]
        return out


# ============================================================================================== the QP
class _QP:
    """The trust-region QP at one evaluation, assembled from vectorized index arrays (Clarabel CSC form)."""

    def __init__(self, ev: _Evaluation, n: int, dim: int) -> None:
        self.n, self.dim = n, dim
        self.nv = (n - 2) * dim
        m = ev.residual.shape[1]
        seg = np.arange(n - 1)
        rows, cols, data = [], [], []
        for ctrl, jac in ((seg, ev.jac_prev), (seg + 1, ev.jac_next)):
            keep = (ctrl >= 1) & (ctrl <= n - 2)
            s, c = seg[keep], ctrl[keep]
            rr = s[:, None, None] * m + np.arange(m)[None, :, None]
            cc = (c - 1)[:, None, None] * dim + np.arange(dim)[None, None, :]
            shape = (len(s), m, dim)
            rows.append(np.broadcast_to(rr, shape).ravel())
            cols.append(np.broadcast_to(cc, shape).ravel())
            data.append(np.asarray(jac)[keep].ravel())
        self.J = sp.csr_matrix((np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))),
                               shape=((n - 1) * m, self.nv))
        self.r = ev.residual.ravel()
        R = len(ev.row_value)
        self.R = R
        if R:
            keep = (ev.row_idx >= 1) & (ev.row_idx <= n - 2) & (ev.row_w != 0.0)
            rr, kk = np.nonzero(keep)
            coef = ev.row_w[rr, kk][:, None] * ev.row_grad[rr]  # (nnz4, dim)
            r3 = np.repeat(rr, dim)
            c3 = ((ev.row_idx[rr, kk] - 1)[:, None] * dim + np.arange(dim)[None, :]).ravel()
            self.G = sp.csr_matrix((coef.ravel(), (r3, c3)), shape=(R, self.nv))
        else:
            self.G = sp.csr_matrix((0, self.nv))
        self.c0 = ev.row_value
        self.g1 = np.abs(ev.row_grad).sum(axis=1)
        self.last_rows = 0
        self.solves = 0
        upper = sp.triu((self.J.T @ self.J).tocoo())  # upper triangle with every diagonal entry stored
        ar = np.arange(self.nv)
        rows, cols = np.concatenate([upper.row, ar]), np.concatenate([upper.col, ar])
        vals = np.concatenate([upper.data, np.zeros(self.nv)])
        diag = np.concatenate([np.zeros(upper.nnz), np.ones(self.nv)])
        order = np.lexsort((rows, cols))  # column-major, rows ascending: the CSC data order
        rows, cols, vals, diag = rows[order], cols[order], vals[order], diag[order]
        keep = np.ones(len(rows), dtype=bool)
        keep[1:] = (rows[1:] != rows[:-1]) | (cols[1:] != cols[:-1])
        group = np.cumsum(keep) - 1  # merge each duplicate (the diagonal) into one entry
        vals, diag = np.bincount(group, vals), np.bincount(group, diag)
        indptr = np.concatenate([[0], np.cumsum(np.bincount(cols[keep], minlength=self.nv))])
        self.JtJ_upper = sp.csc_matrix((vals, rows[keep], indptr), shape=(self.nv, self.nv))
        self.JtJ_diag = diag  # 1.0 where JtJ_upper.data is a diagonal entry
        self.Jtr = self.J.T @ self.r
        self.extra = ev.grad_extra[1:-1].ravel()

    def model(self, delta: np.ndarray, lam: float, mu: float, tolerance: float) -> float:
        """Model merit lam (|r + J delta|^2 + extra . delta) + mu sum max(0, -(c0 + G delta) - tolerance) at a
        step delta (nv,)."""
        res = self.r + self.J @ delta
        viol = np.maximum(0.0, -(self.c0 + self.G @ delta) - tolerance).sum() if self.R else 0.0
        return float(lam * (res @ res + self.extra @ delta) + mu * viol)

    def solve(self, lam: float, mu: float, lo: np.ndarray, hi: np.ndarray, proximal: float,
              screen: float = 0.25, max_rounds: int = 5) -> np.ndarray | None:
        """argmin of the QP over delta (nv,) with lo <= delta <= hi, or None when Clarabel does not solve it.

        Rows that cannot reach zero inside the box (c0 - |g|_1 max|delta| > 0, exact for the linear model) never
        matter. Of the others, the QP starts with those that could reach zero within `screen` times the box and
        adds every row the solution violates (cutting planes) until none is (at most `max_rounds` solves; the
        result is then exact for the full row set). Rows that hold at delta = 0 are hard constraints, so
        delta = 0 stays feasible; rows violated at delta = 0 are elastic, their slacks carrying the l1 penalty mu
        (trajopt's penalty model restricted to the rows that need it, which keeps the QP small)."""
        reach = max(float(np.max(np.abs(lo), initial=0.0)), float(np.max(np.abs(hi), initial=0.0)))
        if self.R:
            candidates = np.flatnonzero(self.c0 - self.g1 * reach <= 0.0)
            rows = candidates[self.c0[candidates] - self.g1[candidates] * (screen * reach) <= 0.0]
        else:
            candidates = rows = np.zeros(0, dtype=np.int64)
        self.solves = 0
        for _ in range(max_rounds):
            delta = self._solve_rows(rows, lam, mu, lo, hi, proximal)
            self.solves += 1
            if delta is None or len(candidates) == len(rows):
                break
            rest = np.setdiff1d(candidates, rows, assume_unique=True)
            value = self.c0[rest] + self.G[rest] @ delta
            missed = rest[value < 0.0]
            if len(missed) == 0:
                break
            rows = np.union1d(rows, missed)
        self.last_rows = len(rows)
        return delta

    def _solve_rows(self, active: np.ndarray, lam: float, mu: float, lo: np.ndarray, hi: np.ndarray,
                    proximal: float) -> np.ndarray | None:
        nv = self.nv
        R = len(active)
        elastic = active[self.c0[active] < 0.0]
        E = len(elastic)
        n = nv + E
        # P: upper triangle of 2 lam J^T J + 2 proximal I on delta, zero on the slacks (CSC, extra empty columns)
        P = sp.csc_matrix((2.0 * lam * self.JtJ_upper.data + (2.0 * proximal) * self.JtJ_diag,
                           self.JtJ_upper.indices, np.concatenate([self.JtJ_upper.indptr,
                                                                   np.full(E, self.JtJ_upper.nnz)])), shape=(n, n))
        q = np.concatenate([lam * (2.0 * self.Jtr + self.extra), np.full(E, mu)])
        # A x <= b (nonnegative cone on b - A x): rows -G delta - S t <= c0, -t <= 0, delta <= hi, -delta <= -lo
        G = self.G[active].tocoo()
        pos = np.searchsorted(active, elastic)  # the elastic rows' positions among the active rows
        ar_e, ar_v = np.arange(E), np.arange(nv)
        rows = np.concatenate([G.row, pos, R + ar_e, R + E + ar_v, R + E + nv + ar_v])
        cols = np.concatenate([G.col, nv + ar_e, nv + ar_e, ar_v, ar_v])
        vals = np.concatenate([-G.data, np.full(E, -1.0), np.full(E, -1.0), np.ones(nv), -np.ones(nv)])
        A = sp.csc_matrix((vals, (rows, cols)), shape=(R + E + 2 * nv, n))
        b = np.concatenate([self.c0[active], np.zeros(E), hi, -lo])
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        try:
            solver = clarabel.DefaultSolver(P, q, A, b, [clarabel.NonnegativeConeT(A.shape[0])], settings)
            sol = solver.solve()
        except Exception:  # a Clarabel failure is a rejected step, never an abort
            return None
        if sol.status not in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved):
            return None
        x = np.asarray(sol.x)
        if not np.all(np.isfinite(x)):
            return None
        return np.clip(x[:nv], lo, hi)


# ============================================================================================== the SCP loop
@dataclass
class _State:
    qps: int = 0
    solves: int = 0
    accepted: int = 0
    merits: list[float] = field(default_factory=list)
    trace: list[dict] = field(default_factory=list)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end] index pairs of the runs of True in a bool array."""
    out = []
    k = 0
    n = len(mask)
    while k < n:
        if mask[k]:
            e = k
            while e + 1 < n and mask[e + 1]:
                e += 1
            out.append((k, e))
            k = e + 1
        else:
            k += 1
    return out


class _SCP:
    def __init__(self, problem: _Problem, settings: SCPSettings) -> None:
        self.problem = problem
        self.s = settings
        self.n = settings.n_ctrl
        self.dim = problem.dim

    def basis(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return basis_rows(params, self.n)

    def evaluate(self, P: np.ndarray, params: np.ndarray) -> _Evaluation | None:
        idx, w = self.basis(params)
        return self.problem.evaluate(P, idx, w)

    def merit(self, ev: _Evaluation, lam: float, mu: float) -> float:
        return lam * ev.energy + mu * ev.violation(self.s.feasibility_tolerance)

    def inner(self, ev: _Evaluation, params: np.ndarray, deferred: np.ndarray, lam: float, mu: float,
              delta: float, st: _State, history: list[_Evaluation]
              ) -> tuple[_Evaluation, np.ndarray, np.ndarray, float, str]:
        """Trust-region iterations at fixed mu until convergence, stall or QP budget. Returns
        (ev, params, deferred, delta, reason) with reason 'converged' | 'stalled' | 'budget'."""
        s = self.s
        self._params = params
        qp, qp_of = None, None
        cap = s.trust_region_max
        recent = [self.merit(ev, lam, mu)]  # merits after each accepted step at this mu
        while True:
            if st.qps >= s.max_qps:
                return ev, params, deferred, delta, "budget"
            if len(recent) > s.stall_window and \
                    recent[-1 - s.stall_window] - recent[-1] < s.stall_improvement * recent[-1]:
                return ev, params, deferred, delta, "converged"
            if qp_of is not ev:
                qp, qp_of = _QP(ev, self.n, self.dim), ev
            merit0 = self.merit(ev, lam, mu)
            Pf = ev.P[1:-1]
            lo = np.minimum(np.maximum(-delta, self.problem.lower - Pf).ravel(), 0.0)
            hi = np.maximum(np.minimum(delta, self.problem.upper - Pf).ravel(), 0.0)
            t0 = time.perf_counter()
            step = qp.solve(lam, mu, lo, hi, s.proximal)
            record = {"qp": st.qps + 1, "mu": mu, "trust_region": delta, "merit": merit0, "rows": qp.last_rows,
                      "solves": qp.solves, "qp_time": time.perf_counter() - t0}
            st.qps += 1
            st.solves += qp.solves
            st.trace.append(record)
            if step is None:
                record.update(accepted=False, failure="the QP was not solved")
                delta *= s.shrink
                if delta < s.trust_region_min:
                    return ev, params, deferred, delta, "stalled"
                continue
            predicted = merit0 - qp.model(step, lam, mu, s.feasibility_tolerance)
            size = float(np.abs(step).max())
            record.update(predicted=predicted, step=size)
            if predicted < s.min_relative_improvement * max(merit0, 1e-12):
                record.update(accepted=False, failure="converged")
                return ev, params, deferred, delta, "converged"
            P_new = ev.P.copy()
            P_new[1:-1] += step.reshape(self.n - 2, self.dim)
            t0 = time.perf_counter()
            cand = self.evaluate(P_new, params)
            record["eval_time"] = time.perf_counter() - t0
            ratio = -np.inf if cand is None else (merit0 - self.merit(cand, lam, mu)) / predicted
            record.update(ratio=ratio, accepted=bool(ratio > s.accept_ratio),
                          failure="" if cand is not None else self.problem.last_failure)
            if cand is not None:
                record.update(energy=lam * cand.energy, max_violation=cand.max_violation)
            if not ratio > s.accept_ratio and cand is not None and s.correction > 0.0 and st.qps < s.max_qps:
                # second-order correction: one QP at the rejected candidate (whose energy did drop) with a small box
                # usually restores the rows that the linearization missed; keep the pair if together they pass
                # the ratio test against the original prediction
                corr = self._correct(cand, lam, mu, s.correction * delta, st)
                if corr is not None:
                    ratio_c = (merit0 - self.merit(corr, lam, mu)) / predicted
                    record.update(correction_ratio=ratio_c)
                    if ratio_c > s.accept_ratio:
                        cand, ratio = corr, ratio_c
                        size = float(np.abs(corr.P - ev.P).max())
                        record.update(accepted=True, failure="", energy=lam * corr.energy,
                                      max_violation=corr.max_violation)
            if ratio > s.accept_ratio:
                ev = cand
                st.accepted += 1
                # the next box follows the step actually taken, so that it stays tight (and prunes rows) near the end
                grow = s.expand if ratio > s.expand_ratio else 1.0
                delta = min(max(grow * size, s.trust_region_min_step), cap)
                cap = min(cap * s.cap_relax, s.trust_region_max)
                if len(deferred):
                    ok = self.problem.sample_ok(np.asarray(basis_matrix(deferred, self.n) @ ev.P))
                    if ok.any():
                        trial = np.sort(np.concatenate([params, deferred[ok]]))
                        ev_more = self.evaluate(ev.P, trial)
                        if ev_more is not None:
                            params, deferred, ev = trial, deferred[~ok], ev_more
                            self._params = params
                history.append(ev)
                st.merits.append(self.merit(ev, lam, mu))
                recent.append(st.merits[-1])
            else:  # remember the rejected size: the box grows back towards it only gradually
                cap = max(s.cap_fraction * size, s.trust_region_min)
                delta *= s.shrink
                if delta < s.trust_region_min:
                    return ev, params, deferred, delta, "stalled"

    def _correct(self, cand: _Evaluation, lam: float, mu: float, box: float, st: _State) -> _Evaluation | None:
        """One trust-region QP at `cand` with half-width `box`; the evaluation it leads to, or None."""
        qp = _QP(cand, self.n, self.dim)
        Pf = cand.P[1:-1]
        lo = np.minimum(np.maximum(-box, self.problem.lower - Pf).ravel(), 0.0)
        hi = np.maximum(np.minimum(box, self.problem.upper - Pf).ravel(), 0.0)
        step = qp.solve(lam, mu, lo, hi, self.s.proximal)
        st.qps += 1
        st.solves += qp.solves
        if step is None:
            return None
        P = cand.P.copy()
        P[1:-1] += step.reshape(self.n - 2, self.dim)
        return self.evaluate(P, self._params)

    def dense_params(self) -> np.ndarray:
        return np.union1d(np.linspace(0.0, 1.0, self.s.n_dense), np.linspace(0.0, 1.0, self.s.n_output))

    def dense_violations(self, P: np.ndarray) -> np.ndarray:
        """Parameters (k,) of the dense samples that fail, reduced to each failing run's ends and middle."""
        params = self.dense_params()
        X = np.asarray(basis_matrix(params, self.n) @ P)
        bad = self.problem.dense_invalid(X)
        picks = []
        for a, b in _runs(bad):
            picks.extend({a, (a + b) // 2, b})
        picks = sorted(picks)
        if len(picks) > self.s.max_new_samples:
            picks = [picks[k] for k in np.linspace(0, len(picks) - 1, self.s.max_new_samples).astype(int)]
        return params[picks]


def _seed_control_points(seed: np.ndarray, n: int) -> np.ndarray:
    """The paper's initial guess P_i = gamma_0(i / (n - 1)) on the seed, parameterized by its own arclength."""
    s_seed = arclength_parameter(seed)
    s = np.linspace(0.0, 1.0, n)
    P = np.stack([np.interp(s, s_seed, seed[:, k]) for k in range(seed.shape[1])], axis=1)
    P[0], P[-1] = seed[0], seed[-1]
    return P


def _smooth(problem: _Problem, seed: np.ndarray, settings: SCPSettings) -> SCPResult:
    t0, c0 = time.perf_counter(), time.process_time()
    s = settings
    rep, obj = problem.representation, problem.objective
    seed = np.asarray(seed, dtype=float)

    def seed_result(status: str, message: str, seed_energy: float = math.nan, st: _State | None = None,
                    rounds: int = 0) -> SCPResult:
        st = st or _State()
        return SCPResult(seed.copy(), None, 1.0, seed_energy, st.qps, time.perf_counter() - t0, status, message,
                         rounds, rep, obj, st.accepted, 0.0, False, list(st.merits), st.solves,
                         time.process_time() - c0, st.trace)

    if seed.ndim != 2 or seed.shape[1] != problem.dim or len(seed) < 2:
        raise WorkbenchError(f"the seed must be an (N >= 2, {problem.dim}) array for the {rep} smoother, "
                             f"got shape {seed.shape}")
    if s.n_ctrl < 4 or s.n_samples < 1:
        raise WorkbenchError("SCPSettings needs n_ctrl >= 4 and n_samples >= 1")
    scp = _SCP(problem, s)
    P0 = _seed_control_points(seed, s.n_ctrl)
    P0[1:-1] = np.clip(P0[1:-1], problem.lower, problem.upper)
    params = np.linspace(0.0, 1.0, s.n_samples + 2)[1:-1]
    ok = problem.sample_ok(np.asarray(basis_matrix(params, s.n_ctrl) @ P0))
    deferred = params[~ok]
    params = params[ok]
    if isinstance(problem, _ImplicitProblem):
        problem.band = s.h_band
        if s.widen_band:
            X0 = np.asarray(basis_matrix(params, s.n_ctrl) @ P0)
            h0 = max((float(np.abs(problem.manifold.constraint(x)).max()) for x in X0), default=0.0)
            problem.band = max(s.h_band, h0)
    ev = scp.evaluate(P0, params)
    if ev is None:
        return seed_result("seed", "the seed's spline cannot be evaluated (a control point is outside the chart); "
                                   "returned the seed unchanged")
    E0 = ev.energy
    if not E0 > 0.0:
        return seed_result("seed", "the seed has zero energy (start equals goal); returned it unchanged", E0)
    lam = 1.0 / E0

    st = _State()
    seed_ev = ev
    history: list[_Evaluation] = [ev]
    mu, delta = s.penalty, s.trust_region
    increases, rounds = 0, 0
    reason = "converged"
    final_ok = False
    dense_result: dict[int, bool] = {}  # id(evaluation) -> passed the dense check
    for rnd in range(s.dense_rounds + 1):
        while True:
            ev, params, deferred, delta, reason = scp.inner(ev, params, deferred, lam, mu, delta, st, history)
            if (reason == "budget" or ev.max_violation <= s.feasibility_tolerance
                    or increases >= s.max_penalty_increases):
                break
            mu *= s.penalty_factor
            increases += 1
            delta = max(delta, s.trust_region)
        bad = scp.dense_violations(ev.P)
        dense_result[id(ev)] = len(bad) == 0
        if len(bad) == 0:
            final_ok = True
            break
        if rnd == s.dense_rounds or reason == "budget":
            break
        rounds += 1
        trial = np.union1d(params, bad)
        new_ev = scp.evaluate(ev.P, trial)
        if new_ev is None:  # a new parameter is outside the chart here: resume from the newest iterate where it is not
            for old in reversed(history[:-1]):
                new_ev = scp.evaluate(old.P, trial)
                if new_ev is not None:
                    break
        if new_ev is None:  # only the rows that can be linearized at the current iterate
            Xb = np.asarray(basis_matrix(bad, s.n_ctrl) @ ev.P)
            trial = np.union1d(params, bad[problem.sample_ok(Xb)])
            new_ev = scp.evaluate(ev.P, trial)
            if new_ev is None:
                break
        ev, params = new_ev, trial
        history.append(ev)
        delta = max(delta, s.trust_region)

    # candidates, cheapest first: the final iterate, the seed spline, and (when the final one failed) earlier ones
    unique = {id(e): e for e in history}
    pool = sorted(unique.values(), key=lambda e: e.energy)
    budget = s.max_backtrack
    out_params = np.linspace(0.0, 1.0, s.n_output)
    B_out = basis_matrix(out_params, s.n_ctrl)
    costly = ""
    for cand in pool:
        key = id(cand)
        is_final, is_seed = cand is ev, cand is seed_ev
        if s.require_improvement and cand.energy > E0 and not is_seed:
            costly = (f"; the valid spline(s) found cost more than the seed's spline (objective "
                      f"{cand.energy / E0:.4f} > 1) and require_improvement is set")
            break
        if key not in dense_result:
            if not (is_seed or (not final_ok and budget > 0)):
                continue
            if not is_seed:
                budget -= 1
            dense_result[key] = len(scp.dense_violations(cand.P)) == 0
        if not dense_result[key]:
            continue
        path = problem.output(np.asarray(B_out @ cand.P))
        if path is None:
            continue
        if s.verify and not verify_path(problem.ws, rep, path).valid:
            continue
        if is_seed:
            status, msg = "seed_spline", "no cheaper valid iterate was found; returned the seed's spline"
        elif is_final and final_ok:
            status = {"converged": "converged", "stalled": "stalled", "budget": "iteration_limit"}[reason]
            if cand.max_violation > s.feasibility_tolerance:
                status = "margin_violated"
            msg = {"converged": "converged: the predicted (or recent) merit decrease fell below its tolerance",
                   "stalled": "stalled: the trust region collapsed",
                   "iteration_limit": f"stopped at the QP budget ({s.max_qps})",
                   "margin_violated": f"valid, but the linearized margins are violated by up to "
                                      f"{cand.max_violation:.2e} at the sample points"}[status]
        else:
            status = "fallback_iterate"
            msg = "the last iterate failed the dense check; returned the cheapest earlier valid iterate"
        msg += f" ({st.qps} QPs, {st.accepted} accepted steps, {rounds} dense rounds)"
        return SCPResult(path, cand.P.copy(), cand.energy / E0, E0, st.qps, time.perf_counter() - t0, status, msg,
                         rounds, rep, obj, st.accepted, cand.max_violation, True, list(st.merits), st.solves,
                         time.process_time() - c0, st.trace)
    return seed_result("seed", f"no spline iterate passed the dense check and verification{costly}; returned the "
                               f"seed unchanged ({st.qps} QPs, {rounds} dense rounds)", E0, st, rounds)


# ============================================================================================== public API
def smooth_explicit(ws: Workspace, U_seed: np.ndarray, objective: str = "euclidean",
                    settings: SCPSettings | None = None) -> SCPResult:
    """Smooth a valid explicit path U_seed (N, 8) of chart parameters (rad) under `objective` ('flat' |
    'euclidean' | 'kinetic'). Returns an SCPResult whose `path` (n_output, 8) passes `verify_path(ws, 'explicit',
    path)`, or the seed itself (status 'seed') when no valid spline was found."""
    if objective not in EXPLICIT_OBJECTIVES:
        raise WorkbenchError(f"objective must be one of {', '.join(EXPLICIT_OBJECTIVES)}, got {objective!r}")
    settings = settings or SCPSettings()
    return _smooth(_ExplicitProblem(ws, objective, settings), U_seed, settings)


def smooth_implicit(ws: Workspace, Q_seed: np.ndarray, objective: str = "euclidean",
                    settings: SCPSettings | None = None) -> SCPResult:
    """Smooth a valid implicit path Q_seed (N, 14) of configurations (rad) on the grasp manifold under `objective`
    ('euclidean' | 'kinetic'). The spline lives in joint space; its returned samples (n_output, 14) are projected
    onto the manifold (|h| <= 1e-12) and pass `verify_path(ws, 'implicit', path)`, or the seed itself is returned
    (status 'seed')."""
    if objective not in IMPLICIT_OBJECTIVES:
        raise WorkbenchError(f"objective must be one of {', '.join(IMPLICIT_OBJECTIVES)} for the implicit "
                             f"representation, got {objective!r}")
    settings = settings or SCPSettings()
    return _smooth(_ImplicitProblem(ws, objective, settings), Q_seed, settings)


def lifted_energy(ws: Workspace, representation: str, objective: str, P: np.ndarray) -> float:
    """The paper's lifted energy (unscaled) of control points P (n, 8 | 14), evaluated directly from phi and the
    metric (an evaluation independent of the optimizer's residuals). Raises ChartError outside the chart."""
    P = np.asarray(P, dtype=float)
    if representation == "explicit" and objective == "flat":
        return float(np.sum(np.diff(P, axis=0) ** 2))
    metric = ws.geometry(representation, objective).metric
    total = 0.0
    for a, b in itertools.pairwise(P):
        if representation == "explicit":
            qa, qb = ws.explicit.phi(a), ws.explicit.phi(b)
            qm = ws.explicit.try_phi(0.5 * (a + b))
            if qm is None:
                qm = 0.5 * (qa + qb)
        else:
            qa, qb, qm = a, b, 0.5 * (a + b)
        d = qb - qa
        total += float(d @ metric.matrix(qm) @ d)
    return total


__all__ = ["SCPResult", "SCPSettings", "lifted_energy", "singularity_and_gradient", "smooth_explicit",
           "smooth_implicit"]
