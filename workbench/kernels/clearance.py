"""The clearance penalty of a batch of configurations in one compiled call: the path objective's clearance term
(`workbench.planning.path_objective`), from the sphere gate to the gradient rows without leaving compiled code.

For each configuration q of S (N, J) rad: the exact pairs the sphere gate cannot clear at its margins
(`kernels.spheres.uncertain_pairs_frames`, each body pair standing for the exact pairs member_list[member_start[p]:
member_start[p + 1]]), their distances d and witness points p_a, p_b by GJK on the exact checker's vertex sets
(`kernels.hulls.closest_points`), and for every pair with gap = (margin + buffer - d) / buffer > 0 the penalty gap^2
and its gradient in q: -2 gap / buffer times the witness row n^T (J_{p_b} - J_{p_a}), n = (p_b - p_a) / d (the row of
`ClearanceModel.witness_rows_batch`). One forward kinematics per configuration serves the gate, GJK and the rows
(none for the configurations whose joint frames the caller gives, `penalty_frames_batch`).

Arrays after S: the gate's members (member_start (P + 1,), member_list) and certainly-free arguments
(`kernels.spheres`: placements .. pair_margin), then pair_geoms (M, 2) the two geometries of each exact pair,
pair_joints (M, 2) their parent joints' array indices (-1: the world), the exact checker's vertex sets (geom_info,
geom_local, vertices, as `kernels.hulls.closest_points_batch` takes them), margins (M,) m each exact pair's margin,
buffer (m) and the GJK iteration cap.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from workbench.kernels.hulls import closest_points_bounds, geometry_pose
from workbench.kernels.kinematics import joint_transforms_into
from workbench.kernels.spheres import checker_scratch, uncertain_pairs_frames

PENALIZED, TOUCHING, COLLIDING = 0, 1, 2


@nb.njit(cache=True, _nrt=False, inline="always")
def _add_point_row(g, T, parents, joint, p, nx, ny, nz, w):
    """g += w n^T dp/dq for the world point p (3,) fixed to array joint `joint` (-1: the world, nothing)."""
    i = joint
    while i >= 0:
        rx = p[0] - T[i, 0, 3]
        ry = p[1] - T[i, 1, 3]
        rz = p[2] - T[i, 2, 3]
        g[i] += w * (T[i, 0, 2] * (ry * nz - rz * ny) + T[i, 1, 2] * (rz * nx - rx * nz)
                     + T[i, 2, 2] * (rx * ny - ry * nx))
        i = parents[i]


@nb.njit(cache=True)
def penalty_batch(S, member_start, member_list, placements, parents, sph_parent, sph_local, body_info, box_parent,
                  box_local, box_half, pair_ab, pair_margin, pair_geoms, pair_joints, geom_info, geom_local, vertices,
                  margins, buffer, max_iterations):
    """(status, total, G) for configurations S (N, J) rad: total = the sum of gap^2 over every penalized pair of
    every configuration (unitless), G (N, J) each configuration's gradient of its share in its q (1/rad); status
    PENALIZED, or TOUCHING when some gated pair touches or overlaps (GJK gives no witness there; the caller asks the
    exact checker, and total and G are then incomplete)."""
    status, total, G, _ = penalty_frames_batch(S, np.empty((0, placements.shape[0], 4, 4)), 0, 0.0, member_start,
                                               member_list, placements, parents, sph_parent, sph_local, body_info,
                                               box_parent, box_local, box_half, pair_ab, pair_margin, pair_geoms,
                                               pair_joints, geom_info, geom_local, vertices, margins, buffer,
                                               max_iterations)
    return status, total, G


@nb.njit(cache=True)
def penalty_frames_batch(S, TS, decided, tolerance, member_start, member_list, placements, parents, sph_parent,
                         sph_local, body_info, box_parent, box_local, box_half, pair_ab, pair_margin, pair_geoms,
                         pair_joints, geom_info, geom_local, vertices, margins, buffer, max_iterations):
    """`penalty_batch`, (status, total, G, cls), where the first len(TS) configurations come with their joint frames
    TS (K, J, 4, 4) (as `kinematics.joint_transforms_into` gives them, e.g. from `chart.phi_frames_state`; the
    forward kinematics runs only for S[K:]), and where the first `decided` configurations are also classified as the
    collision checker classifies states (`kernels.spheres.classify_batch`), on the same GJK bounds: cls (decided,)
    int8, 1 when every exact pair k is farther than margins[k] + tolerance (m), 0 when one is within tolerance of
    its margin (for the exact checker to decide). Pairs the gate clears are farther than its check distance, which
    exceeds every margin by the buffer. Status COLLIDING, at once, when a pair of one of them is closer than
    margins[k] - tolerance (certainly in collision: total, G and cls are then incomplete)."""
    N = S.shape[0]
    G = np.zeros((N, placements.shape[0]))
    cls = np.ones(decided, dtype=np.int8)
    T, W, WB, C, D, placed = checker_scratch(placements, sph_local, body_info, box_local)
    gated = np.empty(pair_ab.shape[0], dtype=np.int64)
    PP = np.empty((2, 3, 4))
    simplex = np.empty((5, 6))
    lam = np.empty(10)
    witness = np.empty((2, 3))
    total = 0.0
    for i in range(N):
        if i < TS.shape[0]:
            F = TS[i]
        else:
            joint_transforms_into(S[i], placements, parents, T)
            F = T
        n = uncertain_pairs_frames(F, sph_parent, sph_local, body_info, box_parent, box_local, box_half, pair_ab,
                                   pair_margin, W, WB, C, D, placed, gated)
        for j in range(n):
            p = gated[j]
            for m in range(member_start[p], member_start[p + 1]):
                k = member_list[m]
                ga = pair_geoms[k, 0]
                gb = pair_geoms[k, 1]
                geometry_pose(F, geom_info, geom_local, ga, PP[0])
                geometry_pose(F, geom_info, geom_local, gb, PP[1])
                reach = margins[k] + buffer  # farther than this, the pair pays nothing: GJK may stop there
                d, lower, upper = closest_points_bounds(PP[0], vertices, geom_info[ga, 1], geom_info[ga, 2], PP[1],
                                                        geom_info[gb, 1], geom_info[gb, 2], reach, max_iterations,
                                                        simplex, lam, witness)
                if i < decided:
                    if upper < margins[k] - tolerance:
                        return COLLIDING, total, G, cls
                    if not lower > margins[k] + tolerance:
                        cls[i] = 0
                if d <= 0.0:
                    return TOUCHING, total, G, cls
                gap = (reach - d) / buffer
                if gap <= 0.0:
                    continue
                total += gap * gap
                nx = (witness[1, 0] - witness[0, 0]) / d
                ny = (witness[1, 1] - witness[0, 1]) / d
                nz = (witness[1, 2] - witness[0, 2]) / d
                w = -2.0 * gap / buffer
                _add_point_row(G[i], F, parents, pair_joints[k, 1], witness[1], nx, ny, nz, w)
                _add_point_row(G[i], F, parents, pair_joints[k, 0], witness[0], nx, ny, nz, -w)
    return PENALIZED, total, G, cls
