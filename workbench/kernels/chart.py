"""The explicit chart q = phi(u) of the bimanual grasp manifold and its differential, compiled with numba.

Pure functions over arrays; nothing here imports from `workbench` but its sibling kernels (the joint frames of the
bimanual model come from `kinematics.joint_transforms_into`; the package keys numba's cache on every kernel file).

Panda kinematics (modified DH, T_{i-1,i} = RotX(alpha) TransX(a) RotZ(q) TransZ(d), rows of `DH`), flange
= frame 7 TransZ(0.107), panda_hand_tcp = flange RotZ(-pi/4) TransZ(0.1034). Poses are 4x4 homogeneous matrices in
the arm's base frame, metres and radians.

Analytic IK (He & Liu's geometry, joint 7 given), written from the kinematics notes:
1. From the flange pose (R, p) and q7: z7 = R e3, O7 = p - 0.107 z7, x6 = R (cos q7, -sin q7, 0), y6 = -z7,
   z6 = x6 x y6 (Gram-Schmidt), O6 = O7 - a7 x6.
2. Elbow: v = O6 - O2 with the fixed shoulder point O2 = (0, 0, d1); the law of cosines in triangle O2 O4 O6 gives
   theta, and He's elbow branch q4 = theta + beta - 2 pi.
3. Wrist: D = z5.(O2 - O6) = a4 sin q4 - d3 cos q4 - d5 depends on q4 alone; with (O2 - O6) = rho (cos f, sin f) in
   (x6, y6), rho sin(q6 + f) = D gives the two roots q6 = pi - asin(D/rho) - f and asin(D/rho) - f.
4. Elbow plane: z5 = sin q6 x6 + cos q6 y6, z4 = -(v x z5)/|v x z5|, x4 = z5 x z4, O4 = O6 + a4 x4 - d5 z5, and
   z3 = (d3 u - a4 u x z4) / L24^2 with u = O4 - O2, x3 = z3 x z4.
5. Shoulder: q2 = s atan2(|z3_xy|, z3_z), q1 = atan2(s z3_y, s z3_x), s = +-1; q3 = atan2(x3.z2, x3.x2);
   q5 = atan2(-x4.y5, x4.x5) with x5 = cos q6 x6 - sin q6 y6, y5 = -z6.
Rows of the (4, 7) solution array, in the order frankik's `ik_full` uses: (wrist root pi - asin, shoulder +),
(pi - asin, -), (asin, +), (asin, -); NaN rows where a joint is not strictly inside the given limits.

The chart (`phi_state`) reproduces `ExplicitManifold.try_phi`'s decision on frankik: u within the model's limits;
the follower target X_R = pre fk(q_L) X_grasp; q7 strictly inside the Panda range; the first IK row whose geometric
label (q2 > 0, w > 0, w = cos q5 (a4 (1 - cos q4) - d3 sin q4)) is the chart's; then that row is rejected when its
singularity measure |sin q2 sin(q4 - beta) w| < margin, when a joint is outside the model's limits, or when the
FK residual max |fk(q_R) - X_R| exceeds 1e-9. frankik snaps q2 to 0 (and q1 to its q_actual) where
|z3_z| > 0.99999; every such row fails the singularity margin or the FK check, so the kernel rejects that zone.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from workbench.kernels.kinematics import joint_range_into, joint_transforms_into

D1, D3, D5, A4, A7, D_FLANGE, D_TCP = 0.333, 0.316, 0.384, 0.0825, 0.088, 0.107, 0.1034
L24 = math.hypot(D3, A4)
L46 = math.hypot(D5, A4)
BETA = math.atan(D3 / A4) + math.atan(D5 / A4)  # He's elbow offset, 2.674586 rad
SHOULDER_SNAP_COS = 0.99999  # frankik sets q2 = 0 where |z3_z| exceeds this (|q2| < 4.5 mrad)
FK_RESIDUAL_MAX = 1e-9
REACH_SLACK = 1e-9  # m: `within_reach` rejects only this far beyond the arm's reach, far above any rounding
PANDA_Q_LO = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
PANDA_Q_HI = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
# modified DH rows (cos alpha, sin alpha, a, d), joints 1-7, with exact 0/+-1 for alpha in {0, +-pi/2}
DH = np.array([[1.0, 0.0, 0.0, 0.333], [0.0, -1.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.316], [0.0, 1.0, 0.0825, 0.0],
               [0.0, -1.0, -0.0825, 0.384], [0.0, 1.0, 0.0, 0.0], [0.0, 1.0, 0.088, 0.0]])
_SQRT_HALF = math.sqrt(0.5)  # cos(-pi/4) = -sin(-pi/4)
_TWO_PI = 2.0 * math.pi


# ------------------------------------------------------------------------------------------ small helpers
@nb.njit(cache=True, inline="always")
def _cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@nb.njit(cache=True, inline="always")
def mul_homogeneous(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out (4, 4) = A @ B for homogeneous transforms A, B (4, 4); out must not alias A or B."""
    for r in range(3):
        a0, a1, a2, a3 = A[r, 0], A[r, 1], A[r, 2], A[r, 3]
        for c in range(4):
            out[r, c] = a0 * B[0, c] + a1 * B[1, c] + a2 * B[2, c]
        out[r, 3] += a3
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


