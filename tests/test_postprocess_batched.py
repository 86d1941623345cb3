"""The batched code of post-processing equals the per-state code it replaced, on random and planner inputs.

- the sphere checker's uncertain pairs of a batch (one compiled call) = `uncertain_pairs` state by state;
- the clearance model's witness rows of a batch (`witness_rows_batch`: witness points by the compiled GJK on the
  checker's vertex sets, gradients from the compiled kinematics) = `query(q, support=False)` state by state (coal's
  distance query, pinocchio's Jacobians), and `point_rows` = `normal_rows`;
- the path objective's value and gradient (clearance of vertices and midpoints in one batch) = the per-state
  implementation it replaced (kept below as the reference).
Tolerances: exact for index sets; for the witness rows' values and gradients 1e-9, the reference's own GJK tolerance
(`ClearanceModel`'s gjk_tolerance): coal stops when its bounds agree to that, the compiled GJK at 1e-10 m, so their
distances, witness points, and with them the rows' lever arms and normals, agree to that order (measured: values
2.7e-11 at most, gradients 8.6e-12; the states depend on the planner's paths, which depend on coal's warm starts and
so on the tests run before); 1e-9 relative for the path objective's value; for its gradient, whose clearance
terms are those rows times 2 PENALTY gap / BUFFER, so that a distance error e moves them by 2 PENALTY e / BUFFER^2
times the row (the gradient's bound: 2e-7 relative; measured 8.5e-9 absolute, 4e-9 relative to the largest entry).
`point_rows` against `normal_rows`: 1e-12 (the same kinematics, two implementations).
"""

import itertools

import numpy as np
import pinocchio as pin
import pytest

from workbench.clearance import ClearanceModel
from workbench.motion import plan
from workbench.planning import path_objective
from workbench.planning.path_objective import BUFFER, JOINT_BUFFER, PENALTY, PathObjective
from workbench.planning.postprocess import densify
from workbench.planning.request import PlanRequest
from workbench.planning.space import make_space

GJK_TOLERANCE = 1e-9  # m: the reference's (ClearanceModel's gjk_tolerance default)


def _rough_path(ws, rep: str) -> np.ndarray:
    """The first raw planner path (M -> T, Euclidean, no post-processing; 400 iterations, one run; seeds 0, 1, ...)
    that the tests below can use: at least six vertices, so that a shortcut has vertices to remove, and an edge state
    within the clearance model's reach of an obstacle, so that the clearance rows matter. A fixed seed of a fully
    optimized run is not used: each improvement of the planner shortened that path until it had neither."""
    space = make_space(ws.geometry(rep, "euclidean"), ws.collision, seed=0)
    clearance = ClearanceModel(ws.collision, check_distance=PathObjective.check_distance(space.checker))
    for seed in range(20):
        o = plan(PlanRequest("M", "T", rep, "euclidean", budget=600, seed=seed, postprocess=False,
                             max_iterations=400, restarts=1), ws)
        if not o.success or len(o.path) < 6:
            continue
        Q = np.array([space.configuration(x) for x in densify(space, o.path, 0.1)])
        if len(clearance.witness_rows_batch(Q).value):
            return o.path
    raise AssertionError(f"no {rep} raw path of seeds 0-19 has six vertices and a state near an obstacle")


@pytest.fixture(scope="module")
def raw_paths(ws):
    """Raw planner paths of M -> T in both representations (`_rough_path`)."""
    return {rep: _rough_path(ws, rep) for rep in ("explicit", "implicit")}


@pytest.fixture(scope="module")
def near_states(ws, raw_paths):
    """Configurations along the raw paths and perturbed copies: near the shelf, the book and the other arm."""
    rng = np.random.default_rng(11)
    Q = np.concatenate([ws.explicit.configurations(densify(make_space(ws.geometry("explicit", "euclidean"),
                                                                       ws.collision), raw_paths["explicit"], 0.1)),
                        raw_paths["implicit"]])
    return np.concatenate([Q, *(Q + s * rng.standard_normal(Q.shape) for s in (0.01, 0.03, 0.06))])


def _clearance(ws):
    space = make_space(ws.geometry("explicit", "euclidean"), ws.collision, seed=0)
    return ClearanceModel(ws.collision, check_distance=PathObjective.check_distance(space.checker))


