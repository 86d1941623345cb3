"""Post-processing of planner paths under the induced cost: randomized shortcutting, L-BFGS smoothing of the
discrete induced energy (whose minimizers are the paths of least discrete induced length, at constant speed) with
validity kept, and arclength reparameterization under the planning metric. (A path's induced lengths under the
reporting measures are `workbench.geometry.paths.induced_lengths`.)
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from workbench.clearance import ClearanceModel
from workbench.errors import WorkbenchError
from workbench.kernels.midpoint import CURVE_MEASURED
from workbench.planning.path_objective import PathObjective, Whitening
from workbench.planning.space import PlanningSpace

SUBSTEP = 0.1  # rad: longest parameter step over which one midpoint distance measures a post-processing edge


def step_costs(space: PlanningSpace, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Induced lengths (K,) of short steps A[k] -> B[k] (<= SUBSTEP), in one batch. Explicit: the midpoint distance
    |b - a|_g(mid). Implicit: the G-length of the joint chord at its midpoint, equal to the induced length to second
    order and free of the inverse retractions that make the implicit midpoint distance ~20x dearer."""
    if space.geometry.explicit:
        space.stats["cost_evaluations"] += len(A)
        return space.geometry.pair_distances(A, B)
    D = B - A
    G = space.geometry.metric.matrix_batch(0.5 * (A + B))
    return np.sqrt(np.einsum("ki,kij,kj->k", D, G, D))


def curve_points(space: PlanningSpace, x: np.ndarray, y: np.ndarray, step: float) -> np.ndarray | None:
    """Points (m+1, dim) along the local curve x -> y (x and y included), admitted onto the manifold, no planning
    coordinate moving more than `step` between consecutive points; None when one is not admitted."""
    m = max(1, int(np.ceil(np.max(np.abs(y - x)) / step)))
    if m == 1:
        return np.stack([x, y])
    P, ok = space.admit_batch(x + (y - x) * (np.arange(1, m) / m)[:, None])
    if not ok.all():
        return None
    return np.concatenate([x[None], P, y[None]])


def edge_lengths(space: PlanningSpace, X: np.ndarray, Y: np.ndarray, budgets: np.ndarray | None = None
                 ) -> np.ndarray:
    """Induced lengths (K,) of the local curves X[k] -> Y[k] (X, Y (K, dim)), each the sum of `step_costs` over its
    `curve_points` at steps of <= SUBSTEP, every edge in one batch with the same sub-steps and the same values as
    one edge at a time: on the chart under a metric its compiled distance knows, one compiled call for every edge
    (`InducedGeometry.chart_curve_costs`); otherwise every edge's sub-step points admitted in one call and every
    sub-step measured in one call (`step_costs`). inf for an edge with a point not admitted, and, given
    `budgets` (K,), possibly for an edge longer than its budget (its measurement stopped there)."""
    X = np.asarray(X, dtype=float).reshape(len(X), -1)
    Y = np.asarray(Y, dtype=float).reshape(len(Y), -1)
    K = len(X)
    out = np.full(K, np.inf)
    if not K:
        return out
    if space.geometry.explicit:
        curves = space.geometry.chart_curve_costs(X, Y, SUBSTEP, np.full(K, np.inf) if budgets is None else budgets)
        if curves is not None:
            costs, m, status, computed = curves
            space.stats["cost_evaluations"] += computed
            measured = status == CURVE_MEASURED
            out[measured] = edge_sums(costs, m)[measured]
            return out
    m = np.maximum(1, np.ceil(np.max(np.abs(Y - X), axis=1) / SUBSTEP).astype(np.int64))
    ok_edge = np.ones(K, dtype=bool)
    inner_count = m - 1
    # every edge's points x, x + (y - x) * (i / m) for i = 1..m-1 (admitted), y, one after the other
    first = np.concatenate([[0], np.cumsum(m + 1)[:-1]])
    pts = np.empty((int(np.sum(m + 1)), X.shape[1]))
    pts[first] = X
    pts[first + m] = Y
    if inner_count.any():
        edge = np.repeat(np.arange(K), inner_count)
        i = np.arange(len(edge)) - np.repeat(np.cumsum(inner_count) - inner_count, inner_count) + 1
        P, ok = space.admit_batch(X[edge] + (Y[edge] - X[edge]) * (i / m[edge])[:, None])
        pts[first[edge] + i] = P
        ok_edge[edge[~ok]] = False
    # sub-steps of the admitted edges: point k -> k + 1 within each edge
    keep = np.repeat(ok_edge, m)
    starts = (np.repeat(first, m) + np.arange(int(m.sum())) - np.repeat(np.cumsum(m) - m, m))[keep]
    out[ok_edge] = edge_sums(step_costs(space, pts[starts], pts[starts + 1]), m[ok_edge])
    return out