@nb.njit(cache=True)
def panda_tcp_into(q: np.ndarray, out: np.ndarray) -> None:
    """panda_hand_tcp pose (4, 4) in the arm's base frame for one arm's joints q (7,) rad (modified DH), into out."""
    for r in range(4):
        for c in range(4):
            out[r, c] = 1.0 if r == c else 0.0
    for i in range(7):
        ca, sa, a, d = DH[i, 0], DH[i, 1], DH[i, 2], DH[i, 3]
        c, s = math.cos(q[i]), math.sin(q[i])
        # A = [[c, -s, 0, a], [s ca, c ca, -sa, -sa d], [s sa, c sa, ca, ca d]]
        for r in range(3):
            t0, t1, t2 = out[r, 0], out[r, 1], out[r, 2]
            n0 = t0 * c + t1 * s * ca + t2 * s * sa
            n1 = -t0 * s + t1 * c * ca + t2 * c * sa
            n2 = -t1 * sa + t2 * ca
            out[r, 3] += t0 * a + (-t1 * sa + t2 * ca) * d
            out[r, 0], out[r, 1], out[r, 2] = n0, n1, n2
    # flange TransZ(0.107), then RotZ(-pi/4) TransZ(0.1034): the TCP sits 0.2104 m along z7
    for r in range(3):
        t0, t1, t2 = out[r, 0], out[r, 1], out[r, 2]
        out[r, 3] += t2 * (D_FLANGE + D_TCP)
        out[r, 0] = _SQRT_HALF * (t0 - t1)
        out[r, 1] = _SQRT_HALF * (t0 + t1)


# ------------------------------------------------------------------------------------------ inverse kinematics
@nb.njit(cache=True)
def panda_ik_into(F: np.ndarray, q7: float, q_lo: np.ndarray, q_hi: np.ndarray, out: np.ndarray) -> int:
    """All IK solutions on He's elbow branch of one Panda for the flange pose F (4, 4) (base frame) and joint 7 = q7.

    Writes out (4, 7) rad: rows (wrist root pi - asin, q2 > 0), (pi - asin, q2 < 0), (asin, q2 > 0),
    (asin, q2 < 0); a row is NaN where the pose is out of reach for this q7 or a joint is not strictly inside
    (q_lo, q_hi) (7,) each. q6 is wrapped by 2 pi once into the limits. Returns the number of finite rows.
    """
    return panda_ik_shoulder_into(F, q7, q_lo, q_hi, 0, out)


