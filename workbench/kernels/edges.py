"""A whole explicit-chart edge in one compiled call: level-by-level bisection of the chord in u through phi, with
the sphere checker's classification of every new state.

Pure functions over arrays (the chart's and the sphere checker's argument tuples, see `kernels.chart.phi_batch` and
`kernels.spheres.classify_batch`). The bisection is the planning space's: intervals whose largest joint step exceeds
`resolution` (rad) are split at their parameter midpoint, breadth first, at most `max_depth` levels; so the states,
and with the exact checker's answers for the undecided ones the edge's validity, are those of the Python loop.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from workbench.kernels.chart import phi_state
from workbench.kernels.spheres import _classify, within_box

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
def explicit_edge(x, y, qa, qb, resolution, max_depth, check, frames, limits, shoulder, wrist, margin, q_lo, q_hi,
                  placements, parents, sph_parent, sph_local, body_info, box_parent, box_local, box_half, pair_ab,
                  pair_margin, slack):
    """The states of the chord x -> y (8,) through phi between their configurations qa, qb (14,), bisected until
    no joint moves more than `resolution` (rad) between neighbours.

    Returns (status, T (>= K,) parameters in [0, 1] in the order computed, Q (>= K, 14), cls (>= K,) int8, K) with
    the first K rows filled: status COMPUTED when every state exists (and, with `check`, none is outside the joint limits or
    certainly colliding: cls 1 certainly free, 0 for the exact checker); CHART_FAILED, TOO_DEEP, OUT_OF_LIMITS or
    COLLIDES otherwise (with `check`, the end state qb is classified too: row 1). Rows 0 and 1 are x and y."""
    cap = 64
    T = np.empty(cap)
    Q = np.empty((cap, 14))
    cls = np.ones(cap, dtype=np.int8)
    T[0], T[1] = 0.0, 1.0
    Q[0], Q[1] = qa, qb
    n = 2
    Jn = placements.shape[0]
    Tw = np.empty((Jn, 4, 4))
    W = np.empty((sph_parent.shape[0], 4))
    WB = np.empty((box_parent.shape[0], 3, 4))
    C = np.empty((3, 3))
    D = np.empty(3)
    placed = np.empty(body_info.shape[0], dtype=np.bool_)
    work = np.empty((4, 4, 4))
    sols = np.empty((4, 7))
    u = np.empty(8)
    if check:
        if not within_box(qb, q_lo, q_hi):
            return OUT_OF_LIMITS, T, Q, cls, n
        cls[1] = _classify(qb, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local,
                           box_half, pair_ab, pair_margin, slack, Tw, W, WB, C, D, placed)
        if cls[1] < 0:
            return COLLIDES, T, Q, cls, n
    left = np.empty(cap, dtype=np.int64)
    right = np.empty(cap, dtype=np.int64)
    left[0], right[0] = 0, 1
    m = 1  # intervals in the current level
    for depth in range(max_depth + 1):
        # keep the intervals still too long
        k = 0
        for i in range(m):
            a, b = left[i], right[i]
            step = 0.0
            for j in range(14):
                d = abs(Q[b, j] - Q[a, j])
                if d > step:
                    step = d
            if step > resolution:
                left[k], right[k] = a, b
                k += 1
        if k == 0:
            return COMPUTED, T, Q, cls, n
        if depth == max_depth:
            return TOO_DEEP, T, Q, cls, n
        while n + k > T.shape[0]:
            T, Q, cls = _grow(T, Q, cls, n)
        if 2 * k > left.shape[0]:
            left2 = np.empty(4 * k, dtype=np.int64)
            right2 = np.empty(4 * k, dtype=np.int64)
            left2[:k] = left[:k]
            right2[:k] = right[:k]
            left, right = left2, right2
        for i in range(k):
            t = 0.5 * (T[left[i]] + T[right[i]])
            for j in range(8):
                u[j] = x[j] + t * (y[j] - x[j])
            if not phi_state(u, frames, limits, shoulder, wrist, margin, work, sols, Q[n + i]):
                return CHART_FAILED, T, Q, cls, n + i
            T[n + i] = t
        if check:
            for i in range(k):
                q = Q[n + i]
                if not within_box(q, q_lo, q_hi):
                    return OUT_OF_LIMITS, T, Q, cls, n + k
                c = _classify(q, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local,
                              box_half, pair_ab, pair_margin, slack, Tw, W, WB, C, D, placed)
                cls[n + i] = c
                if c < 0:
                    return COLLIDES, T, Q, cls, n + k
        # the next level: each split interval becomes (left, mid) and (mid, right)
        for i in range(k - 1, -1, -1):
            mid = n + i
            a, b = left[i], right[i]
            left[2 * i], right[2 * i] = a, mid
            left[2 * i + 1], right[2 * i + 1] = mid, b
        n += k
        m = 2 * k
    return TOO_DEEP, T, Q, cls, n