SEQUENTIAL_BELOW = 8  # numpy's pairwise summation adds fewer terms than this one after the other


def edge_sums(costs: np.ndarray, m: np.ndarray) -> np.ndarray:
    """The sums (K,) of K runs of m (K,) terms laid end to end in costs (sum m,), each equal to np.sum of its run
    bit for bit: the runs of fewer than SEQUENTIAL_BELOW terms added term after term in one vectorized pass per
    position (as numpy adds them), the longer ones by np.sum itself. Replaces one np.sum call per edge (~3 µs)."""
    first = np.concatenate([[0], np.cumsum(m)[:-1]]).astype(np.int64)
    short = m < SEQUENTIAL_BELOW
    out = np.zeros(len(m))
    for i in range(int(m[short].max(initial=0))):
        rows = np.flatnonzero(short & (m > i))
        out[rows] += costs[first[rows] + i]
    for k in np.flatnonzero(~short).tolist():
        out[k] = np.sum(costs[first[k]:first[k] + m[k]])
    return out


def path_length(space: PlanningSpace, path: np.ndarray) -> float:
    path = np.asarray(path, dtype=float)
    return float(sum(edge_lengths(space, path[:-1], path[1:]).tolist())) if len(path) > 1 else 0.0


def chord_bound(space: PlanningSpace) -> bool:
    """Whether |y - x| (2-norm of the planning points) bounds the length `edge_lengths` gives x -> y from below, so
    that an attempt whose bound already exceeds what it must beat can be refused without measuring it: true when
    every sub-step costs its own chord's 2-norm (the implicit representation under the Euclidean metric: joint
    chords between the admitted points, and by the triangle inequality their sum is at least |y - x|; the flat
    metric: steps along the chord itself). Refusals use the bound shrunk by 1e-12 (relative), far beyond rounding."""
    metric = space.geometry.metric.name
    return metric == "flat" or (not space.geometry.explicit and metric == "euclidean")


def _bound_refuses(bound: float, threshold: float) -> bool:
    return bound * (1.0 - 1e-12) >= threshold


def _copy_generator(rng: np.random.Generator) -> np.random.Generator:
    """A new generator of rng's kind in rng's state (the shortcut's speculative draws; later synced by setting its
    state, which is cheaper than building another)."""
    spec = np.random.Generator(type(rng.bit_generator)())
    spec.bit_generator.state = rng.bit_generator.state
    return spec