@nb.njit(cache=True, inline="always")
def panda_ik_shoulder_into(F: np.ndarray, q7: float, q_lo: np.ndarray, q_hi: np.ndarray, shoulder: int,
                           out: np.ndarray) -> int:
    """`panda_ik_into` restricted to the rows of one shoulder sign s = shoulder (+-1; 0: both): the other rows
    stay NaN. Row s = +1 has q2 = atan2(|z3_xy|, z3_z) >= 0 and s = -1 its negative."""
    for i in range(4):
        for j in range(7):
            out[i, j] = np.nan
    if not (q_lo[6] < q7 < q_hi[6]):
        return 0
    c7, s7 = math.cos(q7), math.sin(q7)
    x6x = F[0, 0] * c7 - F[0, 1] * s7
    x6y = F[1, 0] * c7 - F[1, 1] * s7
    x6z = F[2, 0] * c7 - F[2, 1] * s7
    nx = math.sqrt(x6x * x6x + x6y * x6y + x6z * x6z)
    x6x, x6y, x6z = x6x / nx, x6y / nx, x6z / nx
    z7x, z7y, z7z = F[0, 2], F[1, 2], F[2, 2]
    # z6 = x6 x y6 = z7 x x6 (normalized), y6 = z6 x x6: an orthonormal frame 6 even for a slightly skewed R
    z6x, z6y, z6z = _cross(z7x, z7y, z7z, x6x, x6y, x6z)
    nz = math.sqrt(z6x * z6x + z6y * z6y + z6z * z6z)
    z6x, z6y, z6z = z6x / nz, z6y / nz, z6z / nz
    y6x, y6y, y6z = _cross(z6x, z6y, z6z, x6x, x6y, x6z)
    o6x = F[0, 3] - D_FLANGE * z7x - A7 * x6x
    o6y = F[1, 3] - D_FLANGE * z7y - A7 * x6y
    o6z = F[2, 3] - D_FLANGE * z7z - A7 * x6z
    vx, vy, vz = o6x, o6y, o6z - D1  # v = O6 - O2
    ct = (L24 * L24 + L46 * L46 - (vx * vx + vy * vy + vz * vz)) / (2.0 * L24 * L46)
    if not (-1.0 <= ct <= 1.0):
        return 0
    q4 = math.acos(ct) + BETA - _TWO_PI
    if not (q_lo[3] < q4 < q_hi[3]):
        return 0
    dz = A4 * math.sin(q4) - D3 * math.cos(q4) - D5  # z5 . (O2 - O6)
    wx = -(vx * x6x + vy * x6y + vz * x6z)  # (O2 - O6) in (x6, y6)
    wy = -(vx * y6x + vy * y6y + vz * y6z)
    rho = math.hypot(wx, wy)
    if not rho > 0.0:
        return 0
    sd = dz / rho
    if not (-1.0 <= sd <= 1.0):
        return 0
    f = math.atan2(wy, wx)
    a = math.asin(sd)
    count = 0
    for root in range(2):
        q6 = (math.pi - a - f) if root == 0 else (a - f)
        if q6 <= q_lo[5]:
            q6 += _TWO_PI
        elif q6 >= q_hi[5]:
            q6 -= _TWO_PI
        if not (q_lo[5] < q6 < q_hi[5]):
            continue
        c6, s6 = math.cos(q6), math.sin(q6)
        z5x, z5y, z5z = s6 * x6x + c6 * y6x, s6 * x6y + c6 * y6y, s6 * x6z + c6 * y6z
        x5x, x5y, x5z = c6 * x6x - s6 * y6x, c6 * x6y - s6 * y6y, c6 * x6z - s6 * y6z
        # elbow plane normal z4 and frame 3
        n4x, n4y, n4z = _cross(vx, vy, vz, z5x, z5y, z5z)
        n4 = math.sqrt(n4x * n4x + n4y * n4y + n4z * n4z)
        if not n4 > 0.0:
            continue
        z4x, z4y, z4z = -n4x / n4, -n4y / n4, -n4z / n4
        x4x, x4y, x4z = _cross(z5x, z5y, z5z, z4x, z4y, z4z)
        ux = o6x + A4 * x4x - D5 * z5x
        uy = o6y + A4 * x4y - D5 * z5y
        uz = o6z + A4 * x4z - D5 * z5z - D1
        px, py, pz = _cross(ux, uy, uz, z4x, z4y, z4z)
        z3x, z3y, z3z = D3 * ux - A4 * px, D3 * uy - A4 * py, D3 * uz - A4 * pz
        n3 = math.sqrt(z3x * z3x + z3y * z3y + z3z * z3z)
        z3x, z3y, z3z = z3x / n3, z3y / n3, z3z / n3
        x3x, x3y, x3z = _cross(z3x, z3y, z3z, z4x, z4y, z4z)
        # q5 from x4 = cos q5 x5 - sin q5 y5, y5 = -z6
        q5 = math.atan2(x4x * z6x + x4y * z6y + x4z * z6z, x4x * x5x + x4y * x5y + x4z * x5z)
        q2a = math.atan2(math.hypot(z3x, z3y), z3z)
        for sh in range(2):
            s = 1.0 if sh == 0 else -1.0
            if shoulder != 0 and s != shoulder:
                continue
            q1 = math.atan2(s * z3y, s * z3x)
            q2 = s * q2a
            c1, s1, c2, s2 = math.cos(q1), math.sin(q1), math.cos(q2), math.sin(q2)
            # x2 = (c1 c2, s1 c2, -s2), z2 = (-s1, c1, 0); x3 = cos q3 x2 + sin q3 z2
            q3 = math.atan2(-s1 * x3x + c1 * x3y, c1 * c2 * x3x + s1 * c2 * x3y - s2 * x3z)
            if not (q_lo[0] < q1 < q_hi[0] and q_lo[1] < q2 < q_hi[1] and q_lo[2] < q3 < q_hi[2]
                    and q_lo[4] < q5 < q_hi[4]):
                continue
            row = 2 * root + sh
            out[row, 0] = q1
            out[row, 1] = q2
            out[row, 2] = q3
            out[row, 3] = q4
            out[row, 4] = q5
            out[row, 5] = q6
            out[row, 6] = q7
            count += 1
    return count


