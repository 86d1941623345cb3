"""The joint-space mass matrix M(q) of a tree of revolute-z joints (the bimanual Panda), compiled with numba.

The model arrays are those of `workbench.kernels.kinematics` (placements (J, 4, 4), parents (J,)) plus the body each
joint moves (`BimanualPanda.inertia_arrays`): mass (J,) kg, com (J, 3) m and inertia (J, 3, 3) kg m^2 about the
centre of mass, both in the joint's frame, and armature (J,) kg m^2 (the rotor inertia added to M's diagonal).

Written from the composite-rigid-body algorithm, in world coordinates. Each subtree s (a joint and everything it
carries) has, about the world origin O: mass m_s, first moment h_s = sum m_b c_b and rotational inertia
I_s = sum (R_b I_b R_b^T + m_b (|c_b|^2 I - c_b c_b^T)) over its bodies b (world centre of mass c_b, frame R_b).
Joint j's unit twist at O is (w, v) = (z_j, o_j x z_j) for its world axis z_j through o_j; its subtree's momentum
under it is L = I_s w + h_s x v (angular, about O) and P = m_s v - h_s x w (linear). Then
    M[i, j] = M[j, i] = z_i . L + (o_i x z_i) . P   for i = j and every ancestor i of j,
M[j, j] gains armature[j], and M[i, j] = 0 where neither joint carries the other (the two arms' blocks).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from workbench.kernels.kinematics import joint_transforms_into

# bodies (mass, com, inertia, armature) to pass where a kernel's `kinetic` flag is False: never read
NO_BODIES = (np.zeros(14), np.zeros((14, 3)), np.zeros((14, 3, 3)), np.zeros(14))


@nb.njit(cache=True)
def mass_matrix_into(q: np.ndarray, placements: np.ndarray, parents: np.ndarray, mass: np.ndarray, com: np.ndarray,
                     inertia: np.ndarray, armature: np.ndarray, T: np.ndarray, composite: np.ndarray,
                     out: np.ndarray) -> None:
    """M(q) (J, J) into out for one configuration q (J,) rad. Scratch: T (J, 4, 4) (the joint frames, world),
    composite (J, 13) (each subtree's m_s, h_s (3,) and I_s (3, 3) row-major)."""
    joint_transforms_into(q, placements, parents, T)
    mass_matrix_frames(T, parents, mass, com, inertia, armature, composite, out)


@nb.njit(cache=True)
def mass_matrix_frames(T: np.ndarray, parents: np.ndarray, mass: np.ndarray, com: np.ndarray, inertia: np.ndarray,
                       armature: np.ndarray, composite: np.ndarray, out: np.ndarray) -> None:
    """`mass_matrix_into` at the configuration whose joint frames (world) are T (J, 4, 4)."""
    n = T.shape[0]
    for j in range(n):
        R = T[j]
        m = mass[j]
        # the body's centre of mass c and its inertia R I R^T, world frame
        c0 = R[0, 0] * com[j, 0] + R[0, 1] * com[j, 1] + R[0, 2] * com[j, 2] + R[0, 3]
        c1 = R[1, 0] * com[j, 0] + R[1, 1] * com[j, 1] + R[1, 2] * com[j, 2] + R[1, 3]
        c2 = R[2, 0] * com[j, 0] + R[2, 1] * com[j, 1] + R[2, 2] * com[j, 2] + R[2, 3]
        cc = c0 * c0 + c1 * c1 + c2 * c2
        cv = (c0, c1, c2)
        composite[j, 0] = m
        composite[j, 1] = m * c0
        composite[j, 2] = m * c1
        composite[j, 3] = m * c2
        for r in range(3):
            for s in range(3):
                t = 0.0
                for a in range(3):
                    t += R[r, a] * (inertia[j, a, 0] * R[s, 0] + inertia[j, a, 1] * R[s, 1]
                                    + inertia[j, a, 2] * R[s, 2])
                composite[j, 4 + 3 * r + s] = t + m * ((cc if r == s else 0.0) - cv[r] * cv[s])
    for j in range(n - 1, -1, -1):  # parents[j] < j: children are summed into their parent before it is read
        p = parents[j]
        if p >= 0:
            for k in range(13):
                composite[p, k] += composite[j, k]
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.0
    for j in range(n):
        Tj = T[j]
        wx, wy, wz = Tj[0, 2], Tj[1, 2], Tj[2, 2]
        ox, oy, oz = Tj[0, 3], Tj[1, 3], Tj[2, 3]
        vx, vy, vz = oy * wz - oz * wy, oz * wx - ox * wz, ox * wy - oy * wx
        C = composite[j]
        m, hx, hy, hz = C[0], C[1], C[2], C[3]
        Lx = C[4] * wx + C[5] * wy + C[6] * wz + (hy * vz - hz * vy)
        Ly = C[7] * wx + C[8] * wy + C[9] * wz + (hz * vx - hx * vz)
        Lz = C[10] * wx + C[11] * wy + C[12] * wz + (hx * vy - hy * vx)
        Px = m * vx - (hy * wz - hz * wy)
        Py = m * vy - (hz * wx - hx * wz)
        Pz = m * vz - (hx * wy - hy * wx)
        out[j, j] = wx * Lx + wy * Ly + wz * Lz + vx * Px + vy * Py + vz * Pz + armature[j]
        i = parents[j]
        while i >= 0:
            Ti = T[i]
            zx, zy, zz = Ti[0, 2], Ti[1, 2], Ti[2, 2]
            px, py, pz = Ti[0, 3], Ti[1, 3], Ti[2, 3]
            ux, uy, uz = py * zz - pz * zy, pz * zx - px * zz, px * zy - py * zx
            e = zx * Lx + zy * Ly + zz * Lz + ux * Px + uy * Py + uz * Pz
            out[i, j] = e
            out[j, i] = e
            i = parents[i]


@nb.njit(cache=True)
def mass_matrix_batch(Q: np.ndarray, placements: np.ndarray, parents: np.ndarray, mass: np.ndarray,
                      com: np.ndarray, inertia: np.ndarray, armature: np.ndarray) -> np.ndarray:
    """M(q) (N, J, J) for configurations Q (N, J) rad."""
    n = placements.shape[0]
    out = np.empty((Q.shape[0], n, n))
    T = np.empty((n, 4, 4))
    composite = np.empty((n, 13))
    for k in range(Q.shape[0]):
        mass_matrix_into(Q[k], placements, parents, mass, com, inertia, armature, T, composite, out[k])
    return out


@nb.njit(cache=True)
def metric_norm(q: np.ndarray, v: np.ndarray, kinetic: bool, placements: np.ndarray, parents: np.ndarray,
                mass: np.ndarray, com: np.ndarray, inertia: np.ndarray, armature: np.ndarray, T: np.ndarray,
                composite: np.ndarray, G: np.ndarray, framed: bool = False) -> float:
    """|v|_G(q) = sqrt(v^T G(q) v) for a joint velocity v (J,) at q (J,): G the identity, or with `kinetic` the mass
    matrix M(q) (`mass_matrix_into` on the bodies, unread when not kinetic; scratch T, composite as there, G (J, J)).
    `framed`: T holds q's joint frames already."""
    n = v.shape[0]
    total = 0.0
    if kinetic:
        if framed:
            mass_matrix_frames(T, parents, mass, com, inertia, armature, composite, G)
        else:
            mass_matrix_into(q, placements, parents, mass, com, inertia, armature, T, composite, G)
        for r in range(n):
            s = 0.0
            for c in range(n):
                s += G[r, c] * v[c]
            total += v[r] * s
    else:
        for r in range(n):
            total += v[r] * v[r]
    return math.sqrt(total)
