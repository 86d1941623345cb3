"""A whole planner edge in one compiled call: level-by-level bisection of the local curve (the chord in u through
phi, or the projected chord in joint space), with the sphere checker's classification of every new state.

Pure functions over arrays (the chart's, the projection's and the sphere checker's argument tuples, see
`kernels.chart.phi_batch`, `kernels.projection.project_batch` and `kernels.spheres.classify_batch`). The
bisection is the planning space's: intervals whose largest joint step exceeds `resolution` (rad) are split at their
parameter midpoint, breadth first, at most `max_depth` levels; so the states, and with the exact checker's answers
for the undecided ones the edge's validity, are those of the Python loop.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from workbench.kernels.chart import phi_frames_state, phi_state
from workbench.kernels.kinematics import joint_transforms_into
from workbench.kernels.projection import _scratch, project_state
from workbench.kernels.spheres import _classify_frames, checker_scratch, hull_scratch, within_box

CHART_FAILED, TOO_DEEP, COLLIDES, OUT_OF_LIMITS, COMPUTED = 0, 1, 2, 3, 4


@nb.njit(cache=True)
def _grow(T, Q, cls, n):
    T2 = np.empty(2 * T.shape[0])
    Q2 = np.empty((2 * Q.shape[0], Q.shape[1]))
    c2 = np.empty(2 * cls.shape[0], dtype=np.int8)
    T2[:n] = T[:n]
    Q2[:n] = Q[:n]
    c2[:n] = cls[:n]
    return T2, Q2, c2


@nb.njit(cache=True)
def _long_intervals(T, Q, left, right, m, resolution):
    """Keep (in place, first k) the m intervals (left, right) whose largest joint step exceeds `resolution`."""
    k = 0
    for i in range(m):
        a, b = left[i], right[i]
        step = 0.0
        for j in range(Q.shape[1]):
            d = abs(Q[b, j] - Q[a, j])
            if d > step:
                step = d
        if step > resolution:
            left[k], right[k] = a, b
            k += 1
    return k


@nb.njit(cache=True)
def _split(left, right, k, n):
    """The next level: split interval i (midpoint state n + i) into (left, mid) and (mid, right), in place."""
    for i in range(k - 1, -1, -1):
        mid = n + i
        a, b = left[i], right[i]
        left[2 * i], right[2 * i] = a, mid
        left[2 * i + 1], right[2 * i + 1] = mid, b


@nb.njit(cache=True)
def _room(T, Q, cls, left, right, n, k):
    """Arrays with room for k more states and 2k intervals (grown by doubling)."""
    while n + k > T.shape[0]:
        T, Q, cls = _grow(T, Q, cls, n)
    if 2 * k > left.shape[0]:
        left2 = np.empty(4 * k, dtype=np.int64)
        right2 = np.empty(4 * k, dtype=np.int64)
        left2[:k] = left[:k]
        right2[:k] = right[:k]
        left, right = left2, right2
    return T, Q, cls, left, right


@nb.njit(cache=True)
def _check(q, framed, q_lo, q_hi, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local,
           box_half, pair_ab, pair_margin, hulls, Tw, W, WB, C, D, placed, PP, S, lam):
    """(status, class) of one state: OUT_OF_LIMITS, COLLIDES (certainly) or COMPUTED with class 1 or 0. `framed`:
    Tw holds q's joint frames already (`chart.phi_frames_state`), else they are computed here."""
    if not within_box(q, q_lo, q_hi):
        return OUT_OF_LIMITS, 0
    if not framed:
        joint_transforms_into(q, placements, parents, Tw)
    c = _classify_frames(Tw, sph_parent, sph_local, body_info, box_parent, box_local, box_half, pair_ab, pair_margin,
                         hulls, W, WB, C, D, placed, PP, S, lam)
    return (COLLIDES if c < 0 else COMPUTED), c