def shortcut(space: PlanningSpace, path: np.ndarray, rng: np.random.Generator, attempts: int = 100,
             batch: int = 8) -> np.ndarray:
    """Randomized shortcutting: replace the sub-path between two random vertices by the direct local curve when it
    is valid and shorter under the induced cost.

    Evaluated speculatively in batches, with the same result as one attempt at a time: a copy of the generator
    draws the next attempts' vertex pairs as if none were accepted (the draws depend only on the number of
    vertices), and the attempts are taken in order; at the first one accepted the generator is set to the state
    after that attempt's draw and the rest of the batch is dropped. The batch doubles (up to 64) while no attempt is
    accepted. Where `chord_bound` holds, an attempt whose chord is already no shorter than the sub-path is refused
    unmeasured (it would be refused anyway); the rest are then nearly all shorter and mostly invalid, so their
    validity is checked first and only a valid one is measured (`_first_valid_valid_first`). Otherwise the
    batch's direct curves are measured in one call (`edge_lengths`) and only the shorter ones are checked
    (`_first_valid_measured_first`). Either order accepts the same attempt."""
    path = [np.asarray(p, dtype=float) for p in path]
    seg = edge_lengths(space, np.array(path[:-1]), np.array(path[1:])).tolist() if len(path) > 1 else []
    bounded = chord_bound(space)
    done, size = 0, batch
    spec = _copy_generator(rng)
    while done < attempts and len(path) >= 3:
        n = len(path)
        spec.bit_generator.state = rng.bit_generator.state
        draws, states = [], []
        for _ in range(min(size, attempts - done)):
            i, j = sorted(spec.choice(n, size=2, replace=False))
            draws.append((int(i), int(j)))
            states.append(spec.bit_generator.state)
        todo = [t for t, (i, j) in enumerate(draws) if j - i >= 2]
        if bounded:  # refused by the chord bound on the current path (the batch ends at the first change)
            todo = [t for t in todo if not _bound_refuses(
                float(np.linalg.norm(path[draws[t][1]] - path[draws[t][0]])), sum(seg[draws[t][0]:draws[t][1]]) - 1e-9)]
        taken = _first_valid_valid_first(space, path, seg, draws, todo) if bounded else \
            _first_valid_measured_first(space, path, seg, draws, todo)
        if taken is None:
            done += len(draws)
            rng.bit_generator.state = states[-1]
        else:
            t, d = taken
            i, j = draws[t]
            done += t + 1
            path = path[: i + 1] + path[j:]
            seg = [*seg[:i], d, *seg[j:]]
            rng.bit_generator.state = states[t]
        size = min(2 * size, 64) if taken is None else batch
    return np.array(path)


def _first_valid_measured_first(space: PlanningSpace, path: list[np.ndarray], seg: list[float],
                                draws: list[tuple[int, int]], todo: list[int]) -> tuple[int, float] | None:
    """(t, length) of the first attempt t in `todo` whose direct curve path[i] -> path[j] (draws[t] = (i, j)) is
    shorter than the sub-path it replaces (the edge lengths `seg`) and valid, or None: every attempt measured in
    one batch (each only until it is certainly not shorter: `edge_lengths`' budgets), then the shorter ones checked
    in order."""
    if not todo:
        return None
    beat = [sum(seg[draws[t][0]:draws[t][1]]) - 1e-9 for t in todo]
    lengths = edge_lengths(space, np.array([path[draws[t][0]] for t in todo]),
                           np.array([path[draws[t][1]] for t in todo]), np.array(beat))
    for t, d, b in zip(todo, lengths.tolist(), beat, strict=True):
        i, j = draws[t]
        if d < b and space.edge_valid(path[i], path[j]):
            return t, d
    return None


def _first_valid_valid_first(space: PlanningSpace, path: list[np.ndarray], seg: list[float],
                             draws: list[tuple[int, int]], todo: list[int]) -> tuple[int, float] | None:
    """As `_first_valid_measured_first`, checking each attempt's validity first and measuring only the valid ones.
    On B->M and B->T under the implicit representation's Euclidean metric (seed 0), ~2,000-2,100 of the attempts
    the chord bound leaves are shorter and 21-37 are not, and most of the shorter ones collide: measuring only the
    valid ones made post-processing 11-24 % cheaper on the seed-0 candidates of M->T, B->T and B->M, with the same
    paths."""
    for t in todo:
        i, j = draws[t]
        if space.edge_valid(path[i], path[j]):
            d = float(edge_lengths(space, path[i][None], path[j][None])[0])
            if d < sum(seg[i:j]) - 1e-9:
                return t, d
    return None


