"""The path objective's value and gradient in one compiled call per representation (`PathObjective.value_and_gradient`:
`workbench.planning.path_objective` states the objective and its variables).

Explicit (`explicit_objective`): for offsets z (n, 8) of the interior of an anchor path U (n + 2, 8) of chart points,
the vertices u_i = U[i + 1] + z_i, their configurations q_i = phi(u_i) and J_i = Dphi(q_i) (`kernels.chart`), and the
chord midpoints of consecutive chart points through phi. Implicit (`implicit_objective`): for offsets z (n, 8) of the
interior of an anchor path (n + 2, 14) on Q with tangent bases B_i (14, 8), the vertices q_i = Pi(a_i + B_i z_i) by
the damped Newton projection (`kernels.projection.project_state`), J_i = P(q_i) B_i with the tangent projector
P = I - H^T (H H^T)^-1 H at q_i, and the joint chords' midpoints.

Both: the validity of every q_i as the planner's checker decides it: the joint box, then collision, decided on the
clearance penalty's own GJK bounds (`kernels.clearance.penalty_frames_batch`: free when every exact pair is farther
than its margin plus `tolerance`, colliding when one is closer than its margin minus it, as the sphere checker's
`classify` decides on its hulls), and by the exact checker installed with `kernels.greedy.exact_checker` for a
vertex left between; the discrete energy sum_k d_k^T G_k d_k / E_0 over the steps d_k of the lifted path
(configurations, or the chart points themselves for the flat metric); the joint-limit penalty of every q_i; the
clearance penalty of the vertices and the midpoints, carried to the offsets through J_i. The vertices' joint frames
are computed once (by phi, or by the constraint's evaluation at q_i) and serve Dphi, the gate and GJK.

Status OK (value and gradient returned), INVALID (a vertex or midpoint outside the chart, a projection that fails, a
vertex out of the joint box or in collision: the objective's None) or TOUCHING (a gated pair of the clearance penalty
touches or overlaps, where the compiled GJK has no witness: the caller evaluates the objective in numpy, which asks
coal there).

Arguments shared by both after the representation's own: G (n + 1, 14, 14) the metric of each step, or (0, 14, 14)
for the identity (Euclidean); energy0 the anchor's energy; q_lo, q_hi (14,) the joint box; joint_buffer (rad) and
weight (one penalty row at gap 1 costs `weight`); `tolerance` (m), the checker's MARGIN_TOLERANCE
(`workbench.spheres`), and `exact` (ask the installed exact checker for undecided states; without it they are
invalid); `penalty`, the clearance penalty's arguments after S, TS, decided and tolerance (`penalty_frames_batch`:
the gate's members and arrays, the exact pairs' geometries and parent joints, the vertex sets, the planner checker's
margins of the exact pairs, buffer (m) and GJK iterations) as a tuple.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from workbench.kernels.chart import dphi_frames, dphi_scratch, dphi_state, lu_solve_into, phi_frames_state, phi_state
from workbench.kernels.clearance import COLLIDING as PAIR_COLLIDING
from workbench.kernels.clearance import TOUCHING as PAIR_TOUCHING
from workbench.kernels.clearance import penalty_frames_batch
from workbench.kernels.greedy import _decided_free
from workbench.kernels.projection import _scratch, constraint_state, project_state
from workbench.kernels.spheres import within_box

OK, INVALID, TOUCHING = 0, 1, 2


@nb.njit(cache=True)
def _within_joint_box(S, n, q_lo, q_hi):
    """Whether every configuration S[:n] lies in the joint box [q_lo, q_hi] (rad)."""
    for i in range(n):  # noqa: SIM110 - a loop: numba compiles no generator into all()
        if not within_box(S[i], q_lo, q_hi):
            return False
    return True


@nb.njit(cache=True)
def _undecided_free(S, cls, exact):
    """Whether each configuration S[i] of class cls[i] == 0 (left to the exact checker by `penalty_frames_batch`) is
    free under the installed exact checker, in order (without one, `exact` False: not free)."""
    for i in range(cls.shape[0]):  # noqa: SIM110 - a loop: numba compiles no generator into all()
        if cls[i] == 0 and not _decided_free(S[i], 0, exact):
            return False
    return True


@nb.njit(cache=True)
def _penalty_and_validity(S, TS, n, tolerance, exact, penalty):
    """(status, total, GS): the clearance penalty of S (`penalty_frames_batch`, the first len(TS) frames given) and
    the vertices' validity, decided on its GJK bounds: INVALID when a vertex S[:n] is certainly in collision or, left
    undecided, not free under the exact checker; TOUCHING when a gated pair touches (the numpy path decides); else
    OK."""
    status, total, GS, cls = penalty_frames_batch(S, TS, n, tolerance, *penalty)
    if status == PAIR_COLLIDING:
        return INVALID, total, GS
    if status == PAIR_TOUCHING:
        return TOUCHING, total, GS
    return (OK if _undecided_free(S, cls, exact) else INVALID), total, GS


@nb.njit(cache=True)
def _energy_and_joint_limits(V, first, last, G, energy0, flat, S, JQ, q_lo, q_hi, joint_buffer, weight, grad):
    """The energy of the lifted path (first, V[0..n-1], last) (V the chart points when `flat`, else the
    configurations) plus the joint-limit penalty of the configurations S[:n]; their gradients in the offsets added to
    grad (n, 8) through JQ (n, 14, 8) (and the identity when `flat`). Returns the value."""
    n = grad.shape[0]
    dim = V.shape[1]
    GD = np.empty((n + 1, dim))
    d = np.empty(dim)
    f = 0.0
    for k in range(n + 1):
        for c in range(dim):
            a = first[c] if k == 0 else V[k - 1, c]
            b = last[c] if k == n else V[k, c]
            d[c] = b - a
        for r in range(dim):
            if G.shape[0] == 0:
                GD[k, r] = d[r]
            else:
                s = 0.0
                for c in range(dim):
                    s += G[k, r, c] * d[c]
                GD[k, r] = s
            f += d[r] * GD[k, r]
    f /= energy0
    scale = 2.0 / energy0
    for i in range(n):
        for r in range(dim):
            g = scale * (GD[i, r] - GD[i + 1, r])
            if flat:
                grad[i, r] += g
            else:
                for c in range(8):
                    grad[i, c] += JQ[i, r, c] * g
    joint_scale = 2.0 * weight / joint_buffer
    for i in range(n):
        for j in range(14):
            below = (q_lo[j] + joint_buffer - S[i, j]) / joint_buffer
            above = (S[i, j] - q_hi[j] + joint_buffer) / joint_buffer
            below = below if below > 0.0 else 0.0
            above = above if above > 0.0 else 0.0
            f += weight * (below * below + above * above)
            g = joint_scale * (above - below)
            if g != 0.0:
                for c in range(8):
                    grad[i, c] += JQ[i, j, c] * g
    return f


@nb.njit(cache=True)
def _add_vertex_clearance(GS, JQ, weight, grad):
    """grad_i += weight JQ_i^T GS_i for the vertices' clearance gradients GS[:n] (in their q)."""
    n = grad.shape[0]
    for i in range(n):
        for j in range(14):
            g = weight * GS[i, j]
            if g != 0.0:
                for c in range(8):
                    grad[i, c] += JQ[i, j, c] * g