@nb.njit(cache=True)
def panda_ik_batch(F: np.ndarray, q7: np.ndarray, q_lo: np.ndarray, q_hi: np.ndarray) -> np.ndarray:
    """`panda_ik_into` for flange poses F (N, 4, 4) and joint-7 angles q7 (N,): solutions (N, 4, 7), NaN rows."""
    n = F.shape[0]
    out = np.empty((n, 4, 7))
    for i in range(n):
        panda_ik_into(F[i], q7[i], q_lo, q_hi, out[i])
    return out


# ------------------------------------------------------------------------------------------ the chart
@nb.njit(cache=True, inline="always")
def wrist_factor(q4: float, q5: float) -> float:
    """x5 . (O2 - O6) (m) from q4, q5: the wrist factor of det J_{1:6}; its sign is the wrist label."""
    return math.cos(q5) * (A4 * (1.0 - math.cos(q4)) - D3 * math.sin(q4))


@nb.njit(cache=True)
def phi_state(u: np.ndarray, frames: np.ndarray, limits: np.ndarray, shoulder: int, wrist: int, margin: float,
              work: np.ndarray, sols: np.ndarray, q: np.ndarray) -> bool:
    """phi(u) for one u (8,) = (q_L (7,), q_R7) rad into q (14,); False (q undefined) outside the chart.

    frames (6, 4, 4): pre = B_R^-1 B_L (left base in the right base frame), X_grasp (right TCP in the left TCP
    frame), tcp_to_ik (the flange in the TCP frame); then, for `phi_frames_state`, B_R^-1 (the world in the right
    base frame), the right TCP target in the left joint-7 frame (the left TCP placement times X_grasp) and the right
    TCP in the right joint-7 frame. limits (6, 8): rows u_lo, u_hi (the model's limits of u), follower q_lo, q_hi
    (7 + pad), Panda q_lo, q_hi (7 + pad; frankik's strict filter). shoulder, wrist: +-1, the chart's branch label.
    margin: minimum singularity measure (m). work (4, 4, 4) and sols (4, 7): scratch.
    """
    if not _in_domain(u, limits):
        return False
    goal = work[1]
    panda_tcp_into(u[:7], work[0])
    mul_homogeneous(frames[0], work[0], work[2])
    mul_homogeneous(work[2], frames[1], goal)  # follower TCP target in its base frame
    r = _chart_row(u, goal, frames, limits, shoulder, wrist, margin, work, sols)
    if r < 0:
        return False
    panda_tcp_into(sols[r], work[3])
    if not _reaches(work[3], goal):
        return False
    for j in range(7):
        q[j] = u[j]
        q[7 + j] = sols[r, j]
    return True