def partial_shortcut(space: PlanningSpace, path: np.ndarray, rng: np.random.Generator,
                     attempts: int = 200, batch: int = 16) -> np.ndarray:
    """Partial shortcutting (as OMPL's partialShortcutPath): between two random vertices, replace a random subset of
    the coordinates by their straight interpolation (re-admitting each changed point onto the manifold), and keep
    the change when every new edge is valid and the path gets shorter. Removes joint wiggles that a full
    shortcut cannot, because the full chord collides.

    The number of vertices never changes, so every attempt's draws (two vertices, then the coordinate mask) are
    made first, exactly as one attempt at a time makes them; the candidates are then evaluated in batches against
    the current path (their points admitted in one call, their edges measured in one call), and after an accepted
    change the rest of the batch is evaluated again on the changed path: the same result as one at a time."""
    path = np.array(path, dtype=float)
    n, dim = path.shape
    seg = edge_lengths(space, path[:-1], path[1:])
    plans = []  # (i, j, mask) of the attempts that reach the candidate, in order
    for _ in range(attempts):
        if n < 3:
            break
        i, j = sorted(rng.choice(n, size=2, replace=False))
        if j - i < 2:
            continue
        mask = rng.uniform(size=dim) < 0.5
        if not mask.any():
            continue
        plans.append((int(i), int(j), mask))
    t, size = 0, 1
    while t < len(plans):
        block = plans[t:t + size]
        cands = []
        for i, j, mask in block:
            s = (np.arange(i, j + 1) - i) / (j - i)
            cand = path[i:j + 1].copy()
            cand[:, mask] = path[i, mask] + s[:, None] * (path[j, mask] - path[i, mask])
            cands.append(cand)
        inner, ok = space.admit_batch(np.concatenate([c[1:-1] for c in cands]))
        at, admitted = 0, []
        for c in cands:
            m = len(c) - 2
            if ok[at:at + m].all():
                c[1:-1] = inner[at:at + m]
                admitted.append(c)
            else:
                admitted.append(None)
            at += m
        if chord_bound(space):  # refused by the chord bound: no need to measure the new edges
            for k, ((i, j, _), c) in enumerate(zip(block, admitted, strict=True)):
                if c is not None and _bound_refuses(float(np.sum(np.linalg.norm(np.diff(c, axis=0), axis=1))),
                                                    seg[i:j].sum() - 1e-9):
                    admitted[k] = None
        good = [c for c in admitted if c is not None]
        new_all = edge_lengths(space, np.concatenate([c[:-1] for c in good]), np.concatenate([c[1:] for c in good])
                               ) if good else np.zeros(0)
        at = 0
        changed = False
        for (i, j, _), cand in zip(block, admitted, strict=True):
            t += 1
            if cand is None:
                continue
            new = new_all[at:at + j - i]
            at += j - i
            if new.sum() >= seg[i:j].sum() - 1e-9:
                continue
            if all(space.edge_valid(a, b) for a, b in itertools.pairwise(cand)):
                path[i:j + 1] = cand
                seg[i:j] = new
                changed = True
                break
        size = 1 if changed else min(2 * size, batch)  # after a change, candidates far apart are rarely stale
    return path


def densify(space: PlanningSpace, path: np.ndarray, step: float) -> np.ndarray:
    """Insert points along each local curve so that no planning coordinate moves more than `step`."""
    out = [path[:1]]
    for a, b in itertools.pairwise(path):
        pts = curve_points(space, a, b, step)
        if pts is None:
            raise ValueError("a local curve left the manifold while densifying")
        out.append(pts[1:])
    return np.concatenate(out)


def clearance_model(space: PlanningSpace) -> ClearanceModel:
    """The clearance model of the path objective's penalties for the space's checker (`PathObjective.check_distance`),
    built once per post-processing (~10 ms: its own pinocchio data and coal's broad phase) and shared by its L-BFGS
    runs."""
    return ClearanceModel(space.checker, check_distance=PathObjective.check_distance(space.checker))