@nb.njit(cache=True)
def explicit_objective(z, anchor, lifted_first, lifted_last, flat, chart, dphi, G, energy0, q_lo, q_hi, joint_buffer,
                       weight, tolerance, exact, penalty):
    """(status, f, gradient (n, 8)) at offsets z (n, 8) of the interior of the chart path anchor (n + 2, 8).
    lifted_first, lifted_last: the lifted path's end points (configurations (14,), or chart points (8,) when
    `flat`); chart: phi's arguments after u (`phi_state`: frames, limits, shoulder, wrist, margin), dphi: Dphi's
    after q (`dphi_state`: placements, parents, tcp, ad_grasp_inv), as tuples; then the shared ones. The vertices'
    phi and Dphi share their joint frames (`phi_frames_state`, `dphi_frames`)."""
    n = z.shape[0]
    grad = np.zeros((n, 8))
    X = np.empty((n, 8))
    S = np.empty((2 * n + 1, 14))  # the vertices' configurations, then the n + 1 midpoints'
    JQ = np.empty((n, 14, 8))
    TS = np.empty((n, dphi[0].shape[0], 4, 4))  # the vertices' joint frames, for Dphi, validity and the penalty
    work = np.empty((4, 4, 4))
    sols = np.empty((4, 7))
    T, XT, J, A, rhs = dphi_scratch()
    for i in range(n):
        for c in range(8):
            X[i, c] = anchor[i + 1, c] + z[i, c]
        if not phi_frames_state(X[i], *chart, dphi[0], dphi[1], work, sols, S[i], TS[i]):
            return INVALID, 0.0, grad
        if not dphi_frames(TS[i], dphi[2], dphi[3], XT, J, A, rhs, JQ[i]):
            JQ[i, :, :] = np.nan  # as `dphi_batch`: J6 exactly singular
    if not _within_joint_box(S, n, q_lo, q_hi):
        return INVALID, 0.0, grad
    f = _energy_and_joint_limits(X if flat else S[:n], lifted_first, lifted_last, G, energy0, flat, S, JQ, q_lo,
                                 q_hi, joint_buffer, weight, grad)
    m = np.empty(8)
    for k in range(n + 1):  # the chord midpoints of consecutive chart points (anchor[0], vertices, anchor[-1])
        for c in range(8):
            a = anchor[0, c] if k == 0 else X[k - 1, c]
            b = anchor[n + 1, c] if k == n else X[k, c]
            m[c] = 0.5 * (a + b)
        if not phi_state(m, *chart, work, sols, S[n + k]):
            return INVALID, 0.0, grad
    status, total, GS = _penalty_and_validity(S, TS, n, tolerance, exact, penalty)
    if status != OK:
        return status, 0.0, grad
    if total == 0.0:
        return OK, f, grad
    _add_vertex_clearance(GS, JQ, weight, grad)
    DM = np.empty((14, 8))
    end = np.empty(8)
    for k in range(n + 1):
        near = False
        for j in range(14):
            if GS[n + k, j] != 0.0:
                near = True
        if not near:
            continue
        if not dphi_state(S[n + k], *dphi, T, XT, J, A, rhs, DM):
            DM[:, :] = np.nan
        for c in range(8):  # d penalty / d(either end) = Dphi(m_k)^T g / 2: chart points k and k + 1
            s = 0.0
            for j in range(14):
                s += DM[j, c] * GS[n + k, j]
            end[c] = 0.5 * weight * s
        for c in range(8):
            if k >= 1:
                grad[k - 1, c] += end[c]
            if k < n:
                grad[k, c] += end[c]
    return OK, f + weight * total, grad


