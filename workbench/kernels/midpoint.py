"""The explicit chart's midpoint distance, compiled with numba: c(u, v) = |Dphi(m) (v - u)|_G(phi(m)) at the chord
midpoint m = (u + v) / 2, G the identity (Euclidean) or the mass matrix (kinetic-energy) at phi(m).

One call per batch of pairs (`chart_distances_batch`; `chart_distance_pair` for one) runs phi with its joint frames
(`chart.phi_frames_state`), Dphi on those frames (`chart.dphi_frames`) and, for the kinetic-energy metric, M
(`dynamics.metric_norm`) at each midpoint.
Arguments: the chart's (frames, limits, shoulder, wrist, margin: `ExplicitManifold.kernel_args`), the kinematics
(placements, parents, tcp) and ad_grasp_inv of Dphi, then kinetic (bool) and the bodies (mass, com, inertia,
armature: `BimanualPanda.inertia_arrays`; unread when not kinetic).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from workbench.kernels.chart import dphi_frames, phi_frames_state, phi_state
from workbench.kernels.dynamics import metric_norm


@nb.njit(cache=True)
def chart_distance_scratch():
    """The scratch of `chart_distance_pair`: m, d (8,), q, Dd (14,), D (14, 8), G (14, 14), work (4, 4, 4),
    sols (4, 7), T (14, 4, 4), X (2, 4, 4), J (2, 6, 7), A (6, 6), rhs (6, 8), composite (14, 13), in one buffer."""
    buf = np.empty(8 + 8 + 14 + 14 + 112 + 196 + 64 + 28 + 224 + 32 + 84 + 36 + 48 + 182)
    return (buf[0:8], buf[8:16], buf[16:30], buf[30:44], buf[44:156].reshape((14, 8)),
            buf[156:352].reshape((14, 14)), buf[352:416].reshape((4, 4, 4)), buf[416:444].reshape((4, 7)),
            buf[444:668].reshape((14, 4, 4)), buf[668:700].reshape((2, 4, 4)), buf[700:784].reshape((2, 6, 7)),
            buf[784:820].reshape((6, 6)), buf[820:868].reshape((6, 8)), buf[868:1050].reshape((14, 13)))


@nb.njit(cache=True)
def chart_distance_pair(u: np.ndarray, v: np.ndarray, frames: np.ndarray, limits: np.ndarray, shoulder: int,
                        wrist: int, margin: float, placements: np.ndarray, parents: np.ndarray, tcp: np.ndarray,
                        ad_grasp_inv: np.ndarray, kinetic: bool, mass: np.ndarray, com: np.ndarray,
                        inertia: np.ndarray, armature: np.ndarray, scratch: tuple) -> float:
    """The midpoint distance of one pair u, v (8,) rad: inf where phi(m) does not exist, NaN where the follower's J6
    is exactly singular at phi(m). Arguments as `chart_distances_batch`'s, scratch `chart_distance_scratch()`."""
    m, d, q, Dd, D, G, work, sols, T, X, J, A, rhs, composite = scratch
    for i in range(8):
        m[i] = 0.5 * (u[i] + v[i])
        d[i] = v[i] - u[i]
    if not phi_frames_state(m, frames, limits, shoulder, wrist, margin, placements, parents, work, sols, q, T):
        return np.inf
    if not dphi_frames(T, tcp, ad_grasp_inv, X, J, A, rhs, D):
        return np.nan
    for r in range(14):
        s = 0.0
        for c in range(8):
            s += D[r, c] * d[c]
        Dd[r] = s
    return metric_norm(q, Dd, kinetic, placements, parents, mass, com, inertia, armature, T, composite, G, True)


