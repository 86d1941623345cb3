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

Modules: `settings` (SCPSettings, SCPResult), `evaluation` (the linearization records), `problems` (the explicit and
implicit problems, the lifted energy), `qp` (the trust-region QP in Clarabel), `loop` (the SCP iteration: solve),
`selection` (which iterate is returned: select); this module holds the entry points.

Units: radians (joints, chart parameters), metres (distances), the objective is dimensionless (seed spline = 1).
Frames: world frame for every witness point, normal and Jacobian. Deterministic: no randomness.
"""

from __future__ import annotations

import math
import time

import numpy as np

from workbench.errors import WorkbenchError
from workbench.geometry.names import check_pair, metrics_for
from workbench.smoothing.bspline import arclength_parameter, basis_matrix
from workbench.smoothing.loop import Counters, SCPLoop
from workbench.smoothing.problems import ExplicitProblem, ImplicitProblem, Problem
from workbench.smoothing.selection import Choice, select
from workbench.smoothing.settings import SCPResult, SCPSettings
from workbench.workspace import Workspace

EXPLICIT_OBJECTIVES = metrics_for("explicit")
IMPLICIT_OBJECTIVES = metrics_for("implicit")
SMOOTHING_PROBLEMS = {"explicit": ExplicitProblem, "implicit": ImplicitProblem}  # the problem of each representation


def smooth(ws: Workspace, representation: str, path: np.ndarray, objective: str = "euclidean",
           settings: SCPSettings | None = None) -> SCPResult:
    """Smooth a valid path (N, point_dim) in `representation`'s planning coordinates under `objective` (a metric
    of that representation): `smooth_explicit` or `smooth_implicit`. The returned path is in the same coordinates."""
    check_pair(representation, objective)
    settings = settings or SCPSettings()
    problem = SMOOTHING_PROBLEMS[representation](ws, objective, settings)
    return _smooth(problem, np.asarray(path, dtype=float), settings)


def smooth_explicit(ws: Workspace, U_seed: np.ndarray, objective: str = "euclidean",
                    settings: SCPSettings | None = None) -> SCPResult:
    """Smooth a valid explicit path U_seed (N, 8) of chart parameters (rad) under `objective` ('flat' |
    'euclidean' | 'kinetic'). Returns an SCPResult whose `path` (n_output, 8) passes `verify_path(ws.explicit,
    ws.collision, path)`, or the seed itself (status 'seed') when no valid spline was found."""
    if objective not in EXPLICIT_OBJECTIVES:
        raise WorkbenchError(f"objective must be one of {', '.join(EXPLICIT_OBJECTIVES)}, got {objective!r}")
    settings = settings or SCPSettings()
    return _smooth(ExplicitProblem(ws, objective, settings), U_seed, settings)


def smooth_implicit(ws: Workspace, Q_seed: np.ndarray, objective: str = "euclidean",
                    settings: SCPSettings | None = None) -> SCPResult:
    """Smooth a valid implicit path Q_seed (N, 14) of configurations (rad) on the grasp manifold under `objective`
    ('euclidean' | 'kinetic'). The spline lives in joint space; its returned samples (n_output, 14) are projected
    onto the manifold (|h| <= 1e-12) and pass `verify_path(ws.implicit, ws.collision, path)`, or the seed itself is
    returned (status 'seed')."""
    if objective not in IMPLICIT_OBJECTIVES:
        raise WorkbenchError(f"objective must be one of {', '.join(IMPLICIT_OBJECTIVES)} for the implicit "
                             f"representation, got {objective!r}")
    settings = settings or SCPSettings()
    return _smooth(ImplicitProblem(ws, objective, settings), Q_seed, settings)


def _seed_control_points(seed: np.ndarray, n: int) -> np.ndarray:
    """The paper's initial guess P_i = gamma_0(i / (n - 1)) (n, d) on the seed (N, d), parameterized by its own
    arclength."""
    s_seed = arclength_parameter(seed)
    s = np.linspace(0.0, 1.0, n)
    P = np.stack([np.interp(s, s_seed, seed[:, k]) for k in range(seed.shape[1])], axis=1)
    P[0], P[-1] = seed[0], seed[-1]
    return P


def _smooth(problem: Problem, seed: np.ndarray, settings: SCPSettings) -> SCPResult:
    """Solve from the seed's spline, then select the returned iterate; the seed itself when nothing valid is found."""
    clock = time.perf_counter(), time.process_time()
    s = settings
    seed = np.asarray(seed, dtype=float)
    if seed.ndim != 2 or seed.shape[1] != problem.dim or len(seed) < 2:
        raise WorkbenchError(f"the seed must be an (N >= 2, {problem.dim}) array for the {problem.representation} "
                             f"smoother, got shape {seed.shape}")
    if s.n_ctrl < 4 or s.n_samples < 1:
        raise WorkbenchError("SCPSettings needs n_ctrl >= 4 and n_samples >= 1")
    loop = SCPLoop(problem, s)
    P0 = _seed_control_points(seed, s.n_ctrl)
    P0[1:-1] = np.clip(P0[1:-1], problem.lower, problem.upper)
    params = np.linspace(0.0, 1.0, s.n_samples + 2)[1:-1]
    ok = problem.sample_ok(np.asarray(basis_matrix(params, s.n_ctrl) @ P0))
    deferred, params = params[~ok], params[ok]
    problem.start(np.asarray(basis_matrix(params, s.n_ctrl) @ P0))
    ev = loop.evaluate(P0, params)
    if ev is None:
        return _result(problem, seed, Choice(None, None, "seed", "the seed's spline cannot be evaluated (a control "
                                             "point is outside the chart); returned the seed unchanged"),
                       math.nan, Counters(), 0, clock)
    E0 = ev.energy
    if not E0 > 0.0:
        return _result(problem, seed, Choice(None, None, "seed", "the seed has zero energy (start equals goal); "
                                             "returned it unchanged"), E0, Counters(), 0, clock)
    solved = loop.solve(ev, params, deferred, 1.0 / E0)
    return _result(problem, seed, select(loop, solved, E0), E0, solved.counters, solved.rounds, clock)


def _result(problem: Problem, seed: np.ndarray, choice: Choice, seed_energy: float, st: Counters, rounds: int,
            clock: tuple[float, float]) -> SCPResult:
    """The SCPResult of `choice` (the seed itself when it has no evaluation); clock = (perf_counter, process_time)
    at the start of the call."""
    ev = choice.evaluation
    if ev is None:
        path, ctrl, objective, max_violation, verified = seed.copy(), None, 1.0, 0.0, False
    else:
        path, ctrl, objective = choice.path, ev.P.copy(), ev.energy / seed_energy
        max_violation, verified = ev.max_violation, True
    return SCPResult(path, ctrl, objective, seed_energy, st.qps, time.perf_counter() - clock[0], choice.status,
                     choice.message, rounds, problem.representation, problem.objective, st.accepted, max_violation,
                     verified, list(st.merits), st.solves, time.process_time() - clock[1], st.trace)


__all__ = ["smooth_explicit", "smooth_implicit"]
