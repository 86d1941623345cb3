"""Distance bounds between two convex vertex sets (the collision checker's link hulls and boxes), compiled with numba.

GJK (Gilbert, Johnson and Keerthi, 1988) on the Minkowski difference D = conv(A) - conv(B) of two placed vertex sets,
each given by its local vertices V[lo:hi] (m) and its world pose P (3, 4) (rotation | translation). Each iteration
keeps a point v of D (a convex combination of support points a_i - b_i) and yields two bounds on the distance
dist(conv A, conv B) = min |x| over x in D:

    upper = |v|            v = a - b for some a in conv A, b in conv B;
    lower = v . w / |v|    w = s_A(-v) - s_B(v) minimises v . x over D (s_X(d): the vertex of X farthest along d),
                           so all of D lies in the half-space {x : v . x >= v . w}.

Both hold for any v in D, whichever simplex the iteration keeps, so a decision taken on them ("farther than the
margin", "closer than the margin") is as sound as the vertex sets and the floating-point dot products (errors of
~1e-16 m against the checker's MARGIN_TOLERANCE of 1e-5 m). The closest point of each simplex (at most 4 points) to
the origin is found by trying every face: the affine projection of the origin onto a face with all barycentric
coordinates positive is a candidate, and the candidate of least norm is the closest point.

Entry points: `distance_bounds(PA, V, alo, ahi, PB, blo, bhi, above, below, max_iterations, S, lam)` -> (lower, upper),
which stops as soon as lower > above or upper < below (S (5, 3) and lam (10,) caller-owned scratch); and the same
iteration run to convergence with the support points of A kept beside the simplex, which yields the closest points
(witness points) a in conv A, b in conv B (a - b = v): `closest_points` for one pair and `closest_points_batch` for
the geometry pairs of many configurations (the clearance model's witness rows).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from workbench.kernels.kinematics import joint_transforms_into

CONVERGED = 1e-10  # m: |v| - lower below this ends the iteration (the bounds agree to within it)


@nb.njit(cache=True, _nrt=False, inline="always")
def _support(P, V, lo, hi, dx, dy, dz):
    """The world point (x, y, z) of the vertex V[lo:hi] (local) placed by P (3, 4) that lies farthest along the world
    direction d."""
    lx = P[0, 0] * dx + P[1, 0] * dy + P[2, 0] * dz
    ly = P[0, 1] * dx + P[1, 1] * dy + P[2, 1] * dz
    lz = P[0, 2] * dx + P[1, 2] * dy + P[2, 2] * dz
    best = lo
    m = -math.inf
    for i in range(lo, hi):
        s = V[i, 0] * lx + V[i, 1] * ly + V[i, 2] * lz
        if s > m:
            m = s
            best = i
    x, y, z = V[best, 0], V[best, 1], V[best, 2]
    return (P[0, 0] * x + P[0, 1] * y + P[0, 2] * z + P[0, 3], P[1, 0] * x + P[1, 1] * y + P[1, 2] * z + P[1, 3],
            P[2, 0] * x + P[2, 1] * y + P[2, 2] * z + P[2, 3])


@nb.njit(cache=True, _nrt=False, inline="always")
def _dot(S, i, j):
    return S[i, 0] * S[j, 0] + S[i, 1] * S[j, 1] + S[i, 2] * S[j, 2]


@nb.njit(cache=True, _nrt=False)
def _face_point(S, i0, i1, i2, i3, m, out):
    """Barycentric coordinates (out[:m], over the simplex rows i0, i1, ... in that order) of the origin's projection
    onto the affine hull of m rows of S; False when the face is degenerate or a coordinate is not positive."""
    if m == 1:
        out[0] = 1.0
        return True
    # p = p0 + sum_j mu_j e_j with e_j = p_j - p0: normal equations G mu = r, G_ab = e_a . e_b, r_a = -e_a . p0
    p00 = _dot(S, i0, i0)
    g11 = _dot(S, i1, i1) - 2.0 * _dot(S, i0, i1) + p00
    r1 = p00 - _dot(S, i0, i1)
    if m == 2:
        if not g11 > 0.0:
            return False
        mu1 = r1 / g11
        out[0], out[1] = 1.0 - mu1, mu1
        return mu1 > 0.0 and out[0] > 0.0
    g22 = _dot(S, i2, i2) - 2.0 * _dot(S, i0, i2) + p00
    g12 = _dot(S, i1, i2) - _dot(S, i0, i1) - _dot(S, i0, i2) + p00
    r2 = p00 - _dot(S, i0, i2)
    scale = max(g11, g22)
    if m == 3:
        det = g11 * g22 - g12 * g12
        if not det > 1e-12 * scale * scale:
            return False
        mu1 = (r1 * g22 - g12 * r2) / det
        mu2 = (g11 * r2 - r1 * g12) / det
        out[0], out[1], out[2] = 1.0 - mu1 - mu2, mu1, mu2
        return mu1 > 0.0 and mu2 > 0.0 and out[0] > 0.0
    g33 = _dot(S, i3, i3) - 2.0 * _dot(S, i0, i3) + p00
    g13 = _dot(S, i1, i3) - _dot(S, i0, i1) - _dot(S, i0, i3) + p00
    g23 = _dot(S, i2, i3) - _dot(S, i0, i2) - _dot(S, i0, i3) + p00
    r3 = p00 - _dot(S, i0, i3)
    scale = max(scale, g33)
    c11 = g22 * g33 - g23 * g23
    c12 = g13 * g23 - g12 * g33
    c13 = g12 * g23 - g22 * g13
    det = g11 * c11 + g12 * c12 + g13 * c13
    if not abs(det) > 1e-12 * scale * scale * scale:
        return False
    c22 = g11 * g33 - g13 * g13
    c23 = g12 * g13 - g11 * g23
    c33 = g11 * g22 - g12 * g12
    mu1 = (c11 * r1 + c12 * r2 + c13 * r3) / det
    mu2 = (c12 * r1 + c22 * r2 + c23 * r3) / det
    mu3 = (c13 * r1 + c23 * r2 + c33 * r3) / det
    out[0], out[1], out[2], out[3] = 1.0 - mu1 - mu2 - mu3, mu1, mu2, mu3
    return mu1 > 0.0 and mu2 > 0.0 and mu3 > 0.0 and out[0] > 0.0


@nb.njit(cache=True, _nrt=False)
def _closest(S, n, lam):
    """Reduce the simplex S[:n] (n <= 4 rows, the points in columns 0..2; further columns, e.g. the support points
    of A in `closest_points`, move with their rows) to the face holding its point closest to the origin, in place
    (rows 0..m-1, barycentric coordinates lam[:m]; lam[5:9] is scratch); returns m. m == 4: the origin lies inside
    the tetrahedron.

    GJK calls it after adding w, the support point along -v, to the face S[:n - 1] whose nearest point to the origin
    is v = lam[:n - 1] . S[:n - 1] (as the previous call left them), and only when v . w < |v|^2 (else the bounds
    have met). Then points of the segment from v towards w lie nearer the origin than v, so the nearest point of
    conv(S[:n]) is not in conv(S[:n - 1]) and its face contains w: only those faces are tried (half of them), and
    S[:n - 1] stays when none is nearer than v (rounding). Whatever face is kept, the bounds stay sound (any point
    of the Minkowski difference gives the upper bound, the support values the lower)."""
    best_mask, best_norm = 1 << (n - 1), math.inf
    if n > 1:  # the face before w, with its coordinates lam[:n - 1], stays unless a face with w is nearer
        best_mask = (1 << (n - 1)) - 1
        x = y = z = 0.0
        for j in range(n - 1):
            x += lam[j] * S[j, 0]
            y += lam[j] * S[j, 1]
            z += lam[j] * S[j, 2]
        best_norm = x * x + y * y + z * z
    else:
        lam[0] = 1.0
    for mask in range(1 << (n - 1), 1 << n):
        idx0 = idx1 = idx2 = idx3 = 0
        m = 0
        for i in range(n):
            if mask & (1 << i):
                if m == 0:
                    idx0 = i
                elif m == 1:
                    idx1 = i
                elif m == 2:
                    idx2 = i
                else:
                    idx3 = i
                m += 1
        if not _face_point(S, idx0, idx1, idx2, idx3, m, lam[5:9]):
            continue
        x = lam[5] * S[idx0, 0]
        y = lam[5] * S[idx0, 1]
        z = lam[5] * S[idx0, 2]
        if m > 1:
            x += lam[6] * S[idx1, 0]
            y += lam[6] * S[idx1, 1]
            z += lam[6] * S[idx1, 2]
        if m > 2:
            x += lam[7] * S[idx2, 0]
            y += lam[7] * S[idx2, 1]
            z += lam[7] * S[idx2, 2]
        if m > 3:
            x += lam[8] * S[idx3, 0]
            y += lam[8] * S[idx3, 1]
            z += lam[8] * S[idx3, 2]
        norm = x * x + y * y + z * z
        if norm < best_norm:
            best_norm, best_mask = norm, mask
            for j in range(m):
                lam[j] = lam[5 + j]
    m = 0
    for i in range(n):  # the chosen rows, in order, to the front (row i >= m: nothing is overwritten before use)
        if best_mask & (1 << i):
            for c in range(S.shape[1]):
                S[m, c] = S[i, c]
            m += 1
    return m


@nb.njit(cache=True, _nrt=False, inline="always")
def _gjk(PA, V, alo, ahi, PB, blo, bhi, above, below, max_iterations, S, lam):
    """The GJK iteration behind both entry points: (lower, upper, n), the bounds and the final simplex S[:n] with its
    barycentric coordinates lam[:n] (n == 0: the sets touch or overlap, upper 0). Stops once lower > above or upper <
    below, after max_iterations, or when the bounds agree to CONVERGED. With S (5, 6) each simplex row also keeps
    the support point a of A it came from (columns 3..5); S (5, 3) keeps w = a - b only."""
    keep_a = S.shape[1] >= 6
    ax, ay, az = _support(PA, V, alo, ahi, 1.0, 0.0, 0.0)
    bx, by, bz = _support(PB, V, blo, bhi, -1.0, 0.0, 0.0)
    S[0, 0], S[0, 1], S[0, 2] = ax - bx, ay - by, az - bz
    if keep_a:
        S[0, 3], S[0, 4], S[0, 5] = ax, ay, az
    lam[0] = 1.0
    n = 1
    vx, vy, vz = S[0, 0], S[0, 1], S[0, 2]
    lower = 0.0
    upper = math.sqrt(vx * vx + vy * vy + vz * vz)
    for _ in range(max_iterations):
        if upper == 0.0:
            return lower, upper, 0
        if upper < below:
            return lower, upper, n
        ax, ay, az = _support(PA, V, alo, ahi, -vx, -vy, -vz)
        bx, by, bz = _support(PB, V, blo, bhi, vx, vy, vz)
        wx, wy, wz = ax - bx, ay - by, az - bz
        bound = (vx * wx + vy * wy + vz * wz) / upper
        if bound > lower:
            lower = bound
        if lower > above or upper - lower <= CONVERGED:
            return lower, upper, n
        S[n, 0], S[n, 1], S[n, 2] = wx, wy, wz
        if keep_a:
            S[n, 3], S[n, 4], S[n, 5] = ax, ay, az
        n = _closest(S, n + 1, lam)
        if n == 4:  # the origin is inside the tetrahedron: the sets overlap
            return lower, 0.0, 0
        vx = vy = vz = 0.0
        for j in range(n):
            vx += lam[j] * S[j, 0]
            vy += lam[j] * S[j, 1]
            vz += lam[j] * S[j, 2]
        norm = math.sqrt(vx * vx + vy * vy + vz * vz)
        if not norm < upper:  # no progress (rounding): the bounds are as good as they get
            return lower, upper, n
        upper = norm
    return lower, upper, n


@nb.njit(cache=True, _nrt=False)
def distance_bounds(PA, V, alo, ahi, PB, blo, bhi, above, below, max_iterations, S, lam):
    """(lower, upper) bounds (m) on the distance between conv(V[alo:ahi]) placed by PA (3, 4) and conv(V[blo:bhi])
    placed by PB; stops once lower > above or upper < below, after max_iterations, or when the bounds agree to
    CONVERGED. upper is 0 when the sets touch or overlap. Scratch S (5, 3), lam (10,)."""
    lower, upper, _ = _gjk(PA, V, alo, ahi, PB, blo, bhi, above, below, max_iterations, S, lam)
    return lower, upper


@nb.njit(cache=True)
def distance_bounds_one(PA, V, alo, ahi, PB, blo, bhi, above, below, max_iterations):
    """`distance_bounds` with its own scratch (tests, one pair at a time)."""
    return distance_bounds(PA, V, alo, ahi, PB, blo, bhi, above, below, max_iterations, np.empty((5, 3)),
                           np.empty(10))


@nb.njit(cache=True, _nrt=False)
def closest_points(PA, V, alo, ahi, PB, blo, bhi, beyond, max_iterations, S, lam, out):
    """Distance (m) between conv(V[alo:ahi]) placed by PA (3, 4) and conv(V[blo:bhi]) placed by PB, and its witness
    points: out[0] (3,) in A and out[1] (3,) in B, world frame, |out[1] - out[0]| the returned distance. GJK as in
    `distance_bounds`, run until the bounds agree to CONVERGED (or max_iterations); S (5, 6) keeps each simplex
    point w = a - b (columns 0..2) with its support point a (columns 3..5), so the witness points are the same convex
    combination of the kept a's and b's. Returns -1.0 when the sets touch or overlap (no witness: the caller asks
    the exact checker, whose penetration query gives one), and math.inf (out not written) as soon as the lower bound
    exceeds `beyond` (m; math.inf: never), for a caller that needs no distance farther than that."""
    return closest_points_bounds(PA, V, alo, ahi, PB, blo, bhi, beyond, max_iterations, S, lam, out)[0]


@nb.njit(cache=True, _nrt=False)
def closest_points_bounds(PA, V, alo, ahi, PB, blo, bhi, beyond, max_iterations, S, lam, out):
    """(distance, lower, upper): `closest_points` with the GJK bounds it ended on (m; lower <= the distance between
    the sets <= upper, see `distance_bounds`), for a caller that also decides on them."""
    lower, upper, n = _gjk(PA, V, alo, ahi, PB, blo, bhi, beyond, -math.inf, max_iterations, S, lam)
    if lower > beyond:
        return math.inf, lower, upper
    if n == 0 or upper <= CONVERGED:
        return -1.0, lower, upper
    d2 = 0.0
    for c in range(3):
        a = 0.0
        w = 0.0
        for j in range(n):
            a += lam[j] * S[j, 3 + c]
            w += lam[j] * S[j, c]
        out[0, c] = a
        out[1, c] = a - w
        d2 += w * w
    return math.sqrt(d2), lower, upper


@nb.njit(cache=True, _nrt=False, inline="always")
def geometry_pose(T, geom_info, geom_local, g, out):
    """World pose (3, 4) of the exact checker's geometry g into out: its parent joint's frame T[j] (the world for
    j = -1) times its placement geom_local[g] (3, 4)."""
    j = geom_info[g, 0]
    for r in range(3):
        for c in range(4):
            if j < 0:
                out[r, c] = geom_local[g, r, c]
            else:
                out[r, c] = T[j, r, 0] * geom_local[g, 0, c] + T[j, r, 1] * geom_local[g, 1, c] \
                    + T[j, r, 2] * geom_local[g, 2, c]
        if j >= 0:
            out[r, 3] += T[j, r, 3]


@nb.njit(cache=True)
def closest_points_batch(Q, counts, pairs, pair_geoms, placements, parents, geom_info, geom_local, vertices,
                         max_iterations):
    """`closest_points` of geometry pairs at many configurations: configuration i of Q (N, J) rad has the pairs
    pairs[start_i:start_i + counts[i]] (start_i the sum of the counts before i), each an index into pair_geoms (P, 2)
    (its two geometries, arrays as in `kernels.spheres`'s hulls). Returns (distance (K,), points (K, 2, 3)) in the
    order of `pairs`, distance -1.0 where the two touch or overlap."""
    K = pairs.shape[0]
    dist = np.empty(K)
    points = np.empty((K, 2, 3))
    T = np.empty((placements.shape[0], 4, 4))
    PP = np.empty((2, 3, 4))
    S = np.empty((5, 6))
    lam = np.empty(10)
    k = 0
    for i in range(Q.shape[0]):
        if counts[i] == 0:
            continue
        joint_transforms_into(Q[i], placements, parents, T)
        for _ in range(counts[i]):
            ga = pair_geoms[pairs[k], 0]
            gb = pair_geoms[pairs[k], 1]
            geometry_pose(T, geom_info, geom_local, ga, PP[0])
            geometry_pose(T, geom_info, geom_local, gb, PP[1])
            dist[k] = closest_points(PP[0], vertices, geom_info[ga, 1], geom_info[ga, 2], PP[1], geom_info[gb, 1],
                                     geom_info[gb, 2], math.inf, max_iterations, S, lam, points[k])
            k += 1
    return dist, points