@nb.njit(cache=True)
def implicit_objective(z, anchor, bases, constraint, projection, residual_max, G, energy0, q_lo, q_hi, joint_buffer,
                       weight, tolerance, exact, penalty):
    """(status, f, gradient (n, 8)) at offsets z (n, 8) of the interior of the path anchor (n + 2, 14) on Q, with
    bases (n, 14, 8) the anchor vertices' tangent bases; constraint: the constraint's arguments after q
    (`constraint_state`, `project_state`: placements, parents, tcp, grasp_inv) as a tuple, `projection` the
    projection's settings (tolerance, max_iterations, damping, max_step, max_displacement) and residual_max the
    largest residual max |h| a vertex may keep; then the shared arguments."""
    n = z.shape[0]
    grad = np.zeros((n, 8))
    S = np.empty((2 * n + 1, 14))  # the vertices' configurations, then the n + 1 midpoints'
    JQ = np.empty((n, 14, 8))
    TS = np.empty((n, constraint[0].shape[0], 4, 4))  # the vertices' joint frames, for validity and the penalty
    pT, pX, pJ, pW, pK, pH, ph, pS = _scratch()
    L = np.empty((6, 6))
    H = np.empty((6, 14))
    HB = np.empty((6, 8))
    A = np.empty((6, 6))
    r = np.empty(14)
    for i in range(n):
        for j in range(14):
            s = anchor[i + 1, j]
            for c in range(8):
                s += bases[i, j, c] * z[i, c]
            r[j] = s
        ok, _, residual = project_state(r, *constraint, projection[0], int(projection[1]), projection[2],
                                        projection[3], projection[4], pT, pX, pJ, pW, pK, pH, ph, pS, S[i])
        if not (ok and residual <= residual_max):
            return INVALID, 0.0, grad
        # J_i = B_i - H^T (H H^T)^-1 H B_i, H the constraint's Jacobian at the vertex
        constraint_state(S[i], *constraint, True, False, TS[i], pX, pJ, pW, L, pK, ph, H)  # TS[i]: S[i]'s frames
        for a in range(6):
            for c in range(8):
                s = 0.0
                for j in range(14):
                    s += H[a, j] * bases[i, j, c]
                HB[a, c] = s
            for b in range(6):
                s = 0.0
                for j in range(14):
                    s += H[a, j] * H[b, j]
                A[a, b] = s
        if not lu_solve_into(A, HB):
            return INVALID, 0.0, grad
        for j in range(14):
            for c in range(8):
                s = bases[i, j, c]
                for a in range(6):
                    s -= H[a, j] * HB[a, c]
                JQ[i, j, c] = s
    if not _within_joint_box(S, n, q_lo, q_hi):
        return INVALID, 0.0, grad
    f = _energy_and_joint_limits(S[:n], anchor[0], anchor[n + 1], G, energy0, False, S, JQ, q_lo, q_hi,
                                 joint_buffer, weight, grad)
    for k in range(n + 1):  # the joint chords' midpoints
        for j in range(14):
            a = anchor[0, j] if k == 0 else S[k - 1, j]
            b = anchor[n + 1, j] if k == n else S[k, j]
            S[n + k, j] = 0.5 * (a + b)
    status, total, GS = _penalty_and_validity(S, TS, n, tolerance, exact, penalty)
    if status != OK:
        return status, 0.0, grad
    if total == 0.0:
        return OK, f, grad
    both = np.empty(14)
    for i in range(n):  # vertex i's own rows, and half of those of the midpoints on either side (k = i, i + 1)
        for j in range(14):
            both[j] = GS[i, j] + 0.5 * (GS[n + i, j] + GS[n + i + 1, j])
        for j in range(14):
            g = weight * both[j]
            if g != 0.0:
                for c in range(8):
                    grad[i, c] += JQ[i, j, c] * g
    return OK, f + weight * total, grad