@nb.njit(cache=True)
def _bisect(chart, x, y, qa, qb, resolution, max_depth, check, frames, limits, shoulder, wrist, margin, kin_tcp,
            grasp_inv, proj, q_lo, q_hi, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local,
            box_half, pair_ab, pair_margin, hulls):
    """The bisection of `explicit_edge` (chart True) or `implicit_edge` (chart False); see those."""
    cap = 64
    T = np.empty(cap)
    Q = np.empty((cap, 14))
    cls = np.ones(cap, dtype=np.int8)
    T[0], T[1] = 0.0, 1.0
    Q[0], Q[1] = qa, qb
    n = 2
    Tw, W, WB, C, D, placed = checker_scratch(placements, sph_local, body_info, box_local)
    PP, S, lam = hull_scratch()
    work = np.empty((4, 4, 4))
    sols = np.empty((4, 7))
    pT, pX, pJ, pW, pK, pH, ph, pS = _scratch()
    u = np.empty(x.shape[0])
    if check:
        status, c = _check(qb, False, q_lo, q_hi, placements, parents, sph_parent, sph_local, body_info, box_parent,
                           box_local, box_half, pair_ab, pair_margin, hulls, Tw, W, WB, C, D, placed, PP, S, lam)
        cls[1] = c
        if status != COMPUTED:
            return status, T, Q, cls, n
    left = np.empty(cap, dtype=np.int64)
    right = np.empty(cap, dtype=np.int64)
    left[0], right[0] = 0, 1
    m = 1  # intervals in the current level
    for depth in range(max_depth + 1):
        k = _long_intervals(T, Q, left, right, m, resolution)
        if k == 0:
            return COMPUTED, T, Q, cls, n
        if depth == max_depth:
            return TOO_DEEP, T, Q, cls, n
        T, Q, cls, left, right = _room(T, Q, cls, left, right, n, k)
        for i in range(k):
            t = 0.5 * (T[left[i]] + T[right[i]])
            for j in range(x.shape[0]):
                u[j] = (1.0 - t) * x[j] + t * y[j] if not chart else x[j] + t * (y[j] - x[j])
            if chart:
                ok = phi_frames_state(u, frames, limits, shoulder, wrist, margin, placements, parents, work, sols,
                                      Q[n + i], Tw)
            else:
                ok = project_state(u, placements, parents, kin_tcp, grasp_inv, proj[0], int(proj[1]), proj[2],
                                   proj[3], proj[4], pT, pX, pJ, pW, pK, pH, ph, pS, Q[n + i])[0]
            if not ok:
                return CHART_FAILED, T, Q, cls, n + i
            T[n + i] = t
            if check:  # each state as soon as it exists: after a collision, the level's later states are not made
                # on its joint frames from phi, or from the projection's last (converged) evaluation
                status, c = _check(Q[n + i], True, q_lo, q_hi, placements, parents, sph_parent, sph_local,
                                   body_info, box_parent, box_local, box_half, pair_ab, pair_margin, hulls,
                                   Tw if chart else pT, W, WB, C, D, placed, PP, S, lam)
                cls[n + i] = c
                if status != COMPUTED:
                    return status, T, Q, cls, n + i + 1
        _split(left, right, k, n)
        n += k
        m = 2 * k
    return TOO_DEEP, T, Q, cls, n


@nb.njit(cache=True)
def explicit_edge(x, y, resolution, max_depth, check, frames, limits, shoulder, wrist, margin, q_lo, q_hi,
                  placements, parents, sph_parent, sph_local, body_info, box_parent, box_local, box_half, pair_ab,
                  pair_margin, hulls):
    """The states of the chord x -> y (8,) through phi, bisected until no joint moves more than `resolution` (rad)
    between neighbours; the end configurations qa = phi(x), qb = phi(y) are computed here.

    Returns (status, T (>= K,) parameters in [0, 1] in the order computed, Q (>= K, 14), cls (>= K,) int8, K) with
    the first K rows filled: status COMPUTED when every state exists (and, with `check`, none is outside the joint
    limits or certainly colliding: cls 1 certainly free, 0 for the exact checker); CHART_FAILED (also when x or y
    lies outside the chart: K = 0), TOO_DEEP, OUT_OF_LIMITS or COLLIDES otherwise (with `check`, the end state qb is
    classified too: row 1). Rows 0 and 1 are x and y. With `check` each state is classified as soon as it is
    computed, so after OUT_OF_LIMITS or COLLIDES the failing state is row K - 1 and rows 1..K-1 are the states
    classified; after CHART_FAILED rows 1..K-1 are (the end state and states classified before the failure)."""
    qa = np.empty(14)
    qb = np.empty(14)
    work = np.empty((4, 4, 4))
    sols = np.empty((4, 7))
    if not (phi_state(x, frames, limits, shoulder, wrist, margin, work, sols, qa)
            and phi_state(y, frames, limits, shoulder, wrist, margin, work, sols, qb)):
        return CHART_FAILED, np.empty(0), np.empty((0, 14)), np.empty(0, dtype=np.int8), 0
    none = np.empty((1, 4, 4))
    return _bisect(True, x, y, qa, qb, resolution, max_depth, check, frames, limits, shoulder, wrist, margin, none,
                   none[0], np.zeros(5), q_lo, q_hi, placements, parents, sph_parent, sph_local, body_info,
                   box_parent, box_local, box_half, pair_ab, pair_margin, hulls)


@nb.njit(cache=True)
def implicit_edge(x, y, resolution, max_depth, check, tcp, grasp_inv, proj, q_lo, q_hi, placements, parents,
                  sph_parent, sph_local, body_info, box_parent, box_local, box_half, pair_ab, pair_margin, hulls):
    """As `explicit_edge` for the projected chord between configurations x, y (14,) on Q: each state the damped
    Newton projection (`project_state`, settings proj = (tolerance, max_iterations, damping, max_step,
    max_displacement)) of (1 - t) x + t y, which must converge (else CHART_FAILED)."""
    frames = np.empty((3, 4, 4))
    limits = np.empty((4, 7))
    return _bisect(False, x, y, x, y, resolution, max_depth, check, frames, limits, 1, 1, 0.0, tcp, grasp_inv,
                   proj, q_lo, q_hi, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local,
                   box_half, pair_ab, pair_margin, hulls)