def test_uncertain_pairs_batch_equals_per_state(ws, near_states):
    rng = np.random.default_rng(3)
    lim = ws.robot.limits
    Q = np.concatenate([near_states, rng.uniform(lim.q_lo, lim.q_hi, size=(300, 14))])
    for checker in (ws.collision, _clearance(ws)._gate):
        counts, pairs = checker.uncertain_pairs_batch(Q)
        assert counts.sum() == len(pairs) > 0
        starts = np.concatenate([[0], np.cumsum(counts)])
        free = checker.certainly_free(Q)
        for i, q in enumerate(Q):
            assert pairs[starts[i]:starts[i + 1]].tolist() == checker.uncertain_pairs(q)
            assert free[i] or counts[i] > 0  # no uncertain pair: certainly free (the converse need not hold)


def test_witness_rows_batch_equals_queries(ws, near_states):
    model = _clearance(ws)
    rows = model.witness_rows_batch(near_states)
    ref = [model.query(q, support=False) for q in near_states]
    assert len(rows.value) >= 10 and len(set(rows.state.tolist())) >= 5  # the states come near something
    np.testing.assert_array_equal(rows.state, np.repeat(np.arange(len(near_states)), [len(r.pairs) for r in ref]))
    np.testing.assert_array_equal(rows.pairs, np.concatenate([r.pairs for r in ref]))
    np.testing.assert_allclose(rows.value, np.concatenate([r.value for r in ref]), rtol=0, atol=1e-9)
    np.testing.assert_allclose(rows.gradient, np.concatenate([r.gradient for r in ref]), rtol=0, atol=1e-9)


def test_point_rows_equal_pinocchio_normal_rows(ws):
    model = _clearance(ws)
    rng = np.random.default_rng(5)
    lim = ws.robot.limits
    Q = rng.uniform(lim.q_lo, lim.q_hi, size=(20, 14))
    K = 30
    state = np.sort(rng.integers(0, len(Q), size=K))
    joints = rng.integers(0, ws.robot.model.njoints, size=K)  # 0 is the world
    points, normals = rng.standard_normal((K, 3)), rng.standard_normal((K, 3))
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    got = model.point_rows(Q, state, joints, points, normals)
    for k in range(K):
        pin.computeJointJacobians(model.model, model.data, Q[state[k]])
        ref = model.normal_rows(joints[k:k + 1], points[k:k + 1], normals[k:k + 1])
        np.testing.assert_allclose(got[k:k + 1], ref, rtol=0, atol=1e-12)
    assert not got[joints == 0].any()


def _witness_penalties(model: ClearanceModel, S: np.ndarray, margins: np.ndarray) -> tuple[float, np.ndarray]:
    """The clearance penalty from the witness rows of S (`witness_rows_batch`): the sum of gap^2 over the rows with
    gap = (margin + BUFFER - value) / BUFFER > 0 and its gradient per state, row by row."""
    rows = model.witness_rows_batch(S)
    total, G = 0.0, np.zeros((len(S), 14))
    for state, pair, value, gradient in zip(rows.state, rows.pairs, rows.value, rows.gradient, strict=True):
        gap = (margins[pair] + BUFFER - value) / BUFFER
        if gap > 0:
            total += gap * gap
            G[state] += (-2.0 * gap / BUFFER) * gradient
    return total, G


def test_penalty_batch_equals_the_witness_rows(ws, near_states, monkeypatch):
    """The compiled clearance penalty (gate, GJK and rows in one call) equals the penalty of the witness rows, and
    falls back to them for a batch where a gated pair touches or overlaps (coal measures the penetration)."""
    model = _clearance(ws)
    margins = np.array([r.security_margin for r in ws.collision.geom_data.collisionRequests])
    rng = np.random.default_rng(4)
    batches = [near_states[i:i + 8] for i in range(0, len(near_states), 8)]
    batches += [near_states[rng.choice(len(near_states), 8)] + 0.1 * rng.standard_normal((8, 14)) for _ in range(10)]
    refs = [_witness_penalties(model, S, margins) for S in batches]
    fallbacks = []
    original = model.witness_rows_batch
    monkeypatch.setattr(model, "witness_rows_batch", lambda S: fallbacks.append(len(S)) or original(S))
    compiled = penalized = 0
    for S, (total, G) in zip(batches, refs, strict=True):
        before = len(fallbacks)
        got_total, got_G = model.penalty_batch(S, margins, BUFFER)
        compiled += len(fallbacks) == before
        penalized += total > 0 and len(fallbacks) == before
        assert got_total == pytest.approx(total, rel=1e-12, abs=1e-15)
        np.testing.assert_allclose(got_G, G, rtol=0, atol=1e-12 * max(1.0, np.abs(G).max()))
    assert penalized >= 3 and compiled < len(batches)  # both paths taken, the compiled one with penalized rows
    with pytest.raises(ValueError, match="beyond the check distance"):
        model.penalty_batch(batches[0], margins + model.check_distance, BUFFER)


