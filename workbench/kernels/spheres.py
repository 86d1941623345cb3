"""Conservative collision test of a batch of states on sphere sets and boxes, compiled with numba.

The model (built from the collision meshes by `workbench.spheres`) is a list of *bodies*, each a union of spheres and
oriented boxes, and a list of body *pairs*, each with its margin (m). Arrays:

    placements (J, 4, 4), parents (J,)   the kinematic tree (as in `kernels.kinematics`): joint j turns about its own
                                         z axis by q[j] rad; its world pose is T[parents[j]] @ placements[j] @ Rz(q[j])
    sph_parent (S,) int                  joint index each sphere moves with, -1 for the world
    sph_local  (S, 4)                    (x, y, z, r): centre in that joint's frame (world frame for -1), radius, m
    body_info  (B, 8) int                (s_lo, s_hi, k_lo, k_hi, bound, group, row, fixed): the body is covered by
                                         the union of spheres s_lo..s_hi-1 and boxes k_lo..k_hi-1; bound = index of a
                                         sphere (in sph_*) that contains the whole body; group = the body's group (an
                                         arm, the shelf, ...), whose
                                         axis-aligned box is kept per state in rows row, row + 1 of the sphere scratch
                                         (min, max corner; those two rows of sph_* are placeholders, or the box itself
                                         for a group of the world); fixed = MOVING (the body moves with a joint),
                                         WORLD (it is fixed in the world) or WORLD_GROUP (so is its whole group)
    box_parent (K,) int                  joint index each box moves with, -1 for the world
    box_local  (K, 3, 4)                 box pose (rotation | centre) in that joint's frame (world for -1)
    box_half   (K, 3)                    half side lengths along the box's own axes, m
    pair_ab    (P, 3) int                the two bodies of each checked pair, and the end of its run: pairs p..end-1
                                         share body a, b's group and the margin; when a's bounding sphere clears that
                                         group's box by the margin, the whole run is skipped (end = p + 1: no run)
    pair_margin (P,)                     the pair is "separated" when its distance exceeds this, m
    hulls                                the exact checker's geometries as vertex sets, a tuple of
        geom_info (G, 3) int             (parent joint, v_lo, v_hi) of each geometry: its vertices v_lo..v_hi-1
        geom_local (G, 3, 4)             its placement in the parent joint's frame (world for -1)
        vertices (NV, 3)                 every geometry's vertices (hull vertices, box corners) in its own frame, m
        member_start (P + 1,) int        body pair p stands for the geometry pairs member_start[p]..[p + 1] - 1
        member_geoms (M, 2) int          the two geometries of each geometry pair
        member_bounds (M, 2)             (free above, colliding below) m: the exact checker's margin of that pair
                                         plus and minus MARGIN_TOLERANCE

A state is *certainly free* when every pair is separated by more than its margin, judged by lower bounds on the
distance between the bodies: sphere-sphere and sphere-box distances are exact, box-box uses the separating-axis
theorem (the largest gap over the 15 axes, each a lower bound on the distance). As long as each sphere set covers its
body's geometry, "certainly free" implies that an exact checker with the same pairs and margins finds no collision;
the converse does not hold (a state that is not certainly free may still be free).

`classify_*` go on where the spheres stop: every body pair they cannot clear is decided on the exact checker's own
geometry, the vertex sets of its convex hulls and boxes (coal's Convex is the hull of its points), by GJK bounds on
each geometry pair's distance (`kernels.hulls.distance_bounds`; both bounds are sound for any iterate). A pair is
free when its lower bound exceeds the exact checker's margin plus MARGIN_TOLERANCE and colliding when its upper bound
is below that margin minus MARGIN_TOLERANCE, so near-ties, and the exact checker's own tolerance, go to the exact
checker. They return 1 (certainly free), -1 (certainly colliding: some geometry pair) or 0 (ask the exact checker:
some pair within MARGIN_TOLERANCE of its margin, or not decided in HULL_ITERATIONS).

Entry points (all take the model arrays above after the configurations; `classify_*` and `first_undecided` also take
`hulls`, the `*_one` kernels and `uncertain_pairs` caller-owned scratch, from `checker_scratch`, which places the
world):
    certainly_free_batch(Q, ...) -> (N,) bool       first_uncertain(Q, start, ...) -> first index not certainly free
    classify_batch(Q, ..., hulls) -> (N,) int8      first_undecided(Q, start, ..., hulls) -> (index, class)
    certainly_free_one / classify_one (one state)   uncertain_pairs(q, ..., out) -> pairs an exact check must see
    uncertain_pairs_frames(T, ...): the same on given joint frames T (J, 4, 4)
    uncertain_pairs_batch(Q, ...) -> (counts (N,), pairs): uncertain_pairs of every state, concatenated
    uncertain_members_batch(Q, member_start, member_list, ...): the same, as the exact checker's pairs
    within_box(q, lo, hi), world_spheres(q, ...), boxes_apart(...) (tests, drawing)

Every kernel is pure: it reads arrays and writes only its scratch and output. The joint frames come from
`kinematics.joint_transforms_into` (the package keys numba's cache on every kernel file, see `workbench.kernels`).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from workbench.kernels.hulls import distance_bounds, geometry_pose
from workbench.kernels.kinematics import joint_transforms_into

MOVING, WORLD, WORLD_GROUP = 0, 1, 2  # body_info[:, 7]: what a state must place (the world is placed once per scratch)
HULL_ITERATIONS = 32  # GJK iterations per geometry pair in `_hulls_decide` (the bounds usually meet in < 10)
PARALLEL_EPS = 1e-9  # |e_i x f_j| below this: the cross axis is degenerate (parallel faces are tested already)


@nb.njit(cache=True, _nrt=False, inline="always")
def _place_sphere(T, sph_parent, sph_local, W, s):
    """World centre and radius of sphere s into W[s]."""
    p = sph_parent[s]
    x = sph_local[s, 0]
    y = sph_local[s, 1]
    z = sph_local[s, 2]
    if p < 0:
        W[s, 0] = x
        W[s, 1] = y
        W[s, 2] = z
    else:
        W[s, 0] = T[p, 0, 0] * x + T[p, 0, 1] * y + T[p, 0, 2] * z + T[p, 0, 3]
        W[s, 1] = T[p, 1, 0] * x + T[p, 1, 1] * y + T[p, 1, 2] * z + T[p, 1, 3]
        W[s, 2] = T[p, 2, 0] * x + T[p, 2, 1] * y + T[p, 2, 2] * z + T[p, 2, 3]
    W[s, 3] = sph_local[s, 3]


@nb.njit(cache=True, _nrt=False, inline="always")
def _place_box(T, box_parent, box_local, WB, k):
    """World pose WB[k] = (R | centre) of box k from the joint poses T."""
    p = box_parent[k]
    if p < 0:
        for r in range(3):
            for c in range(4):
                WB[k, r, c] = box_local[k, r, c]
        return
    for r in range(3):
        t0 = T[p, r, 0]
        t1 = T[p, r, 1]
        t2 = T[p, r, 2]
        WB[k, r, 0] = t0 * box_local[k, 0, 0] + t1 * box_local[k, 1, 0] + t2 * box_local[k, 2, 0]
        WB[k, r, 1] = t0 * box_local[k, 0, 1] + t1 * box_local[k, 1, 1] + t2 * box_local[k, 2, 1]
        WB[k, r, 2] = t0 * box_local[k, 0, 2] + t1 * box_local[k, 1, 2] + t2 * box_local[k, 2, 2]
        WB[k, r, 3] = t0 * box_local[k, 0, 3] + t1 * box_local[k, 1, 3] + t2 * box_local[k, 2, 3] + T[p, r, 3]


@nb.njit(cache=True, _nrt=False)
def _place(q, placements, parents, sph_parent, sph_local, box_parent, box_local, T, W, WB):
    """Forward kinematics, then every world sphere W (S, 4) = (centre, r) and box WB (K, 3, 4) = (R | centre)."""
    joint_transforms_into(q, placements, parents, T)
    for s in range(sph_parent.shape[0]):
        _place_sphere(T, sph_parent, sph_local, W, s)
    for k in range(box_parent.shape[0]):
        _place_box(T, box_parent, box_local, WB, k)


@nb.njit(cache=True, _nrt=False, inline="always")
def _spheres_apart(W, i, j, margin):
    """True when spheres i and j of W are separated by more than margin."""
    dx = W[i, 0] - W[j, 0]
    dy = W[i, 1] - W[j, 1]
    dz = W[i, 2] - W[j, 2]
    reach = W[i, 3] + W[j, 3] + margin
    return dx * dx + dy * dy + dz * dz > reach * reach


@nb.njit(cache=True, _nrt=False, inline="always")
def _ball_box_apart(x, y, z, r, WB, box_half, k, margin):
    """True when the ball (centre (x, y, z), radius r) is farther than margin from box k (world pose WB[k], half sides
    box_half[k]): the exact point-box distance minus r."""
    dx = x - WB[k, 0, 3]
    dy = y - WB[k, 1, 3]
    dz = z - WB[k, 2, 3]
    l0 = abs(WB[k, 0, 0] * dx + WB[k, 1, 0] * dy + WB[k, 2, 0] * dz) - box_half[k, 0]
    l1 = abs(WB[k, 0, 1] * dx + WB[k, 1, 1] * dy + WB[k, 2, 1] * dz) - box_half[k, 1]
    l2 = abs(WB[k, 0, 2] * dx + WB[k, 1, 2] * dy + WB[k, 2, 2] * dz) - box_half[k, 2]
    d2 = 0.0
    if l0 > 0.0:
        d2 += l0 * l0
    if l1 > 0.0:
        d2 += l1 * l1
    if l2 > 0.0:
        d2 += l2 * l2
    reach = r + margin
    return d2 > reach * reach


@nb.njit(cache=True, _nrt=False, inline="always")
def _sphere_box_apart(W, i, WB, box_half, k, margin):
    """True when sphere i of W is farther than margin from box k."""
    return _ball_box_apart(W[i, 0], W[i, 1], W[i, 2], W[i, 3], WB, box_half, k, margin)


@nb.njit(cache=True, _nrt=False, inline="always")
def _box_radius(box_half, k):
    """Radius of box k's circumscribed ball (half its diagonal), m."""
    return np.sqrt(box_half[k, 0] * box_half[k, 0] + box_half[k, 1] * box_half[k, 1] + box_half[k, 2] * box_half[k, 2])