@nb.njit(cache=True)
def phi_frames_state(u: np.ndarray, frames: np.ndarray, limits: np.ndarray, shoulder: int, wrist: int,
                     margin: float, placements: np.ndarray, parents: np.ndarray, work: np.ndarray, sols: np.ndarray,
                     q: np.ndarray, T: np.ndarray) -> bool:
    """`phi_state` on the bimanual model's joint frames: q (14,) = phi(u), and T (14, 4, 4) the world poses of its
    joint frames (`kinematics.joint_transforms_into`; placements, parents as there), for a collision test of q
    without its own forward kinematics. The leader's TCP and the follower's FK check come from the same frames
    (frames rows 3-5, see `phi_state`) instead of the DH chains: the same decisions, q equal to rounding. False
    (q, T undefined) outside the chart."""
    if not _in_domain(u, limits):
        return False
    goal = work[1]
    joint_range_into(u, placements, parents, T, 0, 7)
    mul_homogeneous(frames[3], T[6], work[2])
    mul_homogeneous(work[2], frames[4], goal)  # follower TCP target in its base frame
    r = _chart_row(u, goal, frames, limits, shoulder, wrist, margin, work, sols)
    if r < 0:
        return False
    for j in range(7):
        q[j] = u[j]
        q[7 + j] = sols[r, j]
    joint_range_into(q, placements, parents, T, 7, 14)
    mul_homogeneous(frames[3], T[13], work[2])
    mul_homogeneous(work[2], frames[5], work[3])  # the follower's TCP in its base frame
    return _reaches(work[3], goal)


@nb.njit(cache=True, inline="always")
def _in_domain(u, limits):
    """u (8,) within the model's limits of u (limits rows 0, 1)."""
    for i in range(8):  # noqa: SIM110 - a loop: numba compiles no generator into all()
        if not (limits[0, i] <= u[i] <= limits[1, i]):
            return False
    return True


@nb.njit(cache=True, inline="always")
def _reaches(X, goal):
    """The FK check: every entry of the follower's TCP pose X (4, 4) within FK_RESIDUAL_MAX of the target goal."""
    for a in range(3):
        for b in range(4):
            if abs(X[a, b] - goal[a, b]) > FK_RESIDUAL_MAX:
                return False
    return True


@nb.njit(cache=True, inline="always")
def _chart_row(u, goal, frames, limits, shoulder, wrist, margin, work, sols):
    """The IK row (into sols) of the follower TCP target goal (4, 4, follower base frame) that phi takes, before its
    FK check: the first row with the chart's label, if it clears the shoulder snap, the singularity margin and the
    model's limits; -1 when there is none."""
    mul_homogeneous(goal, frames[2], work[2])  # the target as the flange pose the IK takes
    panda_ik_shoulder_into(work[2], u[7], limits[4], limits[5], shoulder, sols)  # the rows of the chart's sign
    shoulder_positive = shoulder > 0
    wrist_positive = wrist > 0
    for r in range(4):
        q2, q4, q5 = sols[r, 1], sols[r, 3], sols[r, 4]
        if q2 != q2 or (q2 > 0.0) != shoulder_positive:
            continue
        w = wrist_factor(q4, q5)
        if (w > 0.0) != wrist_positive:
            continue
        if abs(math.cos(q2)) > SHOULDER_SNAP_COS:
            return -1  # frankik's snapped shoulder: fails the margin or the FK check there
        if abs(math.sin(q2) * math.sin(q4 - BETA) * w) < margin:
            return -1
        for j in range(7):
            if not (limits[2, j] <= sols[r, j] <= limits[3, j]):
                return -1
        return r
    return -1


@nb.njit(cache=True)
def phi_one(u: np.ndarray, frames: np.ndarray, limits: np.ndarray, shoulder: int, wrist: int, margin: float,
            q: np.ndarray) -> bool:
    """`phi_state` with its own scratch: phi(u) (8,) into q (14,), True inside the chart."""
    work = np.empty((4, 4, 4))
    sols = np.empty((4, 7))
    return phi_state(u, frames, limits, shoulder, wrist, margin, work, sols, q)


