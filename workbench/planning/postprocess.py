"""Post-processing of planner paths under the induced cost: randomized shortcutting, L-BFGS smoothing of the
discrete induced energy (whose minimizers are the paths of least discrete induced length, at constant speed) with
validity kept, and arclength reparameterization under the planning metric.

Also `measure_lengths`: a path's induced length under the Euclidean and the kinetic-energy metric, each measured in
the path's own representation on its local curves densified to at most 0.02 rad of joint motion per step.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
from scipy.optimize import minimize

from workbench.clearance import ClearanceModel
from workbench.context import Workspace
from workbench.errors import WorkbenchError
from workbench.planning.path_objective import PathObjective, Whitening
from workbench.planning.space import PlanningSpace

SUBSTEP = 0.1  # rad: longest parameter step over which one midpoint distance measures a post-processing edge


def step_cost(space: PlanningSpace, a: np.ndarray, b: np.ndarray) -> float:
    """Induced length of one short step (<= SUBSTEP). Explicit: the midpoint distance |b - a|_g(mid). Implicit: the
    G-length of the joint chord at its midpoint, equal to the induced length to second order and free of the
    inverse retractions that make the implicit midpoint distance ~20x dearer."""
    if space.geometry.explicit:
        return space.cost(a, b)
    d = b - a
    return float(np.sqrt(d @ space.geometry.metric.matrix(0.5 * (a + b)) @ d))


def edge_length(space: PlanningSpace, x: np.ndarray, y: np.ndarray) -> float:
    """Induced length of the local curve x -> y, summed over sub-steps of <= SUBSTEP."""
    m = max(1, int(np.ceil(np.max(np.abs(y - x)) / SUBSTEP)))
    if m == 1:
        return step_cost(space, x, y)
    pts = [x] + [space.admit(x + (y - x) * (k / m)) for k in range(1, m)] + [y]
    if any(p is None for p in pts):
        return np.inf
    return float(sum(step_cost(space, a, b) for a, b in itertools.pairwise(pts)))


def path_length(space: PlanningSpace, path: np.ndarray) -> float:
    return float(sum(edge_length(space, a, b) for a, b in itertools.pairwise(path)))


def shortcut(space: PlanningSpace, path: np.ndarray, rng: np.random.Generator, attempts: int = 100) -> np.ndarray:
    """Randomized shortcutting: replace the sub-path between two random vertices by the direct local curve when it
    is valid and shorter under the induced cost."""
    path = [np.asarray(p, dtype=float) for p in path]
    seg = [edge_length(space, a, b) for a, b in itertools.pairwise(path)]
    for _ in range(attempts):
        if len(path) < 3:
            break
        i, j = sorted(rng.choice(len(path), size=2, replace=False))
        if j - i < 2:
            continue
        direct = edge_length(space, path[i], path[j])
        if direct < sum(seg[i:j]) - 1e-9 and space.edge_valid(path[i], path[j]):
            path = path[: i + 1] + path[j:]
            seg = [*seg[:i], direct, *seg[j:]]
    return np.array(path)


def partial_shortcut(space: PlanningSpace, path: np.ndarray, rng: np.random.Generator,
                     attempts: int = 200) -> np.ndarray:
    """Partial shortcutting (as OMPL's partialShortcutPath): between two random vertices, replace a random subset of
    the coordinates by their straight interpolation (re-admitting each changed point onto the manifold), and keep
    the change when every new edge is valid and the path gets shorter. Removes joint wiggles that a full
    shortcut cannot, because the full chord collides."""
    path = np.array(path, dtype=float)
    n, dim = path.shape
    seg = np.array([edge_length(space, a, b) for a, b in itertools.pairwise(path)])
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
        admitted = [cand[0]] + [space.admit(p) for p in cand[1:-1]] + [cand[-1]]
        if any(p is None for p in admitted):
            continue
        cand = np.array(admitted)
        new = np.array([edge_length(space, a, b) for a, b in itertools.pairwise(cand)])
        if new.sum() >= seg[i:j].sum() - 1e-9:
            continue
        if all(space.edge_valid(a, b) for a, b in itertools.pairwise(cand)):
            path[i:j + 1] = cand
            seg[i:j] = new
    return path


def densify(space: PlanningSpace, path: np.ndarray, step: float) -> np.ndarray:
    """Insert points along each local curve so that no planning coordinate moves more than `step`."""
    out = [path[0]]
    for a, b in itertools.pairwise(path):
        m = max(1, int(np.ceil(np.max(np.abs(b - a)) / step)))
        for k in range(1, m + 1):
            p = b if k == m else space.admit(a + (b - a) * (k / m))
            if p is None:
                raise ValueError("a local curve left the manifold while densifying")
            out.append(p)
    return np.array(out)


def smooth_lbfgs(space: PlanningSpace, path: np.ndarray, points: int = 48, rounds: int = 3,
                 iterations: int = 60) -> np.ndarray:
    """L-BFGS (scipy) on the discrete induced energy of the path resampled at `points` vertices, with clearance and
    joint-limit penalties (`PathObjective`), keeping validity. Returns the shortest valid path (N, dim) it met
    under the planning metric: the input `path` (valid) when no round improved on it.

    The variables are whitened (`Whitening`), so L-BFGS sees a near-identity Hessian. A vertex that turns invalid
    (collision, limits, chart, projection) is a wall the line search backs off from; the best evaluated iterate is
    kept. Each of `rounds` L-BFGS runs re-anchors the variables and the metric matrices at the previous run's best
    iterate; a round's result counts when every edge of it is valid. The rounds stop when the objective gains less
    than 0.1 %.
    """
    clearance = ClearanceModel(space.checker, check_distance=PathObjective.check_distance(space))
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
        anchor = objective.path(best["z"])
        if _path_valid(space, anchor):
            length = path_length(space, anchor)
            if length < best_length:
                result, best_length = anchor, length
        if best["f"] > (1.0 - 1e-3) * at_anchor[0]:
            break
    return result


def _path_valid(space: PlanningSpace, path: np.ndarray) -> bool:
    return all(space.edge_valid(a, b) for a, b in itertools.pairwise(path))


def _shortcut_stages(space: PlanningSpace, path: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Shortcut on the vertices, then on the path densified to SUBSTEP (shortcuts may start and end mid-edge)."""
    out = shortcut(space, path, rng)
    return shortcut(space, densify(space, out, SUBSTEP), rng, attempts=300)


def select_route(space: PlanningSpace, candidates: Sequence[np.ndarray], rng: np.random.Generator) -> np.ndarray:
    """The candidate route (independent planner runs' paths) that post-processes shortest: each is shortcut and
    given one short L-BFGS round (32 points, 30 iterations, ~1 s), which is enough to tell homotopy classes apart
    (on B->M under the kinetic metric the short class ranks at ~1.9 and the long one at 4.8-7, while their raw
    costs overlap). Returns the winner's shortcut path, densified to SUBSTEP."""
    best, best_length = None, np.inf
    for path in candidates:
        out = densify(space, _shortcut_stages(space, path, rng), SUBSTEP)
        length = path_length(space, smooth_lbfgs(space, out, points=32, rounds=1, iterations=30))
        if length < best_length:
            best, best_length = out, length
    return best


def postprocess(space: PlanningSpace, candidates: Sequence[np.ndarray], rng: np.random.Generator,
                points: int = 60, smooth: bool = True) -> np.ndarray:
    """Shortcut (on the planner's vertices, then on the path densified to SUBSTEP, then partial shortcuts), smooth
    with L-BFGS (`smooth_lbfgs`), then resample uniformly in induced arclength under the planning metric. With
    several candidate paths (N_i, dim), `select_route` first chooses the one to finish. Between the stages the path
    is densified to steps of <= SUBSTEP, where a single midpoint distance measures a step."""
    if len(candidates) == 1:
        out = densify(space, _shortcut_stages(space, candidates[0], rng), SUBSTEP)
    else:
        out = select_route(space, candidates, rng)
    out = partial_shortcut(space, out, rng, attempts=200)
    out = densify(space, out, SUBSTEP)
    if smooth:
        out = densify(space, smooth_lbfgs(space, out), SUBSTEP)
    try:  # the resampled chords may cut into the chart's margin or a collision between check states
        final = space.geometry.reparameterize(out, points)
    except WorkbenchError:
        return out
    return final if _path_valid(space, final) else out


def measure_lengths(ws: Workspace, representation: str, path: np.ndarray) -> dict[str, float]:
    """Induced Euclidean and kinetic-energy lengths of a path (N, dim) in its representation, on its local curves
    densified to <= 0.02 rad of joint motion per step (explicit: sum |du|_g(mid); implicit: the tangent
    component of each joint step at the projected midpoint under G_Q). The explicit sub-step midpoints are taken
    on the chart's branch without its singularity margin: the path was checked at discrete states only, and a
    point between two of them may lie inside the margin."""
    from workbench.geometry.metrics import Euclidean, KineticEnergy

    metrics = {"euclidean": Euclidean(), "kinetic": KineticEnergy(ws.robot)}
    out = dict.fromkeys(metrics, 0.0)
    for a, b in itertools.pairwise(path):
        if representation == "explicit":
            qa, qb = ws.explicit.phi(a), ws.explicit.phi(b)
        else:
            qa, qb = a, b
        m = max(1, int(np.ceil(np.max(np.abs(qb - qa)) / 0.02)))
        t = np.linspace(0.0, 1.0, m + 1)
        if representation == "explicit":
            pts = a + t[:, None] * (b - a)
            for p0, p1 in itertools.pairwise(pts):
                q, D = ws.explicit.phi_dphi(0.5 * (p0 + p1), margin=0.0)  # between checked states
                v = D @ (p1 - p0)
                for name, metric in metrics.items():
                    out[name] += float(np.sqrt(v @ metric.matrix(q) @ v))
        else:
            pts = [qa] + [ws.implicit.project_or_raise((1 - s) * a + s * b) for s in t[1:-1]] + [qb]
            for p0, p1 in itertools.pairwise(pts):
                mid = ws.implicit.project_or_raise(0.5 * (p0 + p1))
                B = ws.implicit.tangent_basis(mid)
                xi = B.T @ (p1 - p0)
                for name, metric in metrics.items():
                    out[name] += float(np.sqrt(xi @ (B.T @ metric.matrix(mid) @ B) @ xi))
    return out