@nb.njit(cache=True, _nrt=False)
def _axis_gap(n0, n1, n2, C, D, ha, hb):
    """Gap between boxes A and B along the unit axis n (in A's frame): |D.n| - r_A(n) - r_B(n), a lower bound on
    their distance. C (3, 3) = R_A^T R_B (B's axes as columns in A's frame), D (3,) = centre offset in A's frame."""
    ra = ha[0] * abs(n0) + ha[1] * abs(n1) + ha[2] * abs(n2)
    rb = 0.0
    for j in range(3):
        rb += hb[j] * abs(n0 * C[0, j] + n1 * C[1, j] + n2 * C[2, j])
    return abs(n0 * D[0] + n1 * D[1] + n2 * D[2]) - ra - rb


@nb.njit(cache=True, _nrt=False)
def _boxes_apart(WB, box_half, ka, kb, margin, C, D):
    """True when the separating-axis test finds an axis along which boxes ka and kb are more than margin apart.
    C (3, 3) and D (3,) are scratch."""
    for i in range(3):
        for j in range(3):
            C[i, j] = WB[ka, 0, i] * WB[kb, 0, j] + WB[ka, 1, i] * WB[kb, 1, j] + WB[ka, 2, i] * WB[kb, 2, j]
    for i in range(3):
        D[i] = (WB[ka, 0, i] * (WB[kb, 0, 3] - WB[ka, 0, 3]) + WB[ka, 1, i] * (WB[kb, 1, 3] - WB[ka, 1, 3])
                + WB[ka, 2, i] * (WB[kb, 2, 3] - WB[ka, 2, 3]))
    ha = box_half[ka]
    hb = box_half[kb]
    for i in range(3):  # A's faces
        n0 = 1.0 if i == 0 else 0.0
        n1 = 1.0 if i == 1 else 0.0
        n2 = 1.0 if i == 2 else 0.0
        if _axis_gap(n0, n1, n2, C, D, ha, hb) > margin:
            return True
    for j in range(3):  # B's faces
        if _axis_gap(C[0, j], C[1, j], C[2, j], C, D, ha, hb) > margin:
            return True
    for i in range(3):  # edge-edge axes e_i x f_j
        for j in range(3):
            f0 = C[0, j]
            f1 = C[1, j]
            f2 = C[2, j]
            if i == 0:
                n0, n1, n2 = 0.0, -f2, f1
            elif i == 1:
                n0, n1, n2 = f2, 0.0, -f0
            else:
                n0, n1, n2 = -f1, f0, 0.0
            length = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            if length < PARALLEL_EPS:
                continue
            if _axis_gap(n0 / length, n1 / length, n2 / length, C, D, ha, hb) > margin:
                return True
    return False