@nb.njit(cache=True, inline="always")
def within_reach(u: np.ndarray, frames: np.ndarray) -> bool:
    """A necessary condition of `phi_state(u)` for a sampler's draw u (8,): False says u is certainly outside the
    chart, True says nothing. The follower's joint-7 origin O7 for the grasp pose (frames as in `phi_state`) must
    lie within L24 + L46 + A7 (+ REACH_SLACK) of its shoulder O2 = (0, 0, D1): the IK needs |O6 - O2| <= L24 + L46
    (the elbow's triangle) and |O7 - O6| = A7. O7 is one point carried through the leader's chain (its seven cosines
    and sines, no frame products), so a draw it rejects costs about a third of phi's rejection; it rejects ~73 % of
    the parameter box's draws (of which ~4.6 % lie in the chart)."""
    G, X, P = frames[2], frames[1], frames[0]
    c0 = G[0, 3] - D_FLANGE * G[0, 2]  # O7 in the follower's TCP frame, then in the leader's TCP frame
    c1 = G[1, 3] - D_FLANGE * G[1, 2]
    c2 = G[2, 3] - D_FLANGE * G[2, 2]
    a = X[0, 0] * c0 + X[0, 1] * c1 + X[0, 2] * c2 + X[0, 3]
    b = X[1, 0] * c0 + X[1, 1] * c1 + X[1, 2] * c2 + X[1, 3]
    c = X[2, 0] * c0 + X[2, 1] * c1 + X[2, 2] * c2 + X[2, 3]
    x0, x1, x2 = _SQRT_HALF * (a + b), _SQRT_HALF * (b - a), c + D_FLANGE + D_TCP  # in the leader's frame 7
    for i in range(6, -1, -1):  # frame i to frame i - 1, as `panda_tcp_into` composes them
        ca, sa, ai, di = DH[i, 0], DH[i, 1], DH[i, 2], DH[i, 3]
        co, si = math.cos(u[i]), math.sin(u[i])
        t = si * x0 + co * x1
        x0, x1, x2 = co * x0 - si * x1 + ai, ca * t - sa * x2 - sa * di, sa * t + ca * x2 + ca * di
    p0 = P[0, 0] * x0 + P[0, 1] * x1 + P[0, 2] * x2 + P[0, 3]  # in the follower's base frame, from O2
    p1 = P[1, 0] * x0 + P[1, 1] * x1 + P[1, 2] * x2 + P[1, 3]
    p2 = P[2, 0] * x0 + P[2, 1] * x1 + P[2, 2] * x2 + P[2, 3] - D1
    return math.sqrt(p0 * p0 + p1 * p1 + p2 * p2) <= L24 + L46 + A7 + REACH_SLACK


@nb.njit(cache=True)
def _phi_rows(U: np.ndarray, frames: np.ndarray, limits: np.ndarray, shoulder: int, wrist: int, margin: float,
              reach_first: bool) -> tuple[np.ndarray, np.ndarray]:
    """phi of each row of U (N, 8) as `phi_batch` gives it; with `reach_first`, a row that `within_reach` rejects is
    outside without phi (the same answer, cheaper for a sampler's draws)."""
    n = U.shape[0]
    Q = np.empty((n, 14))
    ok = np.zeros(n, dtype=np.bool_)
    work = np.empty((4, 4, 4))
    sols = np.empty((4, 7))
    for i in range(n):
        ok[i] = (not reach_first or within_reach(U[i], frames)) and phi_state(U[i], frames, limits, shoulder, wrist,
                                                                              margin, work, sols, Q[i])
        if not ok[i]:
            for j in range(14):
                Q[i, j] = np.nan
    return Q, ok


@nb.njit(cache=True)
def phi_draws(U: np.ndarray, frames: np.ndarray, limits: np.ndarray, shoulder: int, wrist: int,
              margin: float) -> tuple[np.ndarray, np.ndarray]:
    """`phi_batch` for a sampler's draws U (N, 8): the same (Q, ok), each row first tested by `within_reach`."""
    return _phi_rows(U, frames, limits, shoulder, wrist, margin, True)


@nb.njit(cache=True)
def phi_batch(U: np.ndarray, frames: np.ndarray, limits: np.ndarray, shoulder: int, wrist: int,
              margin: float) -> tuple[np.ndarray, np.ndarray]:
    """phi of each row of U (N, 8): configurations (N, 14) rad (NaN rows outside the chart) and ok (N,) bool.
    Arguments as in `phi_state`."""
    return _phi_rows(U, frames, limits, shoulder, wrist, margin, False)


