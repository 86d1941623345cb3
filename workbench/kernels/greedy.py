"""The greedy phase of G-RRT* in one compiled call: bidirectional RRT-Connect growth until the two trees meet (the
planner's loop before its first solution, `workbench.planning.grrt`), on the explicit chart (`chart` True: points
u (8,), chords through phi) or on Q (`chart` False: points q (14,), joint-box samples and steps projected onto Q).

Validity is the planner's: the fast checker (`kernels.spheres`: spheres, then GJK bounds on the hulls) decides
"certainly free" and "certainly colliding", and a state it leaves undecided goes to the exact checker the caller
installs with `exact_checker` (coal, called back from the compiled loop through numba's object mode, a few microseconds
per call), in the order the Python loop asks. Without one (`exact=False`) an undecided state counts as invalid: then
every node and edge is certainly collision-free without any exact check.

The random choices come in as arrays the caller draws from its seeded generator: `coins` (one uniform per
iteration, for the goal bias) and `samples` (box samples of u or q, consumed in order; kept when phi exists there,
or projected onto Q and kept when the projection converges within the joint box). Steering, nearest nodes (under
the typical metric's factor), the local curve's bisection and the growth order are the planning space's. The
arguments after the trees are the chart's (`kernels.chart.phi_state`), the projection's (tcp, grasp_inv, the
settings of steps and edges and those of samples, each (tolerance, max_iterations, damping, max_step,
max_displacement), and the largest residual a step may keep), the joint box and the sphere checker's
(`kernels.spheres.classify_batch`); the representation not planned on gets placeholders.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from workbench.kernels.chart import phi_state, within_reach
from workbench.kernels.edges import COMPUTED, _bisect, _check
from workbench.kernels.projection import _scratch, project_state
from workbench.kernels.spheres import checker_scratch, hull_scratch, within_box

CONNECTED, ITERATIONS_DONE, SAMPLES_USED, TREE_FULL = 0, 1, 2, 3
_EXACT: list = [None]  # the exact checker of undecided states, q (14,) -> bool: see `exact_checker`


class installed:  # noqa: N801 - used as a context manager, like a function
    """`with installed(slot, f):` puts f in slot[0] (a one-item list that a compiled loop calls back through numba's
    object mode) for the block, and the previous occupant back after it."""

    def __init__(self, slot: list, value) -> None:
        self.slot, self.value = slot, value

    def __enter__(self) -> None:
        self.previous, self.slot[0] = self.slot[0], self.value

    def __exit__(self, *exc) -> None:
        self.slot[0] = self.previous


def exact_checker(free) -> installed:
    """`with exact_checker(free):` installs free(q (14,)) -> bool as the answer for undecided states while the
    compiled greedy phase runs in this thread (the planner runs one at a time per process)."""
    return installed(_EXACT, free)


def _exact_free(q: np.ndarray) -> bool:
    return bool(_EXACT[0](np.ascontiguousarray(q)))


@nb.njit(cache=True)
def _decided_free(q, c, exact):
    """A classified state's validity: class 1 free, -1 not, 0 the exact checker's answer (invalid without one)."""
    if c != 0:
        return c == 1
    if not exact:
        return False
    with nb.objmode(ok="boolean"):
        ok = _exact_free(q)
    return ok


@nb.njit(cache=True)
def whiten(x, typical, out):
    """out = x typical (row vector times the typical metric's factor)."""
    dim = x.shape[0]
    for c in range(dim):
        acc = 0.0
        for r in range(dim):
            acc += x[r] * typical[r, c]
        out[c] = acc
    return out


@nb.njit(cache=True, inline="always")
def squared_distance(Wt, i, w):
    """|Wt[i] - w|^2."""
    s = 0.0
    for c in range(w.shape[0]):
        d = Wt[i, c] - w[c]
        s += d * d
    return s


@nb.njit(cache=True)
def nearest(Wt, n, w):
    """Index of the row of Wt[:n] (whitened tree points X_i typical) closest to w = x typical, i.e. the node
    nearest to x under |(X_i - x) typical|^2 (the first one on ties)."""
    best, best_d = 0, math.inf
    for i in range(n):
        s = squared_distance(Wt, i, w)
        if s < best_d:
            best, best_d = i, s
    return best


@nb.njit(cache=True)
def steer_projected(x, y, eta, placements, parents, tcp, grasp_inv, proj, residual_max, scratch, z, qz):
    """The implicit planning space's `steer`: y itself when no joint differs by more than eta, else the projection
    of the chord point x + (y - x) eta / max|y - x| (settings proj), kept when it converges to max |h| <=
    residual_max; into z = qz (14,). Returns (found, reached y)."""
    d = y - x
    n = 0.0
    for j in range(d.shape[0]):
        if abs(d[j]) > n:
            n = abs(d[j])
    if n <= eta:
        z[:] = y
        qz[:] = y
        return True, True
    s = eta / n
    u = x + d * s
    pT, pX, pJ, pW, pK, pH, ph, pS = scratch
    ok, _, residual = project_state(u, placements, parents, tcp, grasp_inv, proj[0], int(proj[1]), proj[2], proj[3],
                                    proj[4], pT, pX, pJ, pW, pK, pH, ph, pS, z)
    if ok and residual <= residual_max:
        qz[:] = z
        return True, False
    return False, False


@nb.njit(cache=True)
def steer(x, y, eta, frames, limits, shoulder, wrist, margin, work, sols, z, qz):
    """The chord point from x towards y at distance min(eta, |y - x|), halved up to four times until phi exists
    there (the planning space's `steer`), into z (8,) with its configuration qz (14,). Returns (found, reached y)."""
    dim = x.shape[0]
    d = y - x
    n = 0.0
    for j in range(dim):
        n += d[j] * d[j]
    n = math.sqrt(n)
    if n <= eta:
        if phi_state(y, frames, limits, shoulder, wrist, margin, work, sols, qz):
            z[:] = y
            return True, True
        eta = 0.5 * n
    for _ in range(4):
        s = eta / n
        for j in range(dim):
            z[j] = x[j] + d[j] * s
        if phi_state(z, frames, limits, shoulder, wrist, margin, work, sols, qz):
            return True, False
        eta *= 0.5
    return False, False


@nb.njit(cache=True)
def edge_free(chart, x, y, qa, qb, exact, resolution, max_depth, frames, limits, shoulder, wrist, margin, tcp,
              grasp_inv, proj, q_lo, q_hi, placements, parents, sph_parent, sph_local, body_info, box_parent,
              box_local, box_half, pair_ab, pair_margin, hulls):
    """(free, k): free when every state of the local curve x -> y's bisection (`kernels.edges.explicit_edge` or
    `implicit_edge`), y's included, exists and is free: certainly, or by the exact checker for the undecided ones,
    coarse to fine (`_decided_free`); k the bisection's states, x's included (those classified: 1..k-1)."""
    status, _, Q, cls, k = _bisect(chart, x, y, qa, qb, resolution, max_depth, True, frames, limits, shoulder, wrist,
                                   margin, tcp, grasp_inv, proj, q_lo, q_hi, placements, parents, sph_parent,
                                   sph_local, body_info, box_parent, box_local, box_half, pair_ab, pair_margin, hulls)
    if status != COMPUTED:
        return False, k
    for i in range(1, k):
        if not _decided_free(Q[i], cls[i], exact):
            return False, k
    return True, k


@nb.njit(cache=True)
def edges_free_batch(chart, X, Y, QA, QB, exact, resolution, max_depth, frames, limits, shoulder, wrist, margin, tcp,
                     grasp_inv, proj, q_lo, q_hi, placements, parents, sph_parent, sph_local, body_info, box_parent,
                     box_local, box_half, pair_ab, pair_margin, hulls):
    """`edge_free` of the local curves X[i] -> Y[i] (N, dim) from configurations QA[i] to QB[i] (N, 14), one after
    the other in one call, as the planner's compiled loops call it: (free (N,) bool, states (N,) int, the states
    each edge classified, y's included and x's not: k - 1)."""
    n = X.shape[0]
    free = np.empty(n, dtype=np.bool_)
    states = np.empty(n, dtype=np.int64)
    for i in range(n):
        f, k = edge_free(chart, X[i], Y[i], QA[i], QB[i], exact, resolution, max_depth, frames, limits, shoulder,
                         wrist, margin, tcp, grasp_inv, proj, q_lo, q_hi, placements, parents, sph_parent, sph_local,
                         body_info, box_parent, box_local, box_half, pair_ab, pair_margin, hulls)
        free[i] = f
        states[i] = max(k - 1, 0)
    return free, states


@nb.njit(cache=True)
def greedy_connect(chart, X0, Q0, P0, W0, X1, Q1, P1, W1, counts, coins, first, last, samples, k, goal_bias, eta,
                   typical, exact, resolution, max_depth, max_nodes, frames, limits, shoulder, wrist, margin, tcp,
                   grasp_inv, proj, sample_proj, residual_max, q_lo, q_hi, placements, parents, sph_parent, sph_local,
                   body_info, box_parent, box_local, box_half, pair_ab, pair_margin, hulls):
    """Iterations `first` .. `last - 1` of the greedy phase. Trees t = 0 (start) and 1 (goal): points Xt (cap, dim),
    configurations Qt (cap, 14), parents Pt (cap,) int64, whitened points Wt = Xt typical (cap, dim), node counts
    counts (2,) int64, all updated in place. `coins` (>= last,) uniforms, `samples` (S, dim) box samples read from
    index k on. `exact`: ask the installed exact checker (`exact_checker`) about undecided states, else count them
    invalid.

    Returns (status, iteration reached, next sample index, bridge node in tree 0, bridge node in tree 1):
    CONNECTED (the bridge joins the trees; its edge is valid), ITERATIONS_DONE, SAMPLES_USED (call again with fresh
    samples from the returned iteration) or TREE_FULL (a tree holds `max_nodes`)."""
    dim = X0.shape[1]
    work = np.empty((4, 4, 4))
    sols = np.empty((4, 7))
    scratch = _scratch()
    pT, pX, pJ, pW, pK, pH, ph, pS = scratch
    Tw, W, WB, C, D, placed = checker_scratch(placements, sph_local, body_info, box_local)
    PP, S, lam = hull_scratch()
    x_rand = np.empty(dim)
    q_rand = np.empty(14)
    z = np.empty(dim)
    qz = np.empty(14)
    w = np.empty(dim)
    for it in range(first, last):
        a = 0 if counts[0] <= counts[1] else 1
        Xa, Qa, Pa, Wa = (X0, Q0, P0, W0) if a == 0 else (X1, Q1, P1, W1)
        Xb, Qb, Pb, Wb = (X1, Q1, P1, W1) if a == 0 else (X0, Q0, P0, W0)
        if coins[it] < goal_bias:
            x_rand[:] = Xb[0]
        else:
            found = False
            while k < samples.shape[0]:
                k += 1
                if chart:
                    found = within_reach(samples[k - 1], frames) and phi_state(samples[k - 1], frames, limits,
                                                                               shoulder, wrist, margin, work, sols,
                                                                               q_rand)
                    if found:
                        x_rand[:] = samples[k - 1]
                else:
                    found = project_state(samples[k - 1], placements, parents, tcp, grasp_inv, sample_proj[0],
                                          int(sample_proj[1]), sample_proj[2], sample_proj[3], sample_proj[4], pT, pX,
                                          pJ, pW, pK, pH, ph, pS, q_rand)[0] and within_box(q_rand, q_lo, q_hi)
                    if found:
                        x_rand[:] = q_rand
                if found:
                    break
            if not found:
                return SAMPLES_USED, it, k, -1, -1
        if counts[a] >= max_nodes - 1 or counts[1 - a] >= max_nodes - 1:
            return TREE_FULL, it, k, -1, -1
        near = nearest(Wa, counts[a], whiten(x_rand, typical, w))
        if chart:
            ok, _ = steer(Xa[near], x_rand, eta, frames, limits, shoulder, wrist, margin, work, sols, z, qz)
        else:
            ok, _ = steer_projected(Xa[near], x_rand, eta, placements, parents, tcp, grasp_inv, proj, residual_max,
                                    scratch, z, qz)
        if not ok:
            continue
        status, c = _check(qz, False, q_lo, q_hi, placements, parents, sph_parent, sph_local, body_info, box_parent,
                           box_local, box_half, pair_ab, pair_margin, hulls, Tw, W, WB, C, D, placed, PP, S, lam)
        if status != COMPUTED or not _decided_free(qz, c, exact):
            continue
        if not edge_free(chart, Xa[near], z, Qa[near], qz, exact, resolution, max_depth, frames, limits, shoulder,
                         wrist, margin, tcp, grasp_inv, proj, q_lo, q_hi, placements, parents, sph_parent, sph_local,
                         body_info, box_parent, box_local, box_half, pair_ab, pair_margin, hulls)[0]:
            continue
        i = counts[a]
        Xa[i] = z
        Qa[i] = qz
        Pa[i] = near
        whiten(z, typical, Wa[i])
        counts[a] += 1
        target = Xa[i]
        nb_ = nearest(Wb, counts[1 - a], Wa[i])
        while True:  # connect the other tree towards the new node
            if chart:
                ok, reached = steer(Xb[nb_], target, eta, frames, limits, shoulder, wrist, margin, work, sols, z, qz)
            else:
                ok, reached = steer_projected(Xb[nb_], target, eta, placements, parents, tcp, grasp_inv, proj,
                                              residual_max, scratch, z, qz)
            if not ok or not edge_free(chart, Xb[nb_], z, Qb[nb_], qz, exact, resolution, max_depth, frames, limits,
                                       shoulder, wrist, margin, tcp, grasp_inv, proj, q_lo, q_hi, placements,
                                       parents, sph_parent, sph_local, body_info, box_parent, box_local, box_half,
                                       pair_ab, pair_margin, hulls)[0]:
                break
            if reached:
                return (CONNECTED, it + 1, k, i, nb_) if a == 0 else (CONNECTED, it + 1, k, nb_, i)
            if counts[1 - a] >= max_nodes:
                break
            j = counts[1 - a]
            Xb[j] = z
            Qb[j] = qz
            Pb[j] = nb_
            whiten(z, typical, Wb[j])
            counts[1 - a] += 1
            nb_ = j
    return ITERATIONS_DONE, last, k, -1, -1