@nb.njit(cache=True)
def chart_distances_batch(U: np.ndarray, V: np.ndarray, frames: np.ndarray, limits: np.ndarray, shoulder: int,
                          wrist: int, margin: float, placements: np.ndarray, parents: np.ndarray, tcp: np.ndarray,
                          ad_grasp_inv: np.ndarray, kinetic: bool, mass: np.ndarray, com: np.ndarray,
                          inertia: np.ndarray, armature: np.ndarray) -> tuple[np.ndarray, int]:
    """Midpoint distances (N,) of the pairs of rows of U, V (N, 8) rad, inf where phi(m) does not exist and NaN where
    the follower's J6 is exactly singular at phi(m) (the caller falls back to LAPACK there), and the number of
    those NaN rows."""
    n = U.shape[0]
    out = np.empty(n)
    singular = 0
    scratch = chart_distance_scratch()
    for k in range(n):
        out[k] = chart_distance_pair(U[k], V[k], frames, limits, shoulder, wrist, margin, placements, parents, tcp,
                                     ad_grasp_inv, kinetic, mass, com, inertia, armature, scratch)
        if np.isnan(out[k]):
            singular += 1
    return out, singular


CURVE_MEASURED, CURVE_OUTSIDE, CURVE_OVER = 0, 1, 2  # chart_curve_costs' status of a curve


@nb.njit(cache=True)
def chart_curve_costs(X: np.ndarray, Y: np.ndarray, step: float, budgets: np.ndarray, frames: np.ndarray,
                      limits: np.ndarray, shoulder: int, wrist: int, margin: float, placements: np.ndarray,
                      parents: np.ndarray, tcp: np.ndarray, ad_grasp_inv: np.ndarray, kinetic: bool, mass: np.ndarray,
                      com: np.ndarray, inertia: np.ndarray, armature: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """The sub-step midpoint distances of the chords X[k] -> Y[k] (K, 8) rad in the chart, each cut into
    m_k = max(1, ceil(max_i |Y[k, i] - X[k, i]| / step)) equal steps whose inner points X[k] + (Y[k] - X[k]) (i / m_k)
    must lie in the chart (phi exists there), with the same arithmetic as `workbench.planning.postprocess`'s numpy
    (so the same values bit for bit). A curve stops at its first inner point outside the chart (CURVE_OUTSIDE), or
    once the running sum of its costs exceeds budgets[k] (1 + 1e-12) (CURVE_OVER): far beyond the rounding in which
    any order of summing all its costs could differ, so its whole length exceeds budgets[k] (inf: no budget).

    Returns (costs (sum m_k,), the curves' steps concatenated in order (0 after a stop), m (K,) int64, status
    (K,) int8, the number of costs computed, the number of NaN costs: the follower's J6 exactly singular at a
    midpoint, where the caller computes that step's distance itself). Chart and metric arguments after `budgets`
    as `chart_distances_batch`'s."""
    K, dim = X.shape
    m = np.empty(K, dtype=np.int64)
    for k in range(K):
        widest = 0.0
        for c in range(dim):
            widest = max(widest, abs(Y[k, c] - X[k, c]))
        m[k] = max(1, int(np.ceil(widest / step)))
    costs = np.zeros(int(np.sum(m)))
    status = np.zeros(K, dtype=np.int8)
    scratch = chart_distance_scratch()
    work = np.empty((4, 4, 4))
    sols = np.empty((4, 7))
    q = np.empty(14)
    a = np.empty(dim)
    b = np.empty(dim)
    computed, singular, at = 0, 0, 0
    for k in range(K):
        n = m[k]
        limit = budgets[k] + abs(budgets[k]) * 1e-12
        a[:] = X[k]
        total = 0.0
        for i in range(1, n + 1):
            if i == n:
                b[:] = Y[k]
            else:
                t = i / n
                for c in range(dim):
                    b[c] = X[k, c] + (Y[k, c] - X[k, c]) * t
                if not phi_state(b, frames, limits, shoulder, wrist, margin, work, sols, q):
                    status[k] = CURVE_OUTSIDE
                    break
            c_ab = chart_distance_pair(a, b, frames, limits, shoulder, wrist, margin, placements, parents, tcp,
                                       ad_grasp_inv, kinetic, mass, com, inertia, armature, scratch)
            costs[at + i - 1] = c_ab
            computed += 1
            if np.isnan(c_ab):
                singular += 1
            total += c_ab
            if total > limit:
                status[k] = CURVE_OVER
                break
            a[:] = b
        at += n
    return costs, m, status, computed, singular