# ------------------------------------------------------------------------------------------ Jacobians and Dphi
@nb.njit(cache=True, inline="always")
def tcp_poses_into(q: np.ndarray, placements: np.ndarray, parents: np.ndarray, tcp: np.ndarray, T: np.ndarray,
                   X: np.ndarray) -> None:
    """World poses of both TCPs for one configuration q (14,) rad of the bimanual model.

    placements (14, 4, 4), parents (14,): `BimanualPanda.kinematic_arrays()`; joints 0-6 are the left arm, 7-13 the
    right. tcp (2, 4, 4): each TCP frame in its arm's joint-7 frame (pinocchio's frame placement). Writes T
    (14, 4, 4), the joint frames (world), and X (2, 4, 4), the TCP poses (world; left, right).
    """
    joint_transforms_into(q, placements, parents, T)
    mul_homogeneous(T[6], tcp[0], X[0])
    mul_homogeneous(T[13], tcp[1], X[1])


@nb.njit(cache=True, inline="always")
def body_jacobians_into(T: np.ndarray, X: np.ndarray, J: np.ndarray) -> None:
    """Body (LOCAL) Jacobians J (2, 6, 7) of both TCPs over each arm's own joints, (v; w) order, from the joint
    frames T (14, 4, 4) and TCP poses X (2, 4, 4) of `tcp_poses_into`: column j = (R^T (z_j x (p - o_j)), R^T z_j)
    for the TCP's (R, p) and joint j's axis z_j through o_j (every joint is revolute about its own z)."""
    for arm in range(2):
        base = 7 * arm
        Xa = X[arm]
        px, py, pz = Xa[0, 3], Xa[1, 3], Xa[2, 3]
        for j in range(7):
            Tj = T[base + j]
            zx, zy, zz = Tj[0, 2], Tj[1, 2], Tj[2, 2]
            vx, vy, vz = _cross(zx, zy, zz, px - Tj[0, 3], py - Tj[1, 3], pz - Tj[2, 3])
            for r in range(3):
                J[arm, r, j] = Xa[0, r] * vx + Xa[1, r] * vy + Xa[2, r] * vz
                J[arm, 3 + r, j] = Xa[0, r] * zx + Xa[1, r] * zy + Xa[2, r] * zz


@nb.njit(cache=True)
def tcp_poses_and_jacobians_into(q: np.ndarray, placements: np.ndarray, parents: np.ndarray, tcp: np.ndarray,
                                 T: np.ndarray, X: np.ndarray, J: np.ndarray) -> None:
    """`tcp_poses_into` then `body_jacobians_into`: T (14, 4, 4), X (2, 4, 4) and J (2, 6, 7) for q (14,)."""
    tcp_poses_into(q, placements, parents, tcp, T, X)
    body_jacobians_into(T, X, J)