def test_penalty_on_given_frames_equals_the_penalty(ws, near_states):
    """`kernels.clearance.penalty_frames_batch` with the joint frames of the first K states given (as the path
    objective passes its vertices' frames from phi) returns exactly what `penalty_batch` computes from the
    configurations alone, for every K."""
    from workbench.clearance import CLOSEST_ITERATIONS
    from workbench.kernels import clearance as clearance_kernels
    from workbench.kernels.kinematics import joint_transforms_batch

    model = _clearance(ws)
    margins = np.array([r.security_margin for r in ws.collision.geom_data.collisionRequests])
    tail = (*model.penalty_kernel_args, margins, BUFFER, CLOSEST_ITERATIONS)
    placements, parents = ws.robot.kinematic_arrays()
    single = [clearance_kernels.penalty_batch(np.ascontiguousarray(q[None]), *tail) for q in near_states]
    near = [i for i, (status, total, _) in enumerate(single) if status == clearance_kernels.PENALIZED and total > 0]
    S = np.ascontiguousarray(near_states[near[:12]])
    frames = joint_transforms_batch(S, placements, parents)
    status, total, G = clearance_kernels.penalty_batch(S, *tail)
    assert status == clearance_kernels.PENALIZED and total > 0
    for k in (0, 1, 5, len(S)):
        got = clearance_kernels.penalty_frames_batch(S, np.ascontiguousarray(frames[:k]), 0, 0.0, *tail)
        assert got[0] == status and got[1] == total and np.array_equal(got[2], G), k


def test_penalty_classes_are_the_checkers_decisions(ws, near_states):
    """The classes `penalty_frames_batch` gives the states it decides (the path objective's vertex validity, on the
    penalty's GJK bounds) agree with coal and with the sphere checker wherever that decides: free (1) only where
    coal finds no collision and never where the checker finds one, COLLIDING only where coal finds one, and every
    state the checker calls free or colliding gets that answer. The gate stands for every exact pair once."""
    from workbench.clearance import CLOSEST_ITERATIONS
    from workbench.kernels import clearance as clearance_kernels
    from workbench.kernels import spheres as sphere_kernels
    from workbench.spheres import MARGIN_TOLERANCE

    model = _clearance(ws)
    checker = ws.collision
    member_list = model.penalty_kernel_args[1]
    assert sorted(member_list.tolist()) == list(range(len(checker.geom_data.collisionRequests)))
    margins = np.array([r.security_margin for r in checker.geom_data.collisionRequests])
    tail = (*model.penalty_kernel_args, margins, BUFFER, CLOSEST_ITERATIONS)
    frames = np.empty((0, 14, 4, 4))
    classes = sphere_kernels.classify_batch(near_states, *checker.classify_args)
    seen = {"free": 0, "colliding": 0, "undecided": 0}
    for q, c in zip(near_states, classes, strict=True):
        status, _, _, cls = clearance_kernels.penalty_frames_batch(np.ascontiguousarray(q[None]), frames, 1,
                                                                   MARGIN_TOLERANCE, *tail)
        free = checker.coal_free(q)
        if status == clearance_kernels.COLLIDING:
            seen["colliding"] += 1
            assert not free and c != 1
        elif status == clearance_kernels.PENALIZED:
            seen["free" if cls[0] == 1 else "undecided"] += 1
            assert c != -1
            assert free or cls[0] == 0
            assert cls[0] == 1 or c != 1
        else:  # TOUCHING: a gated pair overlaps, which the classes never call free
            assert status == clearance_kernels.TOUCHING and c != 1
        if c == -1:
            assert status == clearance_kernels.COLLIDING
    assert seen["free"] > 50 and seen["colliding"] > 10