def smooth_lbfgs(space: PlanningSpace, path: np.ndarray, points: int = 48, rounds: int = 3,
                 iterations: int = 60, clearance: ClearanceModel | None = None) -> np.ndarray:
    """L-BFGS (scipy) on the discrete induced energy of the path resampled at `points` vertices, with clearance and
    joint-limit penalties (`PathObjective`), keeping validity. Returns the shortest valid path (N, dim) it met
    under the planning metric: the input `path` (valid) when no round improved on it.

    The variables are whitened (`Whitening`), so L-BFGS sees a near-identity Hessian. A vertex that turns invalid
    (collision, limits, chart, projection) is a wall the line search backs off from; the best evaluated iterate is
    kept. Each of `rounds` L-BFGS runs re-anchors the variables and the metric matrices at the previous run's best
    iterate; a round's result counts when every edge of it is valid, or else the first valid blend of it with its
    anchor (`_valid_blend`), which then anchors the next round. The rounds stop when the objective gains less than
    0.1 %. `clearance`: the penalties' clearance model (`clearance_model`, built here when None).
    """
    clearance = clearance or clearance_model(space)
    result, best_length = path, path_length(space, path)
    try:
        anchor = space.geometry.reparameterize(path, points)
    except WorkbenchError:
        anchor = path
    if len(anchor) <= 2:
        return result
    for _ in range(rounds):
        objective = PathObjective(space, anchor, clearance)
        at_anchor = objective.value_and_gradient(np.zeros(objective.shape))
        if at_anchor is None:
            if anchor is path:
                break
            anchor = path  # the resampled path cuts a corner out of the chart or into collision: start from the input
            continue
        whitening = Whitening(objective.gauss_newton_hessian())
        best = {"f": np.inf, "z": np.zeros(objective.shape)}

        def fun_and_grad(w: np.ndarray, objective=objective, whitening=whitening, best=best):
            z = whitening.offsets(w)
            got = objective.value_and_gradient(z)
            if got is None:
                return 1e6, np.zeros_like(w)
            f, grad = got
            if f < best["f"]:
                best["f"], best["z"] = f, z
            return f, whitening.gradient(grad)

        minimize(fun_and_grad, np.zeros(objective.size), jac=True, method="L-BFGS-B",
                 options={"maxiter": iterations})
        valid = _valid_blend(space, objective, best["z"])
        anchor = valid if valid is not None else objective.path(best["z"])
        if valid is not None:
            length = path_length(space, valid)
            if length < best_length:
                result, best_length = valid, length
        if best["f"] > (1.0 - 1e-3) * at_anchor[0]:
            break
    return result


BLENDS = (1.0, 0.5, 0.25)  # fractions of a round's best offsets tried, in order, until the path is valid


def _valid_blend(space: PlanningSpace, objective: PathObjective, z: np.ndarray) -> np.ndarray | None:
    """The path of offsets t * z for the first t in BLENDS whose path is valid at every edge state, or None. The
    objective sees clearance at the vertices and the chords' midpoints only, so a round's best iterate can cut a
    corner between them (a book edge through a shelf board between a vertex and its midpoint); moving back toward
    the anchor keeps part of the round's gain instead of discarding all of it."""
    for t in BLENDS:
        path = objective.path(t * z)
        if path is not None and _path_valid(space, path):
            return path
    return None


def _path_valid(space: PlanningSpace, path: np.ndarray) -> bool:
    return all(space.edge_valid(a, b) for a, b in itertools.pairwise(path))


