"""The implicit grasp constraint h(q) = 0, its Jacobian and the damped Newton projection onto it, compiled with numba.

Pure functions over arrays; nothing here imports from `workbench` outside `workbench.kernels.chart` (whose kinematics
these kernels call; the package keys numba's cache on every kernel file, see `workbench.kernels`).

h(q) = log6(E) (6,), E = X_grasp^-1 X_L(q)^-1 X_R(q), (v; w) order (m; rad), X_L, X_R the world poses of the two
`panda_hand_tcp` frames; H = Dh(q) (6, 14) = Jlog6(E) K with E's body Jacobian K = [-Ad(X_R^-1 X_L) J_L^b, J_R^b]
(E moves as E exp(K dq)) and the body (LOCAL) Jacobians J^b. Since Jlog6(E) is invertible and Jlog6(E) h = h, the
Newton step H^+ h is K^+ h: the projection and the tangent projectors work on K (`grasp_error_state`) and never form
Jlog6. The model arrays (placements (14, 4, 4), parents (14,), tcp (2, 4, 4)) are those of
`workbench.kernels.chart.tcp_poses_into`.

SE(3) logarithm, written from the math (T = (R, p), w = log3(R), theta = |w|):
    log6(T) = (V^-1(w) p, w),  V^-1(w) = I - [w]/2 + beta [w]^2,  beta = 1/theta^2 - cot(theta/2) / (2 theta),
    Jlog6(T) = [[Jr^-1(w), C Jr^-1(w)], [0, Jr^-1(w)]],  Jr^-1(w) = I + [w]/2 + beta [w]^2 (Jlog3),
    C = d(V^-1(w) p)/dw = [p]/2 + beta (w.p) I + beta w p^T + (beta'/theta) (w.p) w w^T
        - (theta^2 beta'/theta + 2 beta) p w^T,
    beta'/theta = -2/theta^4 + (1 + sin theta/theta) / (2 theta^2 (1 - cos theta)),
with Taylor series for theta < 0.05. Jlog6 is the derivative of log6 under right perturbations: d log6(T exp(d)) =
Jlog6(T) d. log3 uses the antisymmetric part of R, and the symmetric part near theta = pi (cos theta < -0.999), where
the axis is read from the largest column of (R + R^T)/2 - cos(theta) I.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from workbench.kernels.chart import body_jacobians_into, mul_homogeneous, tcp_poses_into
from workbench.kernels.dynamics import metric_norm

_SMALL = 0.05  # theta below which the SE(3) coefficients use their Taylor series
_NEAR_PI_COS = -0.999  # cos(theta) below which log3 reads the axis off the symmetric part of R
# steps of slack in `inverse_retraction_hopeless`: of the 118,571 midpoint distances six 3,000-iteration implicit
# plans asked for, 35 turn from finite to inf with 4 (93 with 2, 19 with 6), and the others are unchanged to the bit
INVERSE_RETRACTION_SLACK = 4


# ------------------------------------------------------------------------------------------ SO(3), SE(3)
@nb.njit(cache=True, inline="always")
def log3(R: np.ndarray) -> tuple[float, float, float, float]:
    """(wx, wy, wz, theta): the rotation vector w (rad) of a rotation matrix R (3x3 block of a 4x4 or 3x3 array),
    theta = |w| in [0, pi]."""
    sx = 0.5 * (R[2, 1] - R[1, 2])
    sy = 0.5 * (R[0, 2] - R[2, 0])
    sz = 0.5 * (R[1, 0] - R[0, 1])
    s = math.sqrt(sx * sx + sy * sy + sz * sz)  # sin(theta)
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)  # cos(theta)
    theta = math.atan2(s, c)
    if c > _NEAR_PI_COS:
        k = 1.0 + theta * theta / 6.0 if s < 1e-8 else theta / s  # theta / sin(theta)
        return k * sx, k * sy, k * sz, theta
    # near pi: (R + R^T)/2 - cos(theta) I = (1 - cos(theta)) n n^T; take its largest column
    d0 = R[0, 0] - c
    d1 = R[1, 1] - c
    d2 = R[2, 2] - c
    if d0 >= d1 and d0 >= d2:
        nx, ny, nz = d0, 0.5 * (R[0, 1] + R[1, 0]), 0.5 * (R[0, 2] + R[2, 0])
    elif d1 >= d2:
        nx, ny, nz = 0.5 * (R[0, 1] + R[1, 0]), d1, 0.5 * (R[1, 2] + R[2, 1])
    else:
        nx, ny, nz = 0.5 * (R[0, 2] + R[2, 0]), 0.5 * (R[1, 2] + R[2, 1]), d2
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    if nx * sx + ny * sy + nz * sz < 0.0:  # sin(theta) n = (sx, sy, sz) with sin(theta) >= 0
        nn = -nn
    k = theta / nn
    return k * nx, k * ny, k * nz, theta


@nb.njit(cache=True, inline="always")
def _beta(theta: float) -> tuple[float, float]:
    """(beta, beta'/theta) of the SE(3) logarithm (module docstring); Taylor series below theta = 0.05."""
    t2 = theta * theta
    if theta < _SMALL:
        return (1.0 / 12.0 + t2 * (1.0 / 720.0 + t2 * (1.0 / 30240.0 + t2 / 1209600.0)),
                1.0 / 360.0 + t2 * (1.0 / 7560.0 + t2 / 201600.0))
    half = 0.5 * theta
    sh = math.sin(half)
    one_minus_cos = 2.0 * sh * sh
    beta = 1.0 / t2 - 0.5 / (theta * math.tan(half))
    return beta, -2.0 / (t2 * t2) + (1.0 + math.sin(theta) / theta) / (2.0 * t2 * one_minus_cos)


@nb.njit(cache=True, inline="always")
def log6_into(M: np.ndarray, out: np.ndarray) -> None:
    """log6(M) (6,) = (v (m), w (rad)) of a rigid transform M (4, 4), into out."""
    wx, wy, wz, theta = log3(M)
    beta, _ = _beta(theta)
    px, py, pz = M[0, 3], M[1, 3], M[2, 3]
    # V^-1 p = p - w x p / 2 + beta w x (w x p)
    ax, ay, az = wy * pz - wz * py, wz * px - wx * pz, wx * py - wy * px
    bx, by, bz = wy * az - wz * ay, wz * ax - wx * az, wx * ay - wy * ax
    out[0] = px - 0.5 * ax + beta * bx
    out[1] = py - 0.5 * ay + beta * by
    out[2] = pz - 0.5 * az + beta * bz
    out[3] = wx
    out[4] = wy
    out[5] = wz


@nb.njit(cache=True)
def jlog6_into(M: np.ndarray, out: np.ndarray) -> None:
    """Jlog6(M) (6, 6) of a rigid transform M (4, 4), into out: d log6(M exp(d)) = Jlog6(M) d, (v; w) order."""
    wx, wy, wz, theta = log3(M)
    beta, bdot = _beta(theta)
    w = (wx, wy, wz)
    p = (M[0, 3], M[1, 3], M[2, 3])
    wp = wx * p[0] + wy * p[1] + wz * p[2]
    # Jr^-1(w) = I + [w]/2 + beta (w w^T - theta^2 I), in the bottom-right block
    t2 = theta * theta
    for r in range(3):
        for c in range(3):
            out[3 + r, 3 + c] = beta * w[r] * w[c] + ((1.0 - beta * t2) if r == c else 0.0)
            out[3 + r, c] = 0.0
    out[3, 4] -= 0.5 * wz
    out[3, 5] += 0.5 * wy
    out[4, 3] += 0.5 * wz
    out[4, 5] -= 0.5 * wx
    out[5, 3] -= 0.5 * wy
    out[5, 4] += 0.5 * wx
    # C = [p]/2 + beta (w.p) I + beta w p^T + bdot (w.p) w w^T - (theta^2 bdot + 2 beta) p w^T
    g = t2 * bdot + 2.0 * beta
    for r in range(3):  # C goes into the top-left block first, Jr^-1 replaces it at the end
        for c in range(3):
            out[r, c] = beta * w[r] * p[c] + bdot * wp * w[r] * w[c] - g * p[r] * w[c] + (beta * wp if r == c else 0.0)
    out[0, 1] -= 0.5 * p[2]
    out[0, 2] += 0.5 * p[1]
    out[1, 0] += 0.5 * p[2]
    out[1, 2] -= 0.5 * p[0]
    out[2, 0] -= 0.5 * p[1]
    out[2, 1] += 0.5 * p[0]
    for r in range(3):
        for c in range(3):
            out[r, 3 + c] = out[r, 0] * out[3, 3 + c] + out[r, 1] * out[4, 3 + c] + out[r, 2] * out[5, 3 + c]
    for r in range(3):
        for c in range(3):
            out[r, c] = out[3 + r, 3 + c]


@nb.njit(cache=True)
def log6_batch(M: np.ndarray) -> np.ndarray:
    """log6 (N, 6) of rigid transforms M (N, 4, 4)."""
    out = np.empty((M.shape[0], 6))
    for i in range(M.shape[0]):
        log6_into(M[i], out[i])
    return out


@nb.njit(cache=True)
def jlog6_batch(M: np.ndarray) -> np.ndarray:
    """Jlog6 (N, 6, 6) of rigid transforms M (N, 4, 4)."""
    out = np.empty((M.shape[0], 6, 6))
    for i in range(M.shape[0]):
        jlog6_into(M[i], out[i])
    return out


# ------------------------------------------------------------------------------------------ the constraint
@nb.njit(cache=True, inline="always")
def _inverse_times(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out (4, 4) = A^-1 B for rigid transforms A, B (4, 4)."""
    for r in range(3):
        for c in range(4):
            out[r, c] = A[0, r] * B[0, c] + A[1, r] * B[1, c] + A[2, r] * B[2, c]
        out[r, 3] -= A[0, r] * A[0, 3] + A[1, r] * A[1, 3] + A[2, r] * A[2, 3]
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


@nb.njit(cache=True, inline="always")
def grasp_error_state(q: np.ndarray, placements: np.ndarray, parents: np.ndarray, tcp: np.ndarray,
                      grasp_inv: np.ndarray, with_jacobian: bool, poses_ready: bool, T: np.ndarray, X: np.ndarray,
                      J: np.ndarray, W: np.ndarray, K: np.ndarray, h: np.ndarray) -> None:
    """h(q) = log6(E) (6,) into h and, when `with_jacobian`, E's body Jacobian K (6, 14) into K, for q (14,) rad.

    E = X_grasp^-1 X_L^-1 X_R moves as E exp(K dq) under a joint step dq, K = [-Ad(X_R^-1 X_L) J_L^b, J_R^b];
    the constraint's Jacobian is H = Jlog6(E) K. grasp_inv (4, 4): X_grasp^-1. Scratch: T (14, 4, 4), X (2, 4, 4),
    J (2, 6, 7), W (2, 4, 4) (X_L^-1 X_R and E). `poses_ready`: T, X, W and h already hold this q's values (a
    previous call at the same q), so only K is computed.
    """
    rel = W[0]
    E = W[1]
    if not poses_ready:
        tcp_poses_into(q, placements, parents, tcp, T, X)
        _inverse_times(X[0], X[1], rel)
        mul_homogeneous(grasp_inv, rel, E)
        log6_into(E, h)
    if not with_jacobian:
        return
    body_jacobians_into(T, X, J)
    # translation of rel^-1 = (R^T, -R^T p), R = rel[:3, :3], p = rel[:3, 3]
    mp0 = -(rel[0, 0] * rel[0, 3] + rel[1, 0] * rel[1, 3] + rel[2, 0] * rel[2, 3])
    mp1 = -(rel[0, 1] * rel[0, 3] + rel[1, 1] * rel[1, 3] + rel[2, 1] * rel[2, 3])
    mp2 = -(rel[0, 2] * rel[0, 3] + rel[1, 2] * rel[1, 3] + rel[2, 2] * rel[2, 3])
    for c in range(7):
        # Ad(rel^-1) (v; w) = (R^T v + m x R^T w, R^T w), m = -R^T p
        v0, v1, v2 = J[0, 0, c], J[0, 1, c], J[0, 2, c]
        w0, w1, w2 = J[0, 3, c], J[0, 4, c], J[0, 5, c]
        rv0 = rel[0, 0] * v0 + rel[1, 0] * v1 + rel[2, 0] * v2
        rv1 = rel[0, 1] * v0 + rel[1, 1] * v1 + rel[2, 1] * v2
        rv2 = rel[0, 2] * v0 + rel[1, 2] * v1 + rel[2, 2] * v2
        rw0 = rel[0, 0] * w0 + rel[1, 0] * w1 + rel[2, 0] * w2
        rw1 = rel[0, 1] * w0 + rel[1, 1] * w1 + rel[2, 1] * w2
        rw2 = rel[0, 2] * w0 + rel[1, 2] * w1 + rel[2, 2] * w2
        K[0, c] = -(rv0 + mp1 * rw2 - mp2 * rw1)
        K[1, c] = -(rv1 + mp2 * rw0 - mp0 * rw2)
        K[2, c] = -(rv2 + mp0 * rw1 - mp1 * rw0)
        K[3, c] = -rw0
        K[4, c] = -rw1
        K[5, c] = -rw2
        for r in range(6):
            K[r, 7 + c] = J[1, r, c]


@nb.njit(cache=True)
def constraint_state(q: np.ndarray, placements: np.ndarray, parents: np.ndarray, tcp: np.ndarray,
                     grasp_inv: np.ndarray, with_jacobian: bool, poses_ready: bool, T: np.ndarray, X: np.ndarray,
                     J: np.ndarray, W: np.ndarray, L: np.ndarray, K: np.ndarray, h: np.ndarray, H: np.ndarray) -> None:
    """h(q) (6,) into h and, when `with_jacobian`, H = Dh(q) = Jlog6(E) K (6, 14) into H, for q (14,) rad.

    As `grasp_error_state`, with scratch L (6, 6) (Jlog6(E)) and K (6, 14) (E's body Jacobian).
    """
    grasp_error_state(q, placements, parents, tcp, grasp_inv, with_jacobian, poses_ready, T, X, J, W, K, h)
    if not with_jacobian:
        return
    jlog6_into(W[1], L)
    for r in range(6):
        for c in range(14):
            s = 0.0
            for k in range(6):
                s += L[r, k] * K[k, c]
            H[r, c] = s


@nb.njit(cache=True)
def constraint_batch(Q: np.ndarray, placements: np.ndarray, parents: np.ndarray, tcp: np.ndarray,
                     grasp_inv: np.ndarray, with_jacobian: bool) -> tuple[np.ndarray, np.ndarray]:
    """h (N, 6) and, when `with_jacobian`, H (N, 6, 14) (else (0, 6, 14)) for configurations Q (N, 14) rad."""
    n = Q.shape[0]
    h = np.empty((n, 6))
    H = np.empty((n if with_jacobian else 0, 6, 14))
    T, X, J, W, K, Hs, _, _ = _scratch()
    L = np.empty((6, 6))
    for i in range(n):
        constraint_state(Q[i], placements, parents, tcp, grasp_inv, with_jacobian, False, T, X, J, W, L, K, h[i],
                         H[i] if with_jacobian else Hs)
    return h, H


@nb.njit(cache=True)
def _scratch():
    """Scratch arrays T (14, 4, 4), X (2, 4, 4), J (2, 6, 7), W (2, 4, 4), K (6, 14), H (6, 14), h (6,), S (6, 6)
    of `project_state` (and of `constraint_state` but its L), views into one allocation."""
    buf = np.empty(224 + 32 + 84 + 32 + 84 + 84 + 6 + 36)
    return (buf[0:224].reshape((14, 4, 4)), buf[224:256].reshape((2, 4, 4)), buf[256:340].reshape((2, 6, 7)),
            buf[340:372].reshape((2, 4, 4)), buf[372:456].reshape((6, 14)), buf[456:540].reshape((6, 14)),
            buf[540:546], buf[546:582].reshape((6, 6)))


@nb.njit(cache=True, inline="always")
def _max_abs(x: np.ndarray) -> float:
    """max |x_i| with Python's max() semantics on the list of |x_i| (the first entry kept unless one is larger)."""
    m = abs(x[0])
    for i in range(1, x.shape[0]):
        a = abs(x[i])
        if a > m:
            m = a
    return m


@nb.njit(cache=True, inline="always")
def cholesky_solve_into(A: np.ndarray, b: np.ndarray) -> bool:
    """Solve A x = b in place for a symmetric positive definite A (n, n) (overwritten by its Cholesky factor
    in the lower triangle) and b (n,) (overwritten by x). False when A is not numerically positive definite."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        A[j, j] = d
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= A[i, k] * A[j, k]
            A[i, j] = t / d
    for i in range(n):
        t = b[i]
        for k in range(i):
            t -= A[i, k] * b[k]
        b[i] = t / A[i, i]
    for i in range(n - 1, -1, -1):
        t = b[i]
        for k in range(i + 1, n):
            t -= A[k, i] * b[k]
        b[i] = t / A[i, i]
    return True


@nb.njit(cache=True)
def project_state(q0: np.ndarray, placements: np.ndarray, parents: np.ndarray, tcp: np.ndarray,
                  grasp_inv: np.ndarray, tolerance: float, max_iterations: int, damping: float, max_step: float,
                  max_displacement: float, T: np.ndarray, X: np.ndarray, J: np.ndarray, W: np.ndarray,
                  K: np.ndarray, H: np.ndarray, h: np.ndarray, S: np.ndarray, q: np.ndarray) -> tuple[bool, int, float]:
    """Damped Newton projection of q0 (14,) rad onto h = 0, into q (14,): (converged, iterations, residual).

    The iteration of `ImplicitManifold.project` without a metric, q <- q - K^T (K K^T + damping I)^-1 h with E's
    body Jacobian K (`grasp_error_state`): the Newton step H^+ h = K^T (K K^T)^-1 Jlog6(E)^-1 h for H = Jlog6(E) K,
    where Jlog6(E)^-1 h = h (the right Jacobian of exp maps the twist h = log6(E) to itself), so Jlog6 is never
    formed. A step whose largest entry exceeds `max_step` (rad) is scaled down to it; convergence when
    max |h| <= `tolerance`, tested on h after each step before K is formed; failure at `max_iterations` steps, when
    max |h| is not < 10 (NaN included), or when the summed step sizes exceed `max_displacement` and some joint has
    moved further than `max_displacement` (rad) from q0. Scratch as in `grasp_error_state` plus H (6, 14) (the
    step, in its first row), h (6,), S (6, 6). A damped normal matrix that is not numerically positive
    definite ends the iteration unconverged. On convergence T holds the joint frames of q (its last evaluation),
    which the edge kernels' collision test takes.
    """
    step = H[0]
    for i in range(14):
        q[i] = q0[i]
    residual = np.inf
    travelled = 0.0
    k = 0
    for k in range(max_iterations + 1):
        if k:
            grasp_error_state(q, placements, parents, tcp, grasp_inv, False, False, T, X, J, W, K, h)
            residual = _max_abs(h)
            if residual <= tolerance:
                return True, k, residual
        # K at the same q (after a step, h and the poses are those just computed)
        grasp_error_state(q, placements, parents, tcp, grasp_inv, True, k > 0, T, X, J, W, K, h)
        residual = _max_abs(h)
        if residual <= tolerance:
            return True, k, residual
        if k == max_iterations or not residual < 10.0:
            break
        for r in range(6):
            for c in range(r + 1):
                s = 0.0
                for j in range(14):
                    s += K[r, j] * K[c, j]
                S[r, c] = s
                S[c, r] = s
            S[r, r] += damping
        if not cholesky_solve_into(S, h):
            break
        norm = 0.0
        for j in range(14):
            s = 0.0
            for r in range(6):
                s += K[r, j] * h[r]
            step[j] = s
            a = abs(s)
            if a > norm or j == 0:
                norm = a
        if norm > max_step:
            f = max_step / norm
            for j in range(14):
                step[j] *= f
            norm = max_step
        far = 0.0
        for j in range(14):
            q[j] -= step[j]
            d = abs(q[j] - q0[j])
            if d > far or d != d:  # NaN propagates, as numpy's max does
                far = d
        travelled += norm
        if travelled > max_displacement and far > max_displacement:
            break
    return False, k, residual


@nb.njit(cache=True)
def project_one(q0: np.ndarray, placements: np.ndarray, parents: np.ndarray, tcp: np.ndarray,
                grasp_inv: np.ndarray, tolerance: float, max_iterations: int, damping: float, max_step: float,
                max_displacement: float, q: np.ndarray) -> tuple[bool, int, float]:
    """`project_state` with its own scratch: the projection of q0 (14,) into q (14,)."""
    T, X, J, W, K, H, h, S = _scratch()
    return project_state(q0, placements, parents, tcp, grasp_inv, tolerance, max_iterations, damping, max_step,
                         max_displacement, T, X, J, W, K, H, h, S, q)


@nb.njit(cache=True)
def project_batch(Q0: np.ndarray, placements: np.ndarray, parents: np.ndarray, tcp: np.ndarray,
                  grasp_inv: np.ndarray, tolerance: float, max_iterations: int, damping: float, max_step: float,
                  max_displacement: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`project_state` for each row of Q0 (N, 14): projected Q (N, 14), converged (N,) bool, iterations (N,) int,
    residual (N,) (max |h| reached)."""
    n = Q0.shape[0]
    Q = np.empty((n, 14))
    converged = np.zeros(n, dtype=np.bool_)
    iterations = np.zeros(n, dtype=np.int64)
    residual = np.empty(n)
    T, X, J, W, K, H, h, S = _scratch()
    for i in range(n):
        c, k, r = project_state(Q0[i], placements, parents, tcp, grasp_inv, tolerance, max_iterations, damping,
                                max_step, max_displacement, T, X, J, W, K, H, h, S, Q[i])
        converged[i] = c
        iterations[i] = k
        residual[i] = r
    return Q, converged, iterations, residual


# ------------------------------------------------------------------------------------------ retractions, distance
@nb.njit(cache=True)
def tangent_projector_into(H: np.ndarray, S: np.ndarray, M: np.ndarray, P: np.ndarray) -> bool:
    """P (14, 14) = I - H^T (H H^T)^-1 H, the orthogonal projector onto ker H for H (6, 14) of full rank (the
    B B^T of an orthonormal kernel basis B). Scratch S (6, 6), M (6, 14). False when H H^T is not numerically
    positive definite."""
    n = H.shape[1]
    for r in range(6):
        for c in range(r + 1):
            s = 0.0
            for j in range(n):
                s += H[r, j] * H[c, j]
            S[r, c] = s
            S[c, r] = s
    for j in range(6):  # Cholesky S = L L^T in the lower triangle
        s = S[j, j]
        for k in range(j):
            s -= S[j, k] * S[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        S[j, j] = d
        for i in range(j + 1, 6):
            t = S[i, j]
            for k in range(j):
                t -= S[i, k] * S[j, k]
            S[i, j] = t / d
    for c in range(n):  # M = S^-1 H, column by column
        for i in range(6):
            t = H[i, c]
            for k in range(i):
                t -= S[i, k] * M[k, c]
            M[i, c] = t / S[i, i]
        for i in range(5, -1, -1):
            t = M[i, c]
            for k in range(i + 1, 6):
                t -= S[k, i] * M[k, c]
            M[i, c] = t / S[i, i]
    for r in range(n):
        for c in range(n):
            s = 0.0
            for k in range(6):
                s += H[k, r] * M[k, c]
            P[r, c] = (1.0 if r == c else 0.0) - s
    return True


@nb.njit(cache=True)
def inverse_retraction_hopeless(error: float, previous: float, left: int, tolerance: float) -> bool:
    """True when the inverse retraction's fixed-point iteration, contracting its max-abs error (rad) from `previous`
    to `error` in the last step, would still be above `tolerance` after `left` more steps plus
    INVERSE_RETRACTION_SLACK at that rate: error (e_k / e_(k-1))^(left + slack) > tolerance. The iteration
    contracts linearly (by 0.3-0.6 a step at planner edge lengths), so a far pair that would run out of iterations
    stops after a few; False after the first step (previous = inf)."""
    rate = error / previous
    return error * rate ** (left + INVERSE_RETRACTION_SLACK) > tolerance


@nb.njit(cache=True)
def _inverse_retract(q: np.ndarray, target: np.ndarray, P: np.ndarray, tolerance: float, max_iterations: int,
                     placements: np.ndarray, parents: np.ndarray, tcp: np.ndarray, grasp_inv: np.ndarray,
                     proj: np.ndarray, T: np.ndarray, X: np.ndarray, J: np.ndarray, W: np.ndarray, K: np.ndarray,
                     H: np.ndarray, h: np.ndarray, S: np.ndarray, z: np.ndarray, zq: np.ndarray,
                     v: np.ndarray) -> bool:
    """R_q^-1(target) into v (14,): v <- P (target - q), then v <- v + P (target - R_q(v)) until
    max |target - R_q(v)| <= tolerance; `ImplicitManifold.inverse_retract`. proj (5,): the projection's tolerance,
    max_iterations, damping, max_step, max_displacement; each retraction is projected to
    min(proj tolerance, 0.1 tolerance). False when a retraction fails, the iteration runs out, or the error's last
    contraction e_k / e_(k-1) cannot bring it under `tolerance` in the iterations left plus
    INVERSE_RETRACTION_SLACK (`inverse_retraction_hopeless`)."""
    n = q.shape[0]
    previous = math.inf
    for i in range(n):
        z[i] = target[i] - q[i]
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += P[i, j] * z[j]
        v[i] = s
    inner = min(proj[0], 0.1 * tolerance)
    for it in range(max_iterations):
        for i in range(n):
            z[i] = q[i] + v[i]
        converged, _, _ = project_state(z, placements, parents, tcp, grasp_inv, inner, int(proj[1]), proj[2],
                                        proj[3], proj[4], T, X, J, W, K, H, h, S, zq)
        if not converged:
            return False
        for i in range(n):
            z[i] = target[i] - zq[i]
        error = _max_abs(z)
        if error <= tolerance:
            return True
        if inverse_retraction_hopeless(error, previous, max_iterations - 1 - it, tolerance):
            return False
        previous = error
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += P[i, j] * z[j]
            v[i] += s
    return False


@nb.njit(cache=True)
def _tangent_projector_at(q: np.ndarray, placements: np.ndarray, parents: np.ndarray, tcp: np.ndarray,
                          grasp_inv: np.ndarray, T: np.ndarray, X: np.ndarray, J: np.ndarray, W: np.ndarray,
                          K: np.ndarray, h: np.ndarray, S: np.ndarray, M: np.ndarray, P: np.ndarray) -> bool:
    """P (14, 14) = I - K^T (K K^T)^-1 K at the manifold point q (14,), K the grasp error's body Jacobian
    (`grasp_error_state`, `tangent_projector_into`); False when K K^T is not numerically positive definite."""
    grasp_error_state(q, placements, parents, tcp, grasp_inv, True, False, T, X, J, W, K, h)
    return tangent_projector_into(K, S, M, P)


@nb.njit(cache=True)
def _midpoint_tangent(x: np.ndarray, y: np.ndarray, placements: np.ndarray, parents: np.ndarray, tcp: np.ndarray,
                      grasp_inv: np.ndarray, proj: np.ndarray, tolerance: float, max_iterations: int, T: np.ndarray,
                      X: np.ndarray, J: np.ndarray, W: np.ndarray, K: np.ndarray, H: np.ndarray, h: np.ndarray,
                      S: np.ndarray, M: np.ndarray, P: np.ndarray, z: np.ndarray, zq: np.ndarray, va: np.ndarray,
                      vb: np.ndarray, m: np.ndarray) -> bool:
    """mid = R_x(R_x^-1(y) / 2) into m and d = R_mid^-1(y) - R_mid^-1(x) into va, for manifold points x, y (14,);
    False when a retraction or an inverse retraction fails. The tangent projectors I - K^T (K K^T)^-1 K use E's
    body Jacobian K (`grasp_error_state`), whose kernel is H's (H = Jlog6(E) K, Jlog6(E) invertible). Scratch as
    in `project_state` and `_inverse_retract`, plus M (6, 14), P (14, 14), vb (14,)."""
    if not _tangent_projector_at(x, placements, parents, tcp, grasp_inv, T, X, J, W, K, h, S, M, P):
        return False
    if not _inverse_retract(x, y, P, tolerance, max_iterations, placements, parents, tcp, grasp_inv, proj,
                            T, X, J, W, K, H, h, S, z, zq, va):
        return False
    for j in range(14):
        z[j] = x[j] + 0.5 * va[j]
    converged, _, _ = project_state(z, placements, parents, tcp, grasp_inv, proj[0], int(proj[1]), proj[2],
                                    proj[3], proj[4], T, X, J, W, K, H, h, S, m)
    if not converged:
        return False
    if not _tangent_projector_at(m, placements, parents, tcp, grasp_inv, T, X, J, W, K, h, S, M, P):
        return False
    if not _inverse_retract(m, y, P, tolerance, max_iterations, placements, parents, tcp, grasp_inv, proj,
                            T, X, J, W, K, H, h, S, z, zq, va):
        return False
    if not _inverse_retract(m, x, P, tolerance, max_iterations, placements, parents, tcp, grasp_inv, proj,
                            T, X, J, W, K, H, h, S, z, zq, vb):
        return False
    for j in range(14):
        va[j] -= vb[j]
    return True


@nb.njit(cache=True)
def _midpoint_scratch():
    """Scratch M (6, 14), P (14, 14), z, zq, va, vb, m (14,) of `_midpoint_tangent` (besides `_scratch`)."""
    buf = np.empty(84 + 196 + 5 * 14)
    return (buf[0:84].reshape((6, 14)), buf[84:280].reshape((14, 14)), buf[280:294], buf[294:308], buf[308:322],
            buf[322:336], buf[336:350])


@nb.njit(cache=True)
def midpoint_tangents_batch(Xa: np.ndarray, Xb: np.ndarray, placements: np.ndarray, parents: np.ndarray,
                            tcp: np.ndarray, grasp_inv: np.ndarray, proj: np.ndarray, tolerance: float,
                            max_iterations: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The implicit midpoint distance's ingredients (paper eq. 12) for pairs of manifold points Xa, Xb (N, 14):
    mid = R_x(R_x^-1(y) / 2) and d = R_mid^-1(y) - R_mid^-1(x) (N, 14) each, and ok (N,) (False: a retraction
    or an inverse retraction failed; the distance is then inf). The distance is sqrt(d^T G(mid) d) for the ambient
    metric G. proj (5,) as in `_inverse_retract`; tolerance (rad, max-abs) and max_iterations of the inverse
    retractions (`InducedGeometry.inverse_retraction_tolerance`, `ImplicitManifold.inverse_retract`)."""
    n = Xa.shape[0]
    mid = np.full((n, 14), np.nan)
    d = np.full((n, 14), np.nan)
    ok = np.zeros(n, dtype=np.bool_)
    T, X, J, W, K, H, h, S = _scratch()
    M, P, z, zq, va, vb, m = _midpoint_scratch()
    for i in range(n):
        if _midpoint_tangent(Xa[i], Xb[i], placements, parents, tcp, grasp_inv, proj, tolerance, max_iterations,
                             T, X, J, W, K, H, h, S, M, P, z, zq, va, vb, m):
            mid[i] = m
            d[i] = va
            ok[i] = True
    return mid, d, ok


@nb.njit(cache=True)
def midpoint_distance_scratch():
    """The scratch of `midpoint_distance_pair`: `_scratch()`, `_midpoint_scratch()`, then T (14, 4, 4), composite
    (14, 13) and G (14, 14) of the metric."""
    return _scratch(), _midpoint_scratch(), (np.empty((14, 4, 4)), np.empty((14, 13)), np.empty((14, 14)))


@nb.njit(cache=True)
def midpoint_distance_pair(x: np.ndarray, y: np.ndarray, placements: np.ndarray, parents: np.ndarray,
                           tcp: np.ndarray, grasp_inv: np.ndarray, proj: np.ndarray, tolerance: float,
                           max_iterations: int, kinetic: bool, mass: np.ndarray, com: np.ndarray,
                           inertia: np.ndarray, armature: np.ndarray, scratch: tuple) -> float:
    """The implicit midpoint distance of one pair x, y (14,) (inf where `_midpoint_tangent` fails), arguments as
    `midpoint_distances_batch`'s, scratch `midpoint_distance_scratch()`."""
    (T, X, J, W, K, H, h, S), (M, P, z, zq, va, vb, m), (frames, composite, G) = scratch
    if not _midpoint_tangent(x, y, placements, parents, tcp, grasp_inv, proj, tolerance, max_iterations,
                             T, X, J, W, K, H, h, S, M, P, z, zq, va, vb, m):
        return np.inf
    return metric_norm(m, va, kinetic, placements, parents, mass, com, inertia, armature, frames, composite, G)


@nb.njit(cache=True)
def midpoint_distances_batch(Xa: np.ndarray, Xb: np.ndarray, placements: np.ndarray, parents: np.ndarray,
                             tcp: np.ndarray, grasp_inv: np.ndarray, proj: np.ndarray, tolerance: float,
                             max_iterations: int, kinetic: bool, mass: np.ndarray, com: np.ndarray,
                             inertia: np.ndarray, armature: np.ndarray) -> np.ndarray:
    """The implicit midpoint distances sqrt(d^T G(mid) d) (N,) of `midpoint_tangents_batch`'s pairs (inf where it
    fails), without its (N, 14) outputs: G the identity, or with `kinetic` the mass matrix at mid
    (`dynamics.metric_norm` on the bodies mass, com, inertia, armature of `BimanualPanda.inertia_arrays`, unread
    when not kinetic)."""
    n = Xa.shape[0]
    out = np.empty(n)
    scratch = midpoint_distance_scratch()
    for i in range(n):
        out[i] = midpoint_distance_pair(Xa[i], Xb[i], placements, parents, tcp, grasp_inv, proj, tolerance,
                                        max_iterations, kinetic, mass, com, inertia, armature, scratch)
    return out