def _reference_value_and_gradient(obj: PathObjective, z: np.ndarray):
    """The per-state objective that `PathObjective.value_and_gradient` replaced (one clearance query per near
    vertex and midpoint, pinocchio's Jacobians): the reference of the batched one."""
    got = obj.vertices(z)
    if got is None:
        return None
    X, Q, JQ = got
    if not obj.space.states_valid(Q):
        return None
    inner, J = (X, np.broadcast_to(np.eye(8), (obj.n, 8, 8))) if obj.flat else (Q, JQ)
    P = np.concatenate([obj.lifted[:1], inner, obj.lifted[-1:]])
    D = np.diff(P, axis=0)
    GD = D if obj.G is None else np.einsum("kij,kj->ki", obj.G, D)
    f = float(np.einsum("ki,ki->", D, GD)) / obj.energy0
    grad = np.einsum("nij,ni->nj", J, (2.0 / obj.energy0) * (GD[:-1] - GD[1:]))
    below = np.maximum((obj.lo + JOINT_BUFFER - Q) / JOINT_BUFFER, 0.0)
    above = np.maximum((Q - obj.hi + JOINT_BUFFER) / JOINT_BUFFER, 0.0)
    f += PENALTY * float(np.sum(below * below) + np.sum(above * above))
    grad += np.einsum("nij,ni->nj", JQ, (2.0 * PENALTY / JOINT_BUFFER) * (above - below))

    def penalty(q):
        rows = obj.clearance.query(q, support=False, gate=False)
        if not len(rows.value):
            return 0.0, np.zeros(14)
        gap = (obj.margins[rows.pairs] + BUFFER - rows.value) / BUFFER
        act = gap > 0
        if not act.any():
            return 0.0, np.zeros(14)
        gap = gap[act]
        return PENALTY * float(gap @ gap), (-2.0 * PENALTY / BUFFER) * gap @ rows.gradient[act]

    for i in np.flatnonzero(obj.clearance.maybe_near(Q)):
        f_i, g_q = penalty(Q[i])
        if f_i:
            f += f_i
            grad[i] += JQ[i].T @ g_q
    ends = np.concatenate([obj.anchor[:1], X, obj.anchor[-1:]])
    mids = 0.5 * (ends[1:] + ends[:-1])
    if obj.explicit:
        M, ok = obj.space.manifold.phi_batch(mids)
        if not ok.all():
            return None
        JM = obj.space.manifold.dphi_batch(M)
    else:
        M, JM = mids, np.broadcast_to(np.eye(14), (len(mids), 14, 14))
    for k in np.flatnonzero(obj.clearance.maybe_near(M)):
        f_k, g_m = penalty(M[k])
        if not f_k:
            continue
        f += f_k
        g_end = 0.5 * (JM[k].T @ g_m)
        for j in (k - 1, k):
            if 0 <= j < obj.n:
                grad[j] += g_end if obj.explicit else JQ[j].T @ g_end
    return f, grad


@pytest.mark.parametrize("rep, metric", [("explicit", "euclidean"), ("explicit", "kinetic"), ("explicit", "flat"),
                                         ("implicit", "euclidean")])
def test_objective_equals_the_per_state_reference(ws, raw_paths, rep, metric):
    space = make_space(ws.geometry(rep, metric), ws.collision, seed=0)
    anchor = space.geometry.reparameterize(densify(space, raw_paths[rep], 0.1), 32)
    obj = PathObjective(space, anchor, ClearanceModel(ws.collision,
                                                       check_distance=PathObjective.check_distance(space.checker)))
    rng = np.random.default_rng(2)
    compared = penalized = 0
    for scale in (0.0, 1e-3, 1e-2, 3e-2):
        for _ in range(4):
            z = scale * rng.standard_normal(obj.shape)
            ref = _reference_value_and_gradient(obj, z)
            got = obj.value_and_gradient(z)
            assert (ref is None) == (got is None)
            if ref is None:
                continue
            compared += 1
            assert got[0] == pytest.approx(ref[0], rel=1e-9, abs=1e-12)
            # compiled GJK against coal's (module docstring): a distance error e moves a row's gap by e / BUFFER and
            # its gradient term, 2 PENALTY gap / BUFFER times the row, by 2 PENALTY e / BUFFER^2 times the row
            bound = 2.0 * PENALTY / BUFFER**2 * GJK_TOLERANCE
            np.testing.assert_allclose(got[1], ref[1], rtol=0, atol=bound * max(1.0, np.abs(ref[1]).max()))
            without = dict(vars(obj))
            obj._clearance_penalty = lambda q: (0.0, np.zeros(14))  # the per-state hook switches clearance off
            penalized += obj.value_and_gradient(z)[0] < got[0]
            vars(obj).clear()
            vars(obj).update(without)
    assert compared >= 8
    assert penalized >= 1  # the paths come close enough to the shelf for the clearance rows to matter
    assert path_objective.PathObjective.check_distance(space.checker) > BUFFER