@nb.njit(cache=True, _nrt=False, inline="always")
def _box_box_apart(WB, box_half, ka, kb, margin, C, D):
    """True when boxes ka and kb are certainly more than margin apart: the circumscribed ball of either box clears
    the other box (cheap), or the separating-axis test finds a gap."""
    if _ball_box_apart(WB[ka, 0, 3], WB[ka, 1, 3], WB[ka, 2, 3], _box_radius(box_half, ka), WB, box_half, kb, margin):
        return True
    if _ball_box_apart(WB[kb, 0, 3], WB[kb, 1, 3], WB[kb, 2, 3], _box_radius(box_half, kb), WB, box_half, ka, margin):
        return True
    return _boxes_apart(WB, box_half, ka, kb, margin, C, D)


@nb.njit(cache=True, _nrt=False, inline="always")
def _solid_box(body_info, b):
    """Index of body b's box when the body is that one box alone (a shelf board, the book), else -1."""
    if body_info[b, 0] == body_info[b, 1] and body_info[b, 3] - body_info[b, 2] == 1:
        return body_info[b, 2]
    return -1


@nb.njit(cache=True, _nrt=False, inline="always")
def _pair_apart(a, b, margin, body_info, W, WB, box_half, C, D):
    """True when bodies a and b (whose bounding spheres do not clear each other, whose primitives are placed in W and
    WB) are certainly separated by more than margin: every primitive of a against every primitive of b. A primitive is
    first tested against b's bounding sphere, or directly against b's box when b is one box."""
    bound_b = body_info[b, 4]
    kb_solid = _solid_box(body_info, b)
    for i in range(body_info[a, 0], body_info[a, 1]):
        if kb_solid >= 0:
            if not _sphere_box_apart(W, i, WB, box_half, kb_solid, margin):
                return False
            continue
        if _spheres_apart(W, i, bound_b, margin):
            continue
        for j in range(body_info[b, 0], body_info[b, 1]):
            if not _spheres_apart(W, i, j, margin):
                return False
        for k in range(body_info[b, 2], body_info[b, 3]):
            if not _sphere_box_apart(W, i, WB, box_half, k, margin):
                return False
    for ka in range(body_info[a, 2], body_info[a, 3]):
        if kb_solid >= 0:
            if not _box_box_apart(WB, box_half, ka, kb_solid, margin, C, D):
                return False
            continue
        if _sphere_box_apart(W, bound_b, WB, box_half, ka, margin):
            continue
        for j in range(body_info[b, 0], body_info[b, 1]):
            if not _sphere_box_apart(W, j, WB, box_half, ka, margin):
                return False
        for kb in range(body_info[b, 2], body_info[b, 3]):
            if not _box_box_apart(WB, box_half, ka, kb, margin, C, D):
                return False
    return True


