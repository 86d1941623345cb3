"""Forward kinematics of a serial tree of revolute-z joints (the bimanual Panda model), compiled with numba.

The model is given as arrays (see `BimanualPanda.kinematic_arrays`):
    placements (J, 4, 4)  each joint's frame in its parent joint's frame at q = 0 (pinocchio's jointPlacements)
    parents    (J,)       the parent joint's index in these arrays, -1 for the world; parents[j] < j
Joint j turns about its own z axis by q[j] (radians), so its world pose is T_parent @ placement_j @ Rz(q[j]).
Every joint of the Panda is revolute about z in pinocchio's URDF import (JointModelRZ), so this covers the model.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, _nrt=False, inline="always")
def joint_transforms_into(q: np.ndarray, placements: np.ndarray, parents: np.ndarray, out: np.ndarray) -> None:
    """World poses of every joint frame for one configuration, written into out (J, 4, 4).

    q (J,) rad; placements (J, 4, 4); parents (J,) int, -1 = world.
    """
    joint_range_into(q, placements, parents, out, 0, placements.shape[0])


@nb.njit(cache=True, _nrt=False, inline="always")
def joint_range_into(q: np.ndarray, placements: np.ndarray, parents: np.ndarray, out: np.ndarray, first: int,
                     end: int) -> None:
    """`joint_transforms_into` for joints first..end-1 alone, whose parents are before `first` (already in out) or
    the world: one arm of the bimanual model (0..6 left, 7..13 right). q holds at least `end` angles (rad)."""
    for j in range(first, end):
        c = np.cos(q[j])
        s = np.sin(q[j])
        p = parents[j]
        for r in range(3):
            # row r of M = parent @ placement (the joint frame before its rotation)
            if p < 0:
                m0 = placements[j, r, 0]
                m1 = placements[j, r, 1]
                m2 = placements[j, r, 2]
                m3 = placements[j, r, 3]
            else:
                a0 = out[p, r, 0]
                a1 = out[p, r, 1]
                a2 = out[p, r, 2]
                m0 = a0 * placements[j, 0, 0] + a1 * placements[j, 1, 0] + a2 * placements[j, 2, 0]
                m1 = a0 * placements[j, 0, 1] + a1 * placements[j, 1, 1] + a2 * placements[j, 2, 1]
                m2 = a0 * placements[j, 0, 2] + a1 * placements[j, 1, 2] + a2 * placements[j, 2, 2]
                m3 = a0 * placements[j, 0, 3] + a1 * placements[j, 1, 3] + a2 * placements[j, 2, 3] + out[p, r, 3]
            # M @ Rz(q): x' = c x + s y, y' = -s x + c y; z and the translation are unchanged
            out[j, r, 0] = c * m0 + s * m1
            out[j, r, 1] = -s * m0 + c * m1
            out[j, r, 2] = m2
            out[j, r, 3] = m3
        out[j, 3, 0] = 0.0
        out[j, 3, 1] = 0.0
        out[j, 3, 2] = 0.0
        out[j, 3, 3] = 1.0


@nb.njit(cache=True)
def joint_transforms_batch(Q: np.ndarray, placements: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """World poses (N, J, 4, 4) of every joint frame for configurations Q (N, J) rad."""
    N = Q.shape[0]
    J = placements.shape[0]
    out = np.empty((N, J, 4, 4))
    for i in range(N):
        joint_transforms_into(Q[i], placements, parents, out[i])
    return out


def joint_transforms(q: np.ndarray, placements: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """World poses (J, 4, 4) of every joint frame for one configuration q (J,) rad."""
    out = np.empty((placements.shape[0], 4, 4))
    joint_transforms_into(np.ascontiguousarray(q, dtype=np.float64), placements, parents, out)
    return out


@nb.njit(cache=True)
def point_normal_rows(Q: np.ndarray, state: np.ndarray, joints: np.ndarray, points: np.ndarray, normals: np.ndarray,
                      placements: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """n_k^T dp_k/dq (K, J) for world points p_k = points[k] (K, 3) fixed to joint array index joints[k] (-1: the
    world, a zero row) at configuration Q[state[k]] (rows of one state consecutive or not), along n_k = normals[k]:
    column i is z_i . ((p_k - o_i) x n_k) for joint i and each of its ancestors (z_i, o_i: joint i's world z axis
    and origin), zero for the other joints. The forward kinematics is computed once per run of equal states."""
    K = state.shape[0]
    J = placements.shape[0]
    out = np.zeros((K, J))
    T = np.empty((J, 4, 4))
    last = -1
    for k in range(K):
        s = state[k]
        if s != last:
            joint_transforms_into(Q[s], placements, parents, T)
            last = s
        px, py, pz = points[k, 0], points[k, 1], points[k, 2]
        nx, ny, nz = normals[k, 0], normals[k, 1], normals[k, 2]
        i = joints[k]
        while i >= 0:
            rx = px - T[i, 0, 3]
            ry = py - T[i, 1, 3]
            rz = pz - T[i, 2, 3]
            cx = ry * nz - rz * ny
            cy = rz * nx - rx * nz
            cz = rx * ny - ry * nx
            out[k, i] = T[i, 0, 2] * cx + T[i, 1, 2] * cy + T[i, 2, 2] * cz
            i = parents[i]
    return out