@pytest.mark.parametrize("rep, metric", [("explicit", "euclidean"), ("explicit", "kinetic"), ("explicit", "flat"),
                                         ("implicit", "euclidean"), ("implicit", "kinetic")])
def test_compiled_objective_equals_the_numpy_one(ws, raw_paths, rep, metric, monkeypatch):
    """The objective in one compiled call (`kernels.objective`) equals the numpy code beside it: the same
    None (invalid vertex or midpoint), values to 1e-12 relative and gradients to 1e-10 of their largest entry (the
    same kernels for phi, Dphi, the projection, validity and clearance rows; the order of the sums and the tangent
    projector's solve differ), and it does not
    call the clearance model in at least 8 evaluations (where a gated pair touches, it hands over to the numpy code,
    which does)."""
    space = make_space(ws.geometry(rep, metric), ws.collision, seed=0)
    anchor = space.geometry.reparameterize(densify(space, raw_paths[rep], 0.1), 32)
    clearance = ClearanceModel(ws.collision, check_distance=PathObjective.check_distance(space.checker))
    compiled, numpy_code = PathObjective(space, anchor, clearance), PathObjective(space, anchor, clearance)
    without_clearance = PathObjective(space, anchor, clearance)
    assert compiled._compiled is not None
    numpy_code._compiled = without_clearance._compiled = None
    without_clearance._clearance_penalty = lambda q: (0.0, np.zeros(14))
    calls = []
    original = clearance.penalty_batch
    monkeypatch.setattr(clearance, "penalty_batch", lambda *a: calls.append(1) or original(*a))
    rng = np.random.default_rng(8)
    valid = invalid = penalized = compiled_only = 0
    for scale in (0.0, 1e-3, 1e-2, 3e-2, 1e-1):
        for _ in range(6):
            z = scale * rng.standard_normal(compiled.shape)
            before = len(calls)
            got = compiled.value_and_gradient(z)
            compiled_only += len(calls) == before
            ref = numpy_code.value_and_gradient(z)
            assert (got is None) == (ref is None)
            if ref is None:
                invalid += 1
                continue
            valid += 1
            assert got[0] == pytest.approx(ref[0], rel=1e-12, abs=0.0)
            np.testing.assert_allclose(got[1], ref[1], rtol=0, atol=1e-10 * max(1.0, np.abs(ref[1]).max()))
            penalized += without_clearance.value_and_gradient(z)[0] < ref[0]
    assert valid >= 8 and invalid >= 1 and penalized >= 1 and compiled_only >= 8


def test_objective_hands_a_touching_pair_to_the_numpy_code(ws, raw_paths):
    """When the compiled objective reports a gated pair that touches (TOUCHING: GJK has no witness there),
    value_and_gradient returns the numpy code's answer, which asks coal; INVALID is the objective's None."""
    from workbench.kernels.objective import INVALID, OK, TOUCHING

    assert len({OK, INVALID, TOUCHING}) == 3
    space = make_space(ws.geometry("explicit", "euclidean"), ws.collision, seed=0)
    anchor = space.geometry.reparameterize(densify(space, raw_paths["explicit"], 0.1), 32)
    clearance = ClearanceModel(ws.collision, check_distance=PathObjective.check_distance(space.checker))
    obj, numpy_code = PathObjective(space, anchor, clearance), PathObjective(space, anchor, clearance)
    numpy_code._compiled = None
    z = 1e-3 * np.random.default_rng(9).standard_normal(obj.shape)
    expected = numpy_code.value_and_gradient(z)
    assert expected is not None
    args = obj._compiled[1]
    obj._compiled = (lambda *a: (TOUCHING, 0.0, np.zeros(obj.shape)), args)
    got = obj.value_and_gradient(z)
    assert got[0] == expected[0]
    np.testing.assert_array_equal(got[1], expected[1])
    obj._compiled = (lambda *a: (INVALID, 0.0, np.zeros(obj.shape)), args)
    assert obj.value_and_gradient(z) is None