@nb.njit(cache=True, _nrt=False, inline="always")
def _place_body(T, sph_parent, sph_local, box_parent, box_local, body_info, W, WB, b):
    """Place body b's spheres in W and its boxes in WB."""
    for s in range(body_info[b, 0], body_info[b, 1]):
        _place_sphere(T, sph_parent, sph_local, W, s)
    for k in range(body_info[b, 2], body_info[b, 3]):
        _place_box(T, box_parent, box_local, WB, k)


@nb.njit(cache=True, _nrt=False, inline="always")
def _place_bounds(T, sph_parent, sph_local, body_info, box_parent, box_local, box_half, W, WB, placed):
    """What every state's tests need first, for the bodies that move (the world's are in the scratch, see
    `checker_scratch`): each body's bounding sphere, the bodies that are one box (shelf boards, the book: they take
    part in the first tests), and the group boxes. The other bodies' primitives wait (placed[b] False)."""
    for b in range(body_info.shape[0]):
        if body_info[b, 7] != MOVING:
            continue
        _place_sphere(T, sph_parent, sph_local, W, body_info[b, 4])
        placed[b] = False
        if _solid_box(body_info, b) >= 0:
            _place_body(T, sph_parent, sph_local, box_parent, box_local, body_info, W, WB, b)
            placed[b] = True
    _group_boxes(body_info, box_half, W, WB, False)


@nb.njit(cache=True, _nrt=False, inline="always")
def _group_boxes(body_info, box_half, W, WB, world):
    """Axis-aligned world boxes of the body groups into W rows (row, row + 1) = (min, max corner): over the group's
    bounding spheres, and over the boxes themselves for bodies that are one box (already placed in WB). With `world`
    False the groups that move (the world's are in the scratch), else the world's alone (`world_group_rows`)."""
    B = body_info.shape[0]
    for b in range(B):
        if (body_info[b, 7] == WORLD_GROUP) != world:
            continue
        r = body_info[b, 6]
        for c in range(3):
            W[r, c] = np.inf
            W[r + 1, c] = -np.inf
    for b in range(B):
        if (body_info[b, 7] == WORLD_GROUP) != world:
            continue
        r = body_info[b, 6]
        k = _solid_box(body_info, b)
        for c in range(3):
            if k >= 0:
                centre = WB[k, c, 3]
                reach = (abs(WB[k, c, 0]) * box_half[k, 0] + abs(WB[k, c, 1]) * box_half[k, 1]
                         + abs(WB[k, c, 2]) * box_half[k, 2])
            else:
                centre = W[body_info[b, 4], c]
                reach = W[body_info[b, 4], 3]
            W[r, c] = min(W[r, c], centre - reach)
            W[r + 1, c] = max(W[r + 1, c], centre + reach)


