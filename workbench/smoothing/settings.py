"""Settings and result of the SCP smoother (`workbench.smoothing.scp`).

`SCPSettings` holds every knob (spline, sampling, constraint margins, trust region, penalty, dense check); `SCPResult`
is what one smoothing run returns. Units: metres for distances, radians for joint quantities and chart parameters,
seconds for times; the objective is dimensionless (the seed's spline costs 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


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