# ------------------------------------------------------------------------------------------ shortcuts
def _reference_edge_length(space, x, y):
    """One edge's induced length, one edge at a time (the code `edge_lengths` replaced)."""
    from workbench.planning.postprocess import SUBSTEP, step_costs

    m = max(1, int(np.ceil(np.max(np.abs(y - x)) / SUBSTEP)))
    if m == 1:
        pts = np.stack([x, y])
    else:
        P, ok = space.admit_batch(x + (y - x) * (np.arange(1, m) / m)[:, None])
        if not ok.all():
            return np.inf
        pts = np.concatenate([x[None], P, y[None]])
    return float(np.sum(step_costs(space, pts[:-1], pts[1:])))


def _reference_shortcut(space, path, rng, attempts=100):
    path = [np.asarray(p, dtype=float) for p in path]
    seg = [_reference_edge_length(space, a, b) for a, b in itertools.pairwise(path)]
    for _ in range(attempts):
        if len(path) < 3:
            break
        i, j = sorted(rng.choice(len(path), size=2, replace=False))
        if j - i < 2:
            continue
        direct = _reference_edge_length(space, path[i], path[j])
        if direct < sum(seg[i:j]) - 1e-9 and space.edge_valid(path[i], path[j]):
            path = path[: i + 1] + path[j:]
            seg = [*seg[:i], direct, *seg[j:]]
    return np.array(path)


def _reference_partial_shortcut(space, path, rng, attempts=200):
    path = np.array(path, dtype=float)
    n, dim = path.shape
    seg = np.array([_reference_edge_length(space, a, b) for a, b in itertools.pairwise(path)])
    for _ in range(attempts):
        if n < 3:
            break
        i, j = sorted(rng.choice(n, size=2, replace=False))
        if j - i < 2:
            continue
        mask = rng.uniform(size=dim) < 0.5
        if not mask.any():
            continue
        t = (np.arange(i, j + 1) - i) / (j - i)
        cand = path[i:j + 1].copy()
        cand[:, mask] = path[i, mask] + t[:, None] * (path[j, mask] - path[i, mask])
        inner, ok = space.admit_batch(cand[1:-1])
        if not ok.all():
            continue
        cand[1:-1] = inner
        new = np.array([_reference_edge_length(space, a, b) for a, b in itertools.pairwise(cand)])
        if new.sum() >= seg[i:j].sum() - 1e-9:
            continue
        if all(space.edge_valid(a, b) for a, b in itertools.pairwise(cand)):
            path[i:j + 1] = cand
            seg[i:j] = new
    return path


@pytest.mark.parametrize("rep, metric", [("explicit", "euclidean"), ("explicit", "kinetic"), ("explicit", "flat"),
                                         ("implicit", "euclidean")])
def test_edge_lengths_equal_one_edge_at_a_time(ws, raw_paths, rep, metric):
    from workbench.planning.postprocess import edge_lengths

    space = make_space(ws.geometry(rep, metric), ws.collision, seed=0)
    path = densify(space, raw_paths[rep], 0.1)
    rng = np.random.default_rng(4)
    pairs = rng.integers(0, len(path), size=(60, 2))
    X, Y = path[pairs[:, 0]], path[pairs[:, 1]]
    if rep == "explicit":  # some chords leave the chart: inf
        Y = np.concatenate([Y, Y[:5] + 3.0 * rng.standard_normal((5, 8))])
        X = np.concatenate([X, X[:5]])
    got = edge_lengths(space, X, Y)
    ref = np.array([_reference_edge_length(space, x, y) for x, y in zip(X, Y, strict=True)])
    np.testing.assert_array_equal(got, ref)
    assert np.isfinite(got).sum() >= 40