@nb.njit(cache=True, _nrt=False, inline="always")
def _run_apart(W, body_info, a, b, margin):
    """True when body a's bounding sphere is farther than margin from the axis-aligned box of body b's group."""
    i = body_info[a, 4]
    r = body_info[b, 6]
    d2 = 0.0
    for c in range(3):
        x = W[i, c]
        if x < W[r, c]:
            d2 += (W[r, c] - x) * (W[r, c] - x)
        elif x > W[r + 1, c]:
            d2 += (x - W[r + 1, c]) * (x - W[r + 1, c])
    reach = W[i, 3] + margin
    return d2 > reach * reach


@nb.njit(cache=True, _nrt=False, inline="always")
def _pair_open(T, W, WB, C, D, placed, sph_parent, sph_local, body_info, box_parent, box_local, box_half, a, b, m):
    """Whether the sphere tests leave body pair (a, b) open at margin m (m): the bounding spheres, a lone box
    against the other body's bounding sphere, then every primitive pair (`_pair_apart`), placing either body's
    primitives first if `placed` says they are not yet."""
    if _spheres_apart(W, body_info[a, 4], body_info[b, 4], m):
        return False
    kb = _solid_box(body_info, b)
    if kb >= 0 and _sphere_box_apart(W, body_info[a, 4], WB, box_half, kb, m):
        return False
    ka = _solid_box(body_info, a)
    if ka >= 0 and _sphere_box_apart(W, body_info[b, 4], WB, box_half, ka, m):
        return False
    for c in (a, b):
        if not placed[c]:
            _place_body(T, sph_parent, sph_local, box_parent, box_local, body_info, W, WB, c)
            placed[c] = True
    return not _pair_apart(a, b, m, body_info, W, WB, box_half, C, D)


@nb.njit(cache=True, _nrt=False)
def _state_free(q, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local, box_half, pair_ab,
                pair_margin, T, W, WB, C, D, placed):
    """Whether q is certainly free: its joint frames into T, then `_frames_free`."""
    joint_transforms_into(q, placements, parents, T)
    return _frames_free(T, sph_parent, sph_local, body_info, box_parent, box_local, box_half, pair_ab, pair_margin,
                        W, WB, C, D, placed)


@nb.njit(cache=True, _nrt=False)
def _frames_free(T, sph_parent, sph_local, body_info, box_parent, box_local, box_half, pair_ab, pair_margin, W, WB,
                 C, D, placed):
    """Whether the state whose joint frames are T (J, 4, 4) is certainly free. Bounding spheres first; a body's own
    primitives are placed only when one of its pairs needs them (placed (B,) bool scratch)."""
    _place_bounds(T, sph_parent, sph_local, body_info, box_parent, box_local, box_half, W, WB, placed)
    P = pair_ab.shape[0]
    p = 0
    while p < P:
        a = pair_ab[p, 0]
        b = pair_ab[p, 1]
        m = pair_margin[p]
        if pair_ab[p, 2] > p + 1 and _run_apart(W, body_info, a, b, m):
            p = pair_ab[p, 2]
            continue
        p += 1
        if _pair_open(T, W, WB, C, D, placed, sph_parent, sph_local, body_info, box_parent, box_local,
                          box_half, a, b, m):
            return False
    return True


@nb.njit(cache=True, _nrt=False)
def _hulls_decide(T, W, WB, C, D, placed, sph_parent, sph_local, body_info, box_parent, box_local, box_half, pair_ab,
                  pair_margin, hulls, PP, S, lam):
    """The class of a state the certainly-free test could not clear (its joint frames in T, its bounding spheres,
    solid boxes and group boxes placed by `_state_free`): every pair the sphere tests leave open is decided on its
    exact geometries' vertex sets (`hulls`, see the module docstring) by `hulls.distance_bounds`. -1 as soon as one
    geometry pair is closer than its colliding bound, 0 when some pair stays between its bounds, else 1. Scratch PP
    (2, 3, 4), S (5, 3), lam (10,)."""
    geom_info, geom_local, vertices, member_start, member_geoms, member_bounds = hulls
    undecided = False
    P = pair_ab.shape[0]
    p = 0
    while p < P:
        a = pair_ab[p, 0]
        b = pair_ab[p, 1]
        m = pair_margin[p]
        if pair_ab[p, 2] > p + 1 and _run_apart(W, body_info, a, b, m):
            p = pair_ab[p, 2]
            continue
        p += 1
        if not _pair_open(T, W, WB, C, D, placed, sph_parent, sph_local, body_info, box_parent, box_local,
                              box_half, a, b, m):
            continue
        for k in range(member_start[p - 1], member_start[p]):
            ga = member_geoms[k, 0]
            gb = member_geoms[k, 1]
            geometry_pose(T, geom_info, geom_local, ga, PP[0])
            geometry_pose(T, geom_info, geom_local, gb, PP[1])
            lower, upper = distance_bounds(PP[0], vertices, geom_info[ga, 1], geom_info[ga, 2], PP[1],
                                           geom_info[gb, 1], geom_info[gb, 2], member_bounds[k, 0],
                                           member_bounds[k, 1], HULL_ITERATIONS, S, lam)
            if upper < member_bounds[k, 1]:
                return -1
            if not lower > member_bounds[k, 0]:
                undecided = True
    return 0 if undecided else 1


