"""One iteration of G-RRT*'s improvement phase in one compiled call: the planner's loop after its first solution
(`workbench.planning.grrt`, `GRRTStar._nearest`, `_insert` and `_connect`), for a sample the caller drew.

The iteration: the node of tree `a` nearest to the sample (candidates under the typical metric, ranked by the exact
midpoint distance in ascending order of the admissible lower bound, within the local radius), the steered point
and its validity, its best parent among the k nearest nodes by cost-to-come (exact costs only where the bound can
still win), the rewiring of those nodes through it, then the other tree's greedy connection towards it (exact costs
on every edge). The same steps, orders and prunings as the Python methods, so on the same samples the trees are
the same; validity is the greedy phase's (`kernels.greedy`: the sphere checker, and the exact checker installed by
`greedy.exact_checker` for undecided states).

A tree is the tuple (X (cap, dim) points, parent (cap,) int64, g (cap,) cost-to-come, edge (cap,) cost of the edge
to the parent, first_child, next_sibling, prev_sibling (cap,) int64 child lists (-1: none), W (cap, dim) points
times the typical metric's factor); counts (2,) int64 holds both trees' node numbers. Costs are the midpoint
distances of `InducedGeometry` (`cost_kernel_args`: flat, the chart's and the implicit distance's arguments); where
the chart distance is NaN (the follower's J6 exactly singular at the midpoint) the caller's distance, installed by
`cost_fallback`, answers. Counters (5,) int64 are added to in place: edges checked, edge states checked, costs
evaluated, states classified, states found colliding (the planning space's and the checker's statistics).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from workbench.kernels.chart import phi_state
from workbench.kernels.greedy import (
    _decided_free,
    edge_free,
    installed,
    squared_distance,
    steer,
    steer_projected,
    whiten,
)
from workbench.kernels.midpoint import chart_distance_pair, chart_distance_scratch
from workbench.kernels.projection import _scratch, midpoint_distance_pair, midpoint_distance_scratch
from workbench.kernels.spheres import _classify, checker_scratch, hull_scratch, within_box

NO_NODE, INSERTED, CONNECTED = 0, 1, 2
EDGES, EDGE_STATES, COSTS, STATES, COLLIDING = range(5)
_COST: list = [None]  # the caller's distance for the chart's singular midpoints: see `cost_fallback`


def cost_fallback(distance) -> installed:
    """`with cost_fallback(distance):` installs distance(x, y) -> float for the pairs whose compiled chart distance
    is NaN, while the compiled iteration runs in this thread."""
    return installed(_COST, distance)


def _fallback_cost(x: np.ndarray, y: np.ndarray) -> float:
    return float(_COST[0](np.array(x), np.array(y)))


@nb.njit(cache=True)
def _cost(x, y, chart, cost_args, scratch, counters):
    """The midpoint distance c(x, y) (paper eq. 12, or the chart's |Dphi(m) d|_G), counted."""
    counters[COSTS] += 1
    flat, chart_args, implicit_args = cost_args
    if not chart:
        return midpoint_distance_pair(x, y, *implicit_args, scratch[1])
    if flat:
        s = 0.0
        for j in range(x.shape[0]):
            s += (y[j] - x[j]) * (y[j] - x[j])
        return math.sqrt(s)
    c = chart_distance_pair(x, y, *chart_args, scratch[0])
    if np.isnan(c):
        with nb.objmode(c="float64"):
            c = _fallback_cost(x, y)
    return c


@nb.njit(cache=True)
def _lower_bound(x, y, L):
    """|y - x|_A = |(y - x) L| for A = L L^T."""
    dim = x.shape[0]
    s = 0.0
    for c in range(dim):
        acc = 0.0
        for r in range(dim):
            acc += (y[r] - x[r]) * L[r, c]
        s += acc * acc
    return math.sqrt(s)


@nb.njit(cache=True)
def _closest(W, n, w, k, idx, dist):
    """The min(n, k) rows of W[:n] closest to w (squared distances), ascending, into idx and dist; returns their
    number."""
    m = 0
    for i in range(n):
        s = squared_distance(W, i, w)
        if m < k:
            j = m
            m += 1
        elif s < dist[m - 1]:
            j = m - 1
        else:
            continue
        while j > 0 and dist[j - 1] > s:
            dist[j] = dist[j - 1]
            idx[j] = idx[j - 1]
            j -= 1
        dist[j] = s
        idx[j] = i
    return m


@nb.njit(cache=True)
def _add(tree, n, x, parent, edge_cost, typical):
    """Append node n = x under `parent` with its edge cost; returns n."""
    X, P, G, E, first, nxt, prev, W = tree
    X[n] = x
    P[n] = parent
    E[n] = edge_cost
    G[n] = G[parent] + edge_cost
    first[n] = -1
    prev[n] = -1
    nxt[n] = first[parent]
    if first[parent] >= 0:
        prev[first[parent]] = n
    first[parent] = n
    whiten(x, typical, W[n])
    return n


@nb.njit(cache=True)
def reparent(tree, i, parent, edge_cost, stack):
    """Hang node i from `parent` with the edge cost and propagate the new cost-to-come through its subtree (stack
    (cap,) int64 scratch)."""
    P, G, E, first, nxt, prev = tree[1:7]
    if prev[i] >= 0:
        nxt[prev[i]] = nxt[i]
    else:
        first[P[i]] = nxt[i]
    if nxt[i] >= 0:
        prev[nxt[i]] = prev[i]
    P[i] = parent
    E[i] = edge_cost
    prev[i] = -1
    nxt[i] = first[parent]
    if first[parent] >= 0:
        prev[first[parent]] = i
    first[parent] = i
    top = 1
    stack[0] = i
    while top:
        top -= 1
        j = stack[top]
        G[j] = G[P[j]] + E[j]
        c = first[j]
        while c >= 0:
            stack[top] = c
            top += 1
            c = nxt[c]


@nb.njit(cache=True)
def _point_valid(q, chart, edge_args, scratch, counters):
    """The planning space's point validity of a steered configuration q (14,): the joint box (on Q; phi keeps the
    chart's configurations inside it), the classification, and the exact checker for an undecided state, counted
    as `CollisionChecker.collision_free` counts."""
    (q_lo, q_hi, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local, box_half, pair_ab,
     pair_margin, hulls) = edge_args[9:]
    if not chart and not within_box(q, q_lo, q_hi):
        return False
    Tw, W, WB, C, D, placed = scratch[2]
    PP, S, lam = scratch[3]
    c = _classify(q, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local, box_half, pair_ab,
                  pair_margin, hulls, Tw, W, WB, C, D, placed, PP, S, lam)
    counters[STATES] += 1
    if c < 0:
        counters[COLLIDING] += 1
    return _decided_free(q, c, True)


@nb.njit(cache=True)
def _edge_valid(x, y, chart, edge_args, resolution, max_depth, scratch, counters):
    """The planning space's `edge_valid(x, y)`: the local curve's bisection (`kernels.edges`), each state classified,
    then the exact checker for the undecided ones coarse to fine; counted as the space and the checker count."""
    frames, limits, shoulder, wrist, margin, tcp, grasp_inv, proj = edge_args[:8]
    (q_lo, q_hi, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local, box_half, pair_ab,
     pair_margin, hulls) = edge_args[9:]
    counters[EDGES] += 1
    if chart:
        work, sols, qa, qb = scratch[4]
        if not (phi_state(x, frames, limits, shoulder, wrist, margin, work, sols, qa)
                and phi_state(y, frames, limits, shoulder, wrist, margin, work, sols, qb)):
            return False
    else:
        qa, qb = x, y
    free, k = edge_free(chart, x, y, qa, qb, True, resolution, max_depth, frames, limits, shoulder, wrist, margin,
                        tcp, grasp_inv, proj, q_lo, q_hi, placements, parents, sph_parent, sph_local, body_info,
                        box_parent, box_local, box_half, pair_ab, pair_margin, hulls)
    counters[EDGE_STATES] += max(k - 2, 0)
    counters[STATES] += max(k - 1, 0)
    return free


@nb.njit(cache=True)
def _steer(x, y, eta, chart, edge_args, scratch, z, qz):
    """The planning space's `steer` (`greedy.steer` on the chart, `greedy.steer_projected` on Q): (found, reached
    y), the point in z and its configuration in qz."""
    frames, limits, shoulder, wrist, margin, tcp, grasp_inv, proj, residual_max = edge_args[:9]
    placements, parents = edge_args[11], edge_args[12]
    if chart:
        work, sols, _, _ = scratch[4]
        return steer(x, y, eta, frames, limits, shoulder, wrist, margin, work, sols, z, qz)
    return steer_projected(x, y, eta, placements, parents, tcp, grasp_inv, proj, residual_max, scratch[5], z, qz)


@nb.njit(cache=True)
def _nearest(tree, n, x, step, candidates, chart, L, cost_args, scratch, counters, idx, dist, lb, w):
    """`GRRTStar._nearest`'s node (the planner reads no cost from it)."""
    X = tree[0]
    m = _closest(tree[7], n, w, candidates, idx, dist)
    for j in range(m):
        lb[j] = _lower_bound(x, X[idx[j]], L)
    local = 2.0 * step
    best, best_c = idx[0], np.inf
    for j in np.argsort(lb[:m]):
        if lb[j] >= min(best_c, local):
            break
        c = _cost(x, X[idx[j]], chart, cost_args, scratch, counters)
        if c < best_c:
            best, best_c = idx[j], c
    return best


@nb.njit(cache=True)
def improve_iteration(a, x_rand, trees, counts, step, rewire_factor, candidates, resolution, max_depth, L, typical,
                      chart, cost_args, edge_args, counters):
    """One improvement iteration for the sample x_rand (dim,) extending tree a (0 start, 1 goal) of `trees` (the
    two tree tuples; nodes counts[0], counts[1], updated in place). `step` (the steering range), `rewire_factor`
    and `candidates` (the nearest query's candidates) are the planner's settings; resolution and max_depth the
    local curve's bisection; L (dim, dim) the admissible bound's factor (A = L L^T) and `typical` (dim, dim) the
    typical metric's; `chart` plans on the explicit chart (else on Q); cost_args as
    `InducedGeometry.cost_kernel_args`, edge_args as the greedy phase's (chart, tcp, grasp_inv, projection settings,
    the largest residual a step keeps, the joint box, the sphere checker's arrays).

    Returns (status, i, j, c): NO_NODE (no node added; the others unread), INSERTED (node i of tree a) or CONNECTED
    (node i of tree a, and the other tree reached it from its node j by an edge of cost c). A tree that is full
    (its capacity) takes no node."""
    dim = x_rand.shape[0]
    ta, tb = (trees[0], trees[1]) if a == 0 else (trees[1], trees[0])
    cap = ta[0].shape[0]
    placements, sph_local, body_info, box_local = edge_args[11], edge_args[14], edge_args[15], edge_args[17]
    scratch = (chart_distance_scratch(), midpoint_distance_scratch(),
               checker_scratch(placements, sph_local, body_info, box_local), hull_scratch(),
               (np.empty((4, 4, 4)), np.empty((4, 7)), np.empty(14), np.empty(14)), _scratch())
    k_max = max(candidates, 1 + int(rewire_factor * 2 * math.e * (1 + 1 / dim) * math.log(cap + 1)))
    idx = np.empty(k_max, dtype=np.int64)
    dist = np.empty(k_max)
    lb = np.empty(k_max)
    w = np.empty(dim)
    z = np.empty(dim)
    qz = np.empty(14)
    na = counts[a]
    near = _nearest(ta, na, x_rand, step, candidates, chart, L, cost_args, scratch, counters, idx, dist, lb,
                    whiten(x_rand, typical, w))
    ok, _ = _steer(ta[0][near], x_rand, step, chart, edge_args, scratch, z, qz)
    if not ok or not _point_valid(qz, chart, edge_args, scratch, counters) or na >= cap:
        return NO_NODE, -1, -1, 0.0
    x_new = z.copy()
    # _insert: the best parent among the k nearest by cost-to-come, then rewiring through the new node
    X, P, G = ta[0], ta[1], ta[2]
    k = min(na, max(1, math.ceil(rewire_factor * 2 * math.e * (1 + 1 / dim) * math.log(na + 1))))
    k = _closest(ta[7], na, whiten(x_new, typical, w), k, idx, dist)
    nbrs = idx[:k].copy()
    lbn = np.empty(k)
    g = np.empty(k)
    for j in range(k):
        lbn[j] = _lower_bound(x_new, X[nbrs[j]], L)
        g[j] = G[nbrs[j]]
    exact = np.full(k, np.inf)
    best_through = np.inf
    for j in np.argsort(g + lbn):
        if g[j] + lbn[j] >= best_through:
            break
        exact[j] = _cost(X[nbrs[j]], x_new, chart, cost_args, scratch, counters)
        best_through = min(best_through, g[j] + exact[j])
    parent = -1
    for j in np.argsort(g + exact):
        if not math.isfinite(exact[j]):
            break
        if _edge_valid(X[nbrs[j]], x_new, chart, edge_args, resolution, max_depth, scratch, counters):
            parent = j
            break
    if parent < 0:
        return NO_NODE, -1, -1, 0.0
    i = _add(ta, na, x_new, nbrs[parent], exact[parent], typical)
    counts[a] += 1
    stack = np.empty(counts[a], dtype=np.int64)  # a subtree holds at most every node
    for j in np.argsort(lbn):
        node = nbrs[j]
        if node == P[i] or G[i] + lbn[j] >= G[node]:
            continue
        c = exact[j] if math.isfinite(exact[j]) else _cost(x_new, X[node], chart, cost_args, scratch, counters)
        if G[i] + c < G[node] and _edge_valid(x_new, X[node], chart, edge_args, resolution, max_depth, scratch,
                                              counters):
            reparent(ta, node, i, c, stack)
    # _connect: the other tree extends towards the new node until it reaches it or is blocked
    b = 1 - a
    Xb = tb[0]
    capb = Xb.shape[0]
    near = _nearest(tb, counts[b], x_new, step, candidates, chart, L, cost_args, scratch, counters, idx, dist, lb,
                    whiten(x_new, typical, w))
    while True:
        ok, reached = _steer(Xb[near], x_new, step, chart, edge_args, scratch, z, qz)
        if not ok or not _edge_valid(Xb[near], z, chart, edge_args, resolution, max_depth, scratch, counters):
            return INSERTED, i, -1, 0.0
        if reached:
            return CONNECTED, i, near, _cost(Xb[near], x_new, chart, cost_args, scratch, counters)
        if counts[b] >= capb:
            return INSERTED, i, -1, 0.0
        near = _add(tb, counts[b], z, near, _cost(Xb[near], z, chart, cost_args, scratch, counters), typical)
        counts[b] += 1


@nb.njit(cache=True)
def best_bridge(g0, g1, a, b, c, n):
    """(k, cost) of the cheapest start-to-goal path through one of the n bridges (a[k] in the start tree, b[k] in
    the goal tree, edge cost c[k]): cost = g0[a[k]] + c[k] + g1[b[k]] with the trees' costs-to-come g0, g1; the
    first such k (a NaN cost first, as numpy's argmin); (-1, inf) without bridges."""
    k_best = -1
    best = np.inf
    for k in range(n):
        v = g0[a[k]] + c[k] + g1[b[k]]
        if v != v:
            return k, v
        if v < best or k_best < 0:
            k_best = k
            best = v
    return k_best, best