def test_edge_sums_equal_numpys_sum_of_each_run():
    """Runs of 1-20 terms over six orders of magnitude (and an inf): each sum is np.sum's bit for bit, also for the
    runs of fewer than SEQUENTIAL_BELOW terms that are added in vectorized passes."""
    from workbench.planning.postprocess import SEQUENTIAL_BELOW, edge_sums

    rng = np.random.default_rng(6)
    m = rng.integers(1, 21, size=3000)
    costs = rng.uniform(size=int(m.sum())) * 10.0 ** rng.integers(-3, 3, size=int(m.sum()))
    costs[17] = np.inf
    bounds = np.concatenate([[0], np.cumsum(m)])
    expected = np.array([np.sum(costs[lo:hi]) for lo, hi in itertools.pairwise(bounds)])
    np.testing.assert_array_equal(edge_sums(costs, m), expected)
    short = m < SEQUENTIAL_BELOW
    sequential = np.array([sum(costs[lo:hi].tolist()) for lo, hi in itertools.pairwise(bounds)])
    assert short.sum() > 500 and np.any(sequential[~short] != expected[~short])  # numpy's long runs are not


@pytest.mark.parametrize("metric", ["euclidean", "kinetic"])
def test_edge_lengths_stop_only_edges_longer_than_their_budgets(ws, raw_paths, metric):
    """With budgets, an edge's length is the unbudgeted one, or inf when that is longer than its budget; the
    compiled chart's steps are each the midpoint distance between the ends `curve_step` gives (as the singular
    steps' fallback measures them)."""
    from workbench.geometry.induced import curve_step
    from workbench.kernels.midpoint import CURVE_MEASURED
    from workbench.planning.postprocess import SUBSTEP, edge_lengths

    space = make_space(ws.geometry("explicit", metric), ws.collision, seed=0)
    path = densify(space, raw_paths["explicit"], 0.1)
    rng = np.random.default_rng(5)
    pairs = rng.integers(0, len(path), size=(80, 2))
    X, Y = path[pairs[:, 0]], path[pairs[:, 1]]
    full = edge_lengths(space, X, Y)
    budgets = full * rng.uniform(0.5, 1.5, size=len(full))
    got = edge_lengths(space, X, Y, budgets)
    stopped = np.isinf(got) & np.isfinite(full)
    np.testing.assert_array_equal(got[~stopped], full[~stopped])
    assert np.all(full[stopped] > budgets[stopped])
    np.testing.assert_array_equal(stopped, np.isfinite(full) & (full > budgets))  # all beyond rounding
    assert stopped.sum() >= 10 and (~stopped & np.isfinite(got)).sum() >= 10
    measured = np.flatnonzero(np.isfinite(full))[:6]
    costs, m, status, _ = space.geometry.chart_curve_costs(X[measured], Y[measured], SUBSTEP, np.full(6, np.inf))
    assert np.all(status == CURVE_MEASURED) and m.sum() > 6
    for s in range(int(m.sum())):
        a, b = curve_step(X[measured], Y[measured], m, s)
        assert costs[s] == space.geometry.pair_distances(a[None], b[None])[0]


@pytest.mark.parametrize("rep, metric", [("explicit", "kinetic"), ("implicit", "euclidean"), ("implicit", "kinetic")])
def test_edge_lengths_are_inf_when_no_edge_is_admitted(ws, raw_paths, rep, metric):
    """Every edge leaves the manifold's domain (3 rad past the path on every coordinate): no sub-step to measure,
    so every length is inf (this raised in the kinetic metric's empty mass-matrix batch, in a B->T protocol trial)."""
    from workbench.planning.postprocess import edge_lengths

    space = make_space(ws.geometry(rep, metric), ws.collision, seed=0)
    X = np.asarray(raw_paths[rep][:4], dtype=float)
    got = edge_lengths(space, X, X + 3.0)
    assert got.shape == (4,) and np.isinf(got).all()


@pytest.mark.parametrize("rep, metric", [("explicit", "euclidean"), ("explicit", "kinetic"), ("explicit", "flat"),
                                         ("implicit", "euclidean")])