@nb.njit(cache=True, _nrt=False)
def _classify(q, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local, box_half, pair_ab,
              pair_margin, hulls, T, W, WB, C, D, placed, PP, S, lam):
    """1 certainly free, -1 certainly colliding, 0 undecided, for one configuration q (J,) rad: its joint frames
    into T, then `_classify_frames`."""
    joint_transforms_into(q, placements, parents, T)
    return _classify_frames(T, sph_parent, sph_local, body_info, box_parent, box_local, box_half, pair_ab,
                            pair_margin, hulls, W, WB, C, D, placed, PP, S, lam)


@nb.njit(cache=True, _nrt=False)
def _classify_frames(T, sph_parent, sph_local, body_info, box_parent, box_local, box_half, pair_ab, pair_margin,
                     hulls, W, WB, C, D, placed, PP, S, lam):
    """`_classify` of the state whose joint frames are T (J, 4, 4): the certainly-free test, then
    `_hulls_decide`."""
    if _frames_free(T, sph_parent, sph_local, body_info, box_parent, box_local, box_half, pair_ab, pair_margin, W,
                    WB, C, D, placed):
        return 1
    return _hulls_decide(T, W, WB, C, D, placed, sph_parent, sph_local, body_info, box_parent, box_local, box_half,
                         pair_ab, pair_margin, hulls, PP, S, lam)


@nb.njit(cache=True)
def checker_scratch(placements, sph_local, body_info, box_local):
    """The per-state scratch of the sphere tests for the model arrays: T (J, 4, 4), W (S, 4), WB (K, 3, 4), C (3, 3),
    D (3,), placed (B,) bool (as `certainly_free_one` takes them). Every kernel takes its scratch from here: W and WB
    start as copies of sph_local and box_local, which places the world's spheres, boxes and group boxes once (the
    tests place only what moves, see MOVING), and placed starts True for the world's bodies."""
    placed = np.empty(body_info.shape[0], dtype=np.bool_)
    for b in range(body_info.shape[0]):
        placed[b] = body_info[b, 7] != MOVING
    return (np.empty((placements.shape[0], 4, 4)), sph_local.copy(), box_local.copy(), np.empty((3, 3)), np.empty(3),
            placed)


@nb.njit(cache=True)
def world_group_rows(sph_local, body_info, box_local, box_half):
    """sph_local (S, 4) with the box of every group of the world (body_info[:, 7] == WORLD_GROUP) in its group rows,
    as the per-state group boxes are computed (`_group_boxes`): the model's preset for `checker_scratch`."""
    W = sph_local.copy()
    _group_boxes(body_info, box_half, W, box_local.copy(), True)
    return W


@nb.njit(cache=True)
def hull_scratch():
    """The scratch of `_hulls_decide` (PP (2, 3, 4), S (5, 3), lam (10,)) that `classify_one` takes."""
    return np.empty((2, 3, 4)), np.empty((5, 3)), np.empty(10)


@nb.njit(cache=True)
def classify_batch(Q, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local, box_half,
                   pair_ab, pair_margin, hulls):
    """(N,) int8 for configurations Q (N, J) rad: 1 certainly free, -1 certainly colliding, 0 for the exact checker
    to decide (see the module docstring)."""
    N = Q.shape[0]
    out = np.empty(N, dtype=np.int8)
    T, W, WB, C, D, placed = checker_scratch(placements, sph_local, body_info, box_local)
    PP, S, lam = hull_scratch()
    for i in range(N):
        out[i] = _classify(Q[i], placements, parents, sph_parent, sph_local, body_info, box_parent, box_local,
                           box_half, pair_ab, pair_margin, hulls, T, W, WB, C, D, placed, PP, S, lam)
    return out