@nb.njit(cache=True)
def tcp_poses_and_jacobians_batch(Q: np.ndarray, placements: np.ndarray, parents: np.ndarray,
                                  tcp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World TCP poses (N, 2, 4, 4) and body Jacobians (N, 2, 6, 7) for configurations Q (N, 14)."""
    n = Q.shape[0]
    X = np.empty((n, 2, 4, 4))
    J = np.empty((n, 2, 6, 7))
    T = np.empty((14, 4, 4))
    for i in range(n):
        tcp_poses_and_jacobians_into(Q[i], placements, parents, tcp, T, X[i], J[i])
    return X, J


@nb.njit(cache=True)
def lu_solve_into(A: np.ndarray, B: np.ndarray) -> bool:
    """Solve A X = B in place by Gaussian elimination with partial pivoting: A (n, n) is overwritten by its LU
    factors, B (n, m) by X. False (B undefined) when a pivot is exactly zero."""
    n = A.shape[0]
    m = B.shape[1]
    for k in range(n):
        p = k
        best = abs(A[k, k])
        for i in range(k + 1, n):
            if abs(A[i, k]) > best:
                best = abs(A[i, k])
                p = i
        if best == 0.0:
            return False
        if p != k:
            for j in range(n):
                A[k, j], A[p, j] = A[p, j], A[k, j]
            for j in range(m):
                B[k, j], B[p, j] = B[p, j], B[k, j]
        inv = 1.0 / A[k, k]
        for i in range(k + 1, n):
            f = A[i, k] * inv
            A[i, k] = f
            for j in range(k + 1, n):
                A[i, j] -= f * A[k, j]
            for j in range(m):
                B[i, j] -= f * B[k, j]
    for k in range(n - 1, -1, -1):
        for j in range(m):
            s = B[k, j]
            for i in range(k + 1, n):
                s -= A[k, i] * B[i, j]
            B[k, j] = s / A[k, k]
    return True


@nb.njit(cache=True)
def dphi_state(q: np.ndarray, placements: np.ndarray, parents: np.ndarray, tcp: np.ndarray, ad_grasp_inv: np.ndarray,
               T: np.ndarray, X: np.ndarray, J: np.ndarray, A: np.ndarray, rhs: np.ndarray, D: np.ndarray) -> bool:
    """Dphi (14, 8) at q = phi(u) (14,) into D, by the inverse function theorem:
    D = [[I_7, 0], [J6^-1 Ad(X_grasp^-1) J_L^b, -J6^-1 j7], [0, 1]] with the follower's J6 = J_R^b[:, :6],
    j7 = J_R^b[:, 6]. ad_grasp_inv (6, 6): Ad(X_grasp^-1), (v; w) order; the model arrays as in
    `tcp_poses_and_jacobians_into`. Scratch: T (14, 4, 4), X (2, 4, 4), J (2, 6, 7), A (6, 6), rhs (6, 8).
    False (D undefined) when J6 is exactly singular."""
    joint_transforms_into(q, placements, parents, T)
    return dphi_frames(T, tcp, ad_grasp_inv, X, J, A, rhs, D)


@nb.njit(cache=True)
def dphi_frames(T: np.ndarray, tcp: np.ndarray, ad_grasp_inv: np.ndarray, X: np.ndarray, J: np.ndarray,
                A: np.ndarray, rhs: np.ndarray, D: np.ndarray) -> bool:
    """`dphi_state` at the configuration whose joint frames are T (14, 4, 4) (from `phi_frames_state`): the TCP
    poses into X and the body Jacobians into J from T, then Dphi into D (14, 8). False when J6 is exactly
    singular."""
    mul_homogeneous(T[6], tcp[0], X[0])
    mul_homogeneous(T[13], tcp[1], X[1])
    body_jacobians_into(T, X, J)
    for r in range(6):
        for c in range(7):
            s = 0.0
            for k in range(6):
                s += ad_grasp_inv[r, k] * J[0, k, c]
            rhs[r, c] = s
        rhs[r, 7] = -J[1, r, 6]
        for c in range(6):
            A[r, c] = J[1, r, c]
    if not lu_solve_into(A, rhs):
        return False
    for r in range(14):
        for c in range(8):
            D[r, c] = 0.0
    for i in range(7):
        D[i, i] = 1.0
    D[13, 7] = 1.0
    for r in range(6):
        for c in range(8):
            D[7 + r, c] = rhs[r, c]
    return True


@nb.njit(cache=True)
def dphi_scratch():
    """The scratch of `dphi_state`: T (14, 4, 4), X (2, 4, 4), J (2, 6, 7), A (6, 6), rhs (6, 8)."""
    return np.empty((14, 4, 4)), np.empty((2, 4, 4)), np.empty((2, 6, 7)), np.empty((6, 6)), np.empty((6, 8))


@nb.njit(cache=True)
def dphi_one(q: np.ndarray, placements: np.ndarray, parents: np.ndarray, tcp: np.ndarray,
             ad_grasp_inv: np.ndarray, D: np.ndarray) -> bool:
    """`dphi_state` with its own scratch, for one configuration q (14,): Dphi into D (14, 8)."""
    T, X, J, A, rhs = dphi_scratch()
    return dphi_state(q, placements, parents, tcp, ad_grasp_inv, T, X, J, A, rhs, D)


@nb.njit(cache=True)
def dphi_batch(Q: np.ndarray, placements: np.ndarray, parents: np.ndarray, tcp: np.ndarray,
               ad_grasp_inv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dphi (N, 14, 8) at configurations Q (N, 14) on the chart, and ok (N,) (False: J6 exactly singular, NaN)."""
    n = Q.shape[0]
    out = np.empty((n, 14, 8))
    ok = np.zeros(n, dtype=np.bool_)
    T, X, J, A, rhs = dphi_scratch()
    for i in range(n):
        ok[i] = dphi_state(Q[i], placements, parents, tcp, ad_grasp_inv, T, X, J, A, rhs, out[i])
        if not ok[i]:
            out[i, :, :] = np.nan
    return out, ok