def test_batched_shortcuts_equal_one_attempt_at_a_time(ws, raw_paths, rep, metric):
    from workbench.planning.postprocess import partial_shortcut, shortcut

    space = make_space(ws.geometry(rep, metric), ws.collision, seed=0)
    dense = densify(space, raw_paths[rep], 0.1)
    for fn, ref_fn, path, attempts in ((shortcut, _reference_shortcut, raw_paths[rep], 100),
                                       (shortcut, _reference_shortcut, dense, 300),
                                       (partial_shortcut, _reference_partial_shortcut, dense, 200)):
        for seed in (0, 1):
            r1, r2 = np.random.default_rng(seed), np.random.default_rng(seed)
            got, ref = fn(space, path, r1, attempts=attempts), ref_fn(space, path, r2, attempts=attempts)
            np.testing.assert_array_equal(got, ref)
            assert r1.bit_generator.state == r2.bit_generator.state  # the generator is left where it would be
            if fn is shortcut:
                assert len(got) < len(path)


@pytest.mark.parametrize("rep", ["explicit", "implicit"])
def test_verification_checks_every_state_it_checked_before(ws, raw_paths, rep, monkeypatch):
    """The re-check skips only a segment's first state when it is bit for bit the previous segment's last one:
    every state of every segment is still checked (collision, limits, grasp)."""
    from workbench.planning import verify

    manifold = ws.manifold(rep)
    path = raw_paths[rep]
    expected = [verify._segment_states(manifold, a, b, 0.02) for a, b in itertools.pairwise(path)]
    expected = {q.tobytes() for Q in expected for q in Q}
    seen = []
    original = verify.pin.computeCollisions

    def spy(model, data, pairs, q, stop):
        seen.append(np.array(q).tobytes())
        return original(model, data, pairs, q, stop)

    monkeypatch.setattr(verify.pin, "computeCollisions", spy)
    check = verify.verify_path(manifold, ws.collision, path)
    assert check.valid
    assert set(seen) == expected and check.states == len(seen)
    assert len(seen) == len(set(seen))  # no state twice in a row


def test_uncertain_pairs_cover_every_pair_coal_finds_within_the_margin(ws, near_states):
    """Conservative: each pair coal finds closer than its margin (every pair, no broad phase) is among the sphere
    checker's uncertain pairs, for the planner's checker and for the clearance gate (margin: the check distance)."""
    rng = np.random.default_rng(8)
    lim = ws.robot.limits
    Q = np.concatenate([near_states, rng.uniform(lim.q_lo, lim.q_hi, size=(200, 14))])
    data = ws.robot.model.createData()
    flagged_total = 0
    for checker in (ws.collision, _clearance(ws)._gate):
        counts, pairs = checker.uncertain_pairs_batch(Q)
        starts = np.concatenate([[0], np.cumsum(counts)])
        gd = pin.GeometryData(checker.geom_model)
        for req, ref in zip(gd.collisionRequests, checker.geom_data.collisionRequests, strict=True):
            req.security_margin = ref.security_margin
        for i, q in enumerate(Q):
            pin.computeCollisions(ws.robot.model, data, checker.geom_model, gd, q, False)
            flagged = {k for k, r in enumerate(gd.collisionResults) if r.isCollision()}
            assert flagged <= set(pairs[starts[i]:starts[i + 1]].tolist())
            flagged_total += len(flagged)
    assert flagged_total > 50


def test_bench_postprocess_cli_smallest(tmp_path, capsys, monkeypatch):
    import json

    import workbench.motion as motion
    from workbench.cli import main

    warmed, warm_up = [], motion.warm_up
    monkeypatch.setattr(motion, "warm_up", lambda ws: (warmed.append(ws), warm_up(ws)))
    out = tmp_path / "pp.json"
    assert main(["bench", "postprocess", "--cases", "M->T:explicit:euclidean", "--max-iterations", "1500",
                 "--json", str(out), "--label", "after"]) == 0
    data = json.loads(out.read_text())["after"]
    (record,) = data["records"]
    assert record["success"] and record["verification"].endswith("states ok")
    assert set(record["cpu_s"]) == {"postprocess", "verify_path", "induced_lengths"}
    assert set(record["profile"]["cumulative_s"]) == {"postprocess", "verify_path", "induced_lengths"}
    assert record["lengths"]["euclidean"] > 0 and data["median_postprocess_s_explicit"] == record["postprocess_s"]
    assert "median explicit" in capsys.readouterr().out
    assert len(warmed) == 1  # the cases' clocks do not include numba's cache loads