@nb.njit(cache=True, _nrt=False)
def classify_one(q, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local, box_half, pair_ab,
                 pair_margin, hulls, T, W, WB, C, D, placed, PP, S, lam):
    """classify_batch for one configuration q (J,) rad with caller-owned scratch (as certainly_free_one, then
    `hull_scratch`)."""
    return _classify(q, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local, box_half,
                     pair_ab, pair_margin, hulls, T, W, WB, C, D, placed, PP, S, lam)


@nb.njit(cache=True)
def first_undecided(Q, start, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local,
                    box_half, pair_ab, pair_margin, hulls):
    """(i, c) for configurations Q (N, J) rad: the first state i >= start that is not certainly free, with c its
    classification (-1 certainly colliding, 0 undecided); (N, 1) when every state from start on is certainly free."""
    N = Q.shape[0]
    T, W, WB, C, D, placed = checker_scratch(placements, sph_local, body_info, box_local)
    PP, S, lam = hull_scratch()
    for i in range(start, N):
        c = _classify(Q[i], placements, parents, sph_parent, sph_local, body_info, box_parent, box_local, box_half,
                      pair_ab, pair_margin, hulls, T, W, WB, C, D, placed, PP, S, lam)
        if c != 1:
            return i, c
    return N, 1


@nb.njit(cache=True, _nrt=False)
def uncertain_pairs(q, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local, box_half,
                    pair_ab, pair_margin, T, W, WB, C, D, placed, out):
    """The pairs (indices into pair_ab, written to out (P,) int) that the certainly-free test cannot clear at q (J,)
    rad; returns their number (0: certainly free). Every other pair is separated by more than its margin, so an exact
    checker needs to look only at these. Scratch as certainly_free_one."""
    joint_transforms_into(q, placements, parents, T)
    return uncertain_pairs_frames(T, sph_parent, sph_local, body_info, box_parent, box_local, box_half, pair_ab,
                                  pair_margin, W, WB, C, D, placed, out)


@nb.njit(cache=True, _nrt=False)
def uncertain_pairs_frames(T, sph_parent, sph_local, body_info, box_parent, box_local, box_half, pair_ab, pair_margin,
                           W, WB, C, D, placed, out):
    """`uncertain_pairs` of the state whose joint frames are T (J, 4, 4), which it only reads (the frames a caller
    has already, e.g. from `chart.phi_frames_state`)."""
    _place_bounds(T, sph_parent, sph_local, body_info, box_parent, box_local, box_half, W, WB, placed)
    n = 0
    P = pair_ab.shape[0]
    p = 0
    while p < P:
        a = pair_ab[p, 0]
        b = pair_ab[p, 1]
        m = pair_margin[p]
        if pair_ab[p, 2] > p + 1 and _run_apart(W, body_info, a, b, m):
            p = pair_ab[p, 2]
            continue
        p += 1
        if _pair_open(T, W, WB, C, D, placed, sph_parent, sph_local, body_info, box_parent, box_local,
                          box_half, a, b, m):
            out[n] = p - 1
            n += 1
    return n


@nb.njit(cache=True)
def uncertain_pairs_batch(Q, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local, box_half,
                          pair_ab, pair_margin):
    """`uncertain_pairs` of every state of Q (N, J) rad in one call: (counts (N,) int, pairs (sum of counts,) int),
    state i's pairs (indices into pair_ab, ascending) being pairs[start_i:start_i + counts[i]] with start_i the sum
    of the counts before i. A state with count 0 is certainly free (`certainly_free_batch` says True there)."""
    N = Q.shape[0]
    T, W, WB, C, D, placed = checker_scratch(placements, sph_local, body_info, box_local)
    buf = np.empty(pair_ab.shape[0], dtype=np.int64)
    counts = np.zeros(N, dtype=np.int64)
    out = np.empty(max(16, 4 * N), dtype=np.int64)
    total = 0
    for i in range(N):
        n = uncertain_pairs(Q[i], placements, parents, sph_parent, sph_local, body_info, box_parent, box_local,
                            box_half, pair_ab, pair_margin, T, W, WB, C, D, placed, buf)
        while total + n > out.shape[0]:
            grown = np.empty(2 * out.shape[0], dtype=np.int64)
            grown[:total] = out[:total]
            out = grown
        out[total:total + n] = buf[:n]
        counts[i] = n
        total += n
    return counts, out[:total].copy()