def _fine_shortcut(space: PlanningSpace, path: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Shortcut on the path densified to SUBSTEP (shortcuts may start and end mid-edge), densified again."""
    return densify(space, shortcut(space, densify(space, path, SUBSTEP), rng, attempts=300), SUBSTEP)


@dataclass(frozen=True)
class RouteRanking:
    """How `select_route` ranks candidate routes: the `finalists` shortest after the vertex shortcut (None: every
    candidate) each get L-BFGS rounds (`smooth_lbfgs` keywords `lbfgs`), the fine shortcut before them (`fine_first`)
    or, for the winner alone, after them."""

    finalists: int | None
    fine_first: bool
    lbfgs: dict[str, int]


# One round of 30 iterations on 32 points tells the Euclidean and flat metrics' homotopy classes apart (on B->M under
# the Euclidean metric the short class ranks ahead by a factor of ~2). Measured on 16 plans with eight runs (explicit
# Euclidean B->M and B->T, implicit Euclidean B->M; 10 s, seeds 0-5 and 0-3): the converged ranking below gave the
# same medians (3.13 vs 3.14, 5.02 vs 5.03, 3.15 vs 3.14), once a long-class path (6.13 against 3.14), and cost
# 0.6-0.7 s more of CPU.
SHORT_RANKING = RouteRanking(finalists=3, fine_first=True, lbfgs={"points": 32, "rounds": 1, "iterations": 30})
# The kinetic-energy metric has two optima of near cost on B->M and M->B (1.56 and 1.71; the leader's wrist turns
# down to -0.6 or to -2.2 rad) whose routes leave the planner at 3-4, and which optimum a route reaches shows only
# once L-BFGS has gone most of the way: neither the vertex-shortcut length nor the short round ranks the 1.56 routes
# ahead. Measured on the same eight routes of 12 plans each of B->M and M->B (explicit, 10 s, seeds 0-11): the
# pipeline ended below 1.6 in 10 and 12 of 12 with this ranking, against 5 and 8 with the short one, and its
# post-processing took 1.43 and 1.36 s of CPU (medians) against 0.96 and 0.98 s. Fewer points do not make it cheaper
# (12 points: 9 and 9 of 12 at 1.34-1.38 s; 8 points: 4 and 4): an evaluation's cost is mostly fixed. The implicit
# kinetic-energy planner on B->M (seeds 0-3): 3 of 4 below 1.6 against 1 of 4, at 2.05 s against 1.49 s.
CONVERGED_RANKING = RouteRanking(finalists=None, fine_first=False, lbfgs={"points": 16, "rounds": 2, "iterations": 30})


def route_ranking(space: PlanningSpace) -> RouteRanking:
    """The ranking `select_route` uses under the space's planning metric: CONVERGED_RANKING for kinetic energy,
    SHORT_RANKING otherwise."""
    return CONVERGED_RANKING if space.geometry.metric.name == "kinetic" else SHORT_RANKING


def select_route(space: PlanningSpace, candidates: Sequence[np.ndarray], rng: np.random.Generator,
                 clearance: ClearanceModel | None = None) -> np.ndarray:
    """The candidate route (independent planner runs' paths) that post-processes shortest, with the work that
    chose it (`route_ranking`). Every candidate is first shortcut on its vertices (~0.01-0.05 s each); the
    ranking's finalists (the shortest of those, or all) get its L-BFGS rounds, from their fine-shortcut paths or
    from the vertex-shortcut ones, and the finalist whose rounds end shortest wins. Returns the winner's path after
    its rounds (the shortest valid path they met), fine-shortcut then if it was not before, densified to SUBSTEP,
    so that the stages after it start where the selection ended.

    Why finalists under the Euclidean and flat metrics: with 8 runs per plan (explicit kinetic B->M and T->B,
    implicit Euclidean B->M and B->T, 3 seeds each), the candidate that came out shortest after the L-BFGS round was
    among the three shortest after the vertex shortcut in 11 of 12 plans (in the twelfth the finalists' best was
    0.35 % longer), and the selection cost 1.4 s of CPU on average instead of 3.1 s for finishing all 8.
    `clearance`: the L-BFGS rounds' clearance model (`clearance_model`, built here when None)."""
    ranking = route_ranking(space)
    clearance = clearance or clearance_model(space)
    coarse = [shortcut(space, path, rng) for path in candidates]
    finalists = range(len(coarse)) if ranking.finalists is None else \
        np.argsort([path_length(space, p) for p in coarse], kind="stable")[:ranking.finalists]
    best, best_length = None, np.inf
    for i in finalists:
        start = _fine_shortcut(space, coarse[i], rng) if ranking.fine_first else coarse[i]
        out = smooth_lbfgs(space, start, **ranking.lbfgs, clearance=clearance)
        length = path_length(space, out)
        if length < best_length:
            best, best_length = out, length
    return densify(space, best, SUBSTEP) if ranking.fine_first else _fine_shortcut(space, best, rng)


def postprocess(space: PlanningSpace, candidates: Sequence[np.ndarray], rng: np.random.Generator,
                points: int = 60, smooth: bool = True) -> np.ndarray:
    """Shortcut (on the planner's vertices, then on the path densified to SUBSTEP, then partial shortcuts), smooth
    with L-BFGS (`smooth_lbfgs`), then resample uniformly in induced arclength under the planning metric. With
    several candidate paths (N_i, dim), `select_route` first chooses the one to finish. Between the stages the path
    is densified to steps of <= SUBSTEP, where a single midpoint distance measures a step."""
    clearance = clearance_model(space)
    if len(candidates) == 1:
        out = _fine_shortcut(space, shortcut(space, candidates[0], rng), rng)
    else:
        out = select_route(space, candidates, rng, clearance)
    out = partial_shortcut(space, out, rng, attempts=200)
    out = densify(space, out, SUBSTEP)
    if smooth:
        out = densify(space, smooth_lbfgs(space, out, clearance=clearance), SUBSTEP)
    try:  # the resampled chords may cut into the chart's margin or a collision between check states
        final = space.geometry.reparameterize(out, points)
    except WorkbenchError:
        return out
    return final if _path_valid(space, final) else out