@nb.njit(cache=True)
def uncertain_members_batch(Q, member_start, member_list, placements, parents, sph_parent, sph_local, body_info,
                            box_parent, box_local, box_half, pair_ab, pair_margin):
    """`uncertain_pairs_batch` mapped to an exact checker's pairs: body pair p stands for the exact pairs
    member_list[member_start[p]:member_start[p + 1]]. Returns (counts (N,), members): state i's exact pairs,
    ascending, members[start_i:start_i + counts[i]] (start_i the sum of the counts before i)."""
    counts, flat = uncertain_pairs_batch(Q, placements, parents, sph_parent, sph_local, body_info, box_parent,
                                         box_local, box_half, pair_ab, pair_margin)
    N = Q.shape[0]
    total = 0
    for p in flat:
        total += member_start[p + 1] - member_start[p]
    out = np.empty(total, dtype=np.int64)
    out_counts = np.zeros(N, dtype=np.int64)
    pos = 0
    start = 0
    for i in range(N):
        begin = pos
        for j in range(start, start + counts[i]):
            p = flat[j]
            for m in range(member_start[p], member_start[p + 1]):
                out[pos] = member_list[m]
                pos += 1
        out[begin:pos] = np.sort(out[begin:pos])
        out_counts[i] = pos - begin
        start += counts[i]
    return out_counts, out


@nb.njit(cache=True)
def certainly_free_batch(Q, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local, box_half,
                         pair_ab, pair_margin):
    """(N,) bool for configurations Q (N, J) rad: True where every pair is separated by more than its margin.

    Each state stops at its first pair that is not certainly separated. Arrays as in the module docstring.
    """
    N = Q.shape[0]
    out = np.empty(N, dtype=np.bool_)
    T, W, WB, C, D, placed = checker_scratch(placements, sph_local, body_info, box_local)
    for i in range(N):
        out[i] = _state_free(Q[i], placements, parents, sph_parent, sph_local, body_info, box_parent, box_local,
                             box_half, pair_ab, pair_margin, T, W, WB, C, D, placed)
    return out


@nb.njit(cache=True)
def first_uncertain(Q, start, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local, box_half,
                    pair_ab, pair_margin):
    """Index of the first state of Q (N, J) rad, at or after `start`, that is not certainly free; N when there is
    none. For an edge whose states are ordered coarse to fine, the caller checks the returned state exactly and, if it
    is free, resumes from the next index."""
    N = Q.shape[0]
    T, W, WB, C, D, placed = checker_scratch(placements, sph_local, body_info, box_local)
    for i in range(start, N):
        if not _state_free(Q[i], placements, parents, sph_parent, sph_local, body_info, box_parent, box_local,
                           box_half, pair_ab, pair_margin, T, W, WB, C, D, placed):
            return i
    return N


@nb.njit(cache=True, _nrt=False)
def certainly_free_one(q, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local, box_half,
                       pair_ab, pair_margin, T, W, WB, C, D, placed):
    """certainly_free_batch for one configuration q (J,) rad, with caller-owned scratch: T (J, 4, 4), W (S, 4),
    WB (K, 3, 4), C (3, 3), D (3,), placed (B,) bool. No allocation."""
    return _state_free(q, placements, parents, sph_parent, sph_local, body_info, box_parent, box_local, box_half,
                       pair_ab, pair_margin, T, W, WB, C, D, placed)


@nb.njit(cache=True, _nrt=False)
def within_box(q, lo, hi):
    """True when lo[j] <= q[j] <= hi[j] for every j (q, lo, hi (J,)); False for NaN."""
    for j in range(q.shape[0]):  # noqa: SIM110 - a loop: numba compiles no generator into all()
        if not (lo[j] <= q[j] and q[j] <= hi[j]):
            return False
    return True


@nb.njit(cache=True)
def world_spheres(q, placements, parents, sph_parent, sph_local, box_parent, box_local):
    """World spheres (S, 4) = (centre m, radius m) and world boxes (K, 3, 4) = (rotation | centre) at q (J,) rad,
    for tests and drawing."""
    T = np.empty((placements.shape[0], 4, 4))
    W = np.empty((sph_parent.shape[0], 4))
    WB = np.empty((box_parent.shape[0], 3, 4))
    _place(q, placements, parents, sph_parent, sph_local, box_parent, box_local, T, W, WB)
    return W, WB


@nb.njit(cache=True)
def boxes_apart(Ra, ca, ha, Rb, cb, hb, margin):
    """Separating-axis test of two oriented boxes (rotation (3, 3), centre (3,), half sides (3,), world frame): True
    when some axis shows them more than margin (m) apart. For tests."""
    WB = np.empty((2, 3, 4))
    WB[0, :, :3] = Ra
    WB[0, :, 3] = ca
    WB[1, :, :3] = Rb
    WB[1, :, 3] = cb
    H = np.empty((2, 3))
    H[0] = ha
    H[1] = hb
    return _boxes_apart(WB, H, 0, 1, margin, np.empty((3, 3)), np.empty(3))
