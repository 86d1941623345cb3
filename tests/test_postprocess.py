import numpy as np
import pytest

from workbench.clearance import ClearanceModel
from workbench.motion import plan
from workbench.planning import path_objective
from workbench.planning.path_objective import PathObjective, Whitening
from workbench.planning.postprocess import densify, path_length, smooth_lbfgs
from workbench.planning.request import PlanRequest
from workbench.planning.space import make_space
from workbench.planning.verify import verify_path


@pytest.fixture(scope="module")
def raw_paths(ws):
    """Raw planner paths (no post-processing) of M -> T in both representations."""
    out = {}
    for rep in ("explicit", "implicit"):
        o = plan(PlanRequest("M", "T", rep, "euclidean", budget=600, seed=5, postprocess=False,
                             max_iterations=3000), ws)
        assert o.success
        out[rep] = o.path
    return out


def _objective(ws, raw_paths, rep, metric, points=32):
    space = make_space(ws.geometry(rep, metric), ws.collision, seed=0)
    path = space.geometry.reparameterize(densify(space, raw_paths[rep], 0.1), points)
    clearance = ClearanceModel(ws.collision, check_distance=PathObjective.check_distance(space.checker))
    return space, PathObjective(space, path, clearance)


@pytest.mark.parametrize("rep, metric", [
    ("explicit", "euclidean"), ("explicit", "kinetic"), ("explicit", "flat"), ("implicit", "euclidean"),
    ("implicit", "kinetic"),
])
def test_path_objective_gradient_matches_finite_differences(ws, raw_paths, rep, metric):
    _, obj = _objective(ws, raw_paths, rep, metric)
    rng = np.random.default_rng(0)
    z = 1e-4 * rng.standard_normal(obj.shape)
    f, g = obj.value_and_gradient(z)
    assert np.isfinite(f) and g.shape == obj.shape
    for _ in range(3):
        d = rng.standard_normal(obj.shape)
        eps = 1e-6
        fd = (obj.value_and_gradient(z + eps * d)[0] - obj.value_and_gradient(z - eps * d)[0]) / (2 * eps)
        assert fd == pytest.approx(float(np.sum(g * d)), rel=1e-5, abs=1e-8)


@pytest.mark.parametrize("rep, metric", [("explicit", "flat"), ("explicit", "kinetic"), ("implicit", "euclidean")])
def test_path_objective_is_normalized_energy_at_the_anchor(ws, raw_paths, monkeypatch, rep, metric):
    _, obj = _objective(ws, raw_paths, rep, metric)
    z = np.zeros(obj.shape)
    f_all, _ = obj.value_and_gradient(z)
    monkeypatch.setattr(obj, "_clearance_penalty", lambda q: (0.0, np.zeros(14)))
    f, _ = obj.value_and_gradient(z)
    Q = np.array([obj.space.configuration(x) for x in obj.anchor[1:-1]])
    buffer = path_objective.JOINT_BUFFER  # the module's rule: PENALTY * (deficit / JOINT_BUFFER)^2 per joint
    deficit = np.maximum(obj.lo + buffer - Q, 0.0) + np.maximum(Q - obj.hi + buffer, 0.0)
    joints = path_objective.PENALTY * float(np.sum((deficit / buffer) ** 2))
    assert f == pytest.approx(1.0 + joints, abs=1e-12)  # the energy is normalized to exactly 1 at the anchor
    assert f_all >= f  # clearance penalties are >= 0


def test_whitening_is_linear_with_the_adjoint_gradient():
    rng = np.random.default_rng(1)
    A = rng.standard_normal((80, 80))
    white = Whitening(A @ A.T + 80 * np.eye(80))
    w, dw, G = rng.standard_normal(80), rng.standard_normal(80), rng.standard_normal((10, 8))
    np.testing.assert_allclose(white.offsets(2 * w + dw), 2 * white.offsets(w) + white.offsets(dw), atol=1e-12)
    assert float(white.gradient(G) @ dw) == pytest.approx(float(np.sum(G * white.offsets(dw))), rel=1e-10)


@pytest.mark.parametrize("rep, metric", [("explicit", "kinetic"), ("implicit", "kinetic"), ("explicit", "flat")])
def test_whitened_gauss_newton_model_is_the_identity(ws, raw_paths, rep, metric):
    """z^T H z = |w|^2 for z = offsets(w)."""
    _, obj = _objective(ws, raw_paths, rep, metric)
    H = obj.gauss_newton_hessian()
    white = Whitening(H)
    w = np.random.default_rng(3).standard_normal(obj.size)
    z = white.offsets(w).ravel()
    assert float(z @ H @ z) == pytest.approx(float(w @ w), rel=1e-8)


def test_gauss_newton_hessian_is_exact_for_the_flat_energy(ws, raw_paths, monkeypatch):
    """Without penalties the flat energy is quadratic in z, so its second differences are z^T H z exactly."""
    monkeypatch.setattr(path_objective, "PENALTY", 0.0)
    _, obj = _objective(ws, raw_paths, "explicit", "flat")
    H = obj.gauss_newton_hessian()
    rng = np.random.default_rng(4)
    for _ in range(3):
        d = 1e-3 * rng.standard_normal(obj.shape)
        f = [obj.value_and_gradient(t * d)[0] for t in (-1.0, 0.0, 1.0)]
        assert f[0] - 2 * f[1] + f[2] == pytest.approx(float(d.ravel() @ H @ d.ravel()), rel=1e-6)


@pytest.mark.parametrize("rep", ["explicit", "implicit"])
def test_lbfgs_smoothing_keeps_validity_and_shortens(ws, raw_paths, rep):
    space = make_space(ws.geometry(rep, "euclidean"), ws.collision, seed=0)
    seed = densify(space, raw_paths[rep], 0.1)
    out = smooth_lbfgs(space, seed)
    assert verify_path(ws.manifold(rep), ws.collision, out).valid
    assert path_length(space, out) <= 0.9 * path_length(space, seed)


def test_an_invalid_round_keeps_its_first_valid_blend_with_the_anchor(ws, raw_paths):
    """A round's best offsets z whose path cuts into collision between its sample points give way to the path of
    t * z for the first t in BLENDS whose every edge is valid; the offsets are grown along a random direction until
    the path fails, so the blend must step back, and the result is re-checked independently."""
    from workbench.planning import postprocess

    space, obj = _objective(ws, raw_paths, "explicit", "euclidean")
    assert verify_path(ws.explicit, ws.collision, obj.anchor).valid

    def valid(path):
        return path is not None and postprocess._path_valid(space, path)

    d = np.random.default_rng(7).standard_normal(obj.shape)
    scale = 1e-3
    while valid(obj.path(2.0 * scale * d)):
        scale *= 2.0
        assert scale < 10.0
    z = 2.0 * scale * d  # its path fails, the path of z / 2 does not
    got = postprocess._valid_blend(space, obj, z)
    assert got is not None and verify_path(ws.explicit, ws.collision, got).valid
    tried = [t for t in postprocess.BLENDS if not valid(obj.path(t * z))]
    first = postprocess.BLENDS[len(tried)]
    assert tried == list(postprocess.BLENDS[:len(tried)]) and tried[0] == 1.0
    np.testing.assert_array_equal(got, obj.path(first * z))


def _spy_on_selection(monkeypatch, postprocess) -> tuple[list, list]:
    """Spies on select_route's shortcut and L-BFGS calls: (shortcuts [(path, output, attempts)], rounds [(path,
    keywords, output, output's length)]), filled as the calls happen; every round must get the same clearance model
    (its keyword `clearance`, left out of the keywords recorded)."""
    shortcuts: list[tuple[np.ndarray, np.ndarray, int]] = []
    rounds: list[tuple[np.ndarray, dict, np.ndarray, float]] = []
    real_shortcut, real_lbfgs = postprocess.shortcut, postprocess.smooth_lbfgs

    def spy_shortcut(space_, path, rng, attempts=100, **kw):
        out = real_shortcut(space_, path, rng, attempts=attempts, **kw)
        shortcuts.append((np.asarray(path), out, attempts))
        return out

    clearances: list = []

    def spy_lbfgs(space_, path, clearance=None, **kw):
        assert isinstance(clearance, ClearanceModel) and clearance is (clearances or [clearance])[0]
        clearances.append(clearance)
        out = real_lbfgs(space_, path, clearance=clearance, **kw)
        rounds.append((np.asarray(path), kw, out, path_length(space_, out)))
        return out

    monkeypatch.setattr(postprocess, "shortcut", spy_shortcut)
    monkeypatch.setattr(postprocess, "smooth_lbfgs", spy_lbfgs)
    return shortcuts, rounds


def _vertex_shortcuts(shortcuts: list, candidates: list) -> list:
    """The first len(candidates) shortcut calls, checked to be the vertex shortcut (100 attempts) of each candidate
    in order."""
    coarse = shortcuts[: len(candidates)]
    for (given, _, attempts), candidate in zip(coarse, candidates, strict=True):
        assert attempts == 100
        np.testing.assert_array_equal(given, candidate)
    return coarse


def test_route_selection_finishes_only_the_candidates_shortest_after_the_vertex_shortcut(ws, raw_paths, monkeypatch):
    """Under the Euclidean metric (SHORT_RANKING), with more candidates than its finalists: every candidate gets the
    vertex shortcut, and only the finalists whose vertex-shortcut paths are shortest get the fine shortcut and the
    L-BFGS round; the spy records each shortcut call, so the finalists are checked against the rule, not against a
    stored answer."""
    from workbench.planning import postprocess

    space = make_space(ws.geometry("explicit", "euclidean"), ws.collision, seed=0)
    assert postprocess.route_ranking(space) is postprocess.SHORT_RANKING
    others = [plan(PlanRequest("M", "T", "explicit", "euclidean", budget=600, seed=seed, postprocess=False,
                               max_iterations=3000, restarts=1), ws).path for seed in (11, 12, 13)]
    candidates = [raw_paths["explicit"], postprocess.densify(space, raw_paths["explicit"], 0.05), *others]
    assert len(candidates) > postprocess.SHORT_RANKING.finalists
    shortcuts, rounds = _spy_on_selection(monkeypatch, postprocess)
    chosen = postprocess.select_route(space, candidates, np.random.default_rng(0))
    coarse, fine = _vertex_shortcuts(shortcuts, candidates), shortcuts[len(candidates):]
    order = np.argsort([path_length(space, out) for _, out, _ in coarse], kind="stable")
    assert len(fine) == len(rounds) == postprocess.SHORT_RANKING.finalists
    for (given, _, attempts), k in zip(fine, order[: postprocess.SHORT_RANKING.finalists], strict=True):
        assert attempts == 300
        np.testing.assert_array_equal(given, postprocess.densify(space, coarse[k][1], postprocess.SUBSTEP))
    for (given, kw, _, _), (_, fine_out, _) in zip(rounds, fine, strict=True):  # each round on its fine shortcut
        assert kw == postprocess.SHORT_RANKING.lbfgs
        np.testing.assert_array_equal(given, postprocess.densify(space, fine_out, postprocess.SUBSTEP))
    winner = min(rounds, key=lambda r: r[3])[2]  # the shortest after its round, densified
    np.testing.assert_array_equal(chosen, postprocess.densify(space, winner, postprocess.SUBSTEP))
    np.testing.assert_array_equal(chosen[0], candidates[0][0])
    np.testing.assert_array_equal(chosen[-1], candidates[0][-1])
    assert verify_path(ws.explicit, ws.collision, chosen).valid


def test_route_ranking_by_metric(ws):
    """The kinetic-energy metric's routes are ranked after converged rounds, the Euclidean and flat metrics' after
    the short round on finalists."""
    from workbench.planning import postprocess

    for representation, metric, ranking in (("explicit", "kinetic", postprocess.CONVERGED_RANKING),
                                            ("implicit", "kinetic", postprocess.CONVERGED_RANKING),
                                            ("explicit", "euclidean", postprocess.SHORT_RANKING),
                                            ("implicit", "euclidean", postprocess.SHORT_RANKING),
                                            ("explicit", "flat", postprocess.SHORT_RANKING)):
        space = make_space(ws.geometry(representation, metric), ws.collision, seed=0)
        assert postprocess.route_ranking(space) is ranking


def test_converged_route_ranking_smooths_every_candidate_then_fine_shortcuts_the_winner(ws, raw_paths, monkeypatch):
    """CONVERGED_RANKING: every candidate gets the vertex shortcut and then the ranking's L-BFGS rounds on its
    vertex-shortcut path; the candidate whose rounds end shortest alone gets the fine shortcut, whose densified path
    is returned. The spies record each call, so the choice is checked against the rule, not a stored answer. (The
    ranking is set on a Euclidean space, whose candidates plan fast.)"""
    from workbench.planning import postprocess

    space = make_space(ws.geometry("explicit", "euclidean"), ws.collision, seed=0)
    monkeypatch.setattr(postprocess, "route_ranking", lambda space_: postprocess.CONVERGED_RANKING)
    others = [plan(PlanRequest("M", "T", "explicit", "euclidean", budget=600, seed=seed, postprocess=False,
                               max_iterations=3000, restarts=1), ws).path for seed in (11, 12)]
    candidates = [raw_paths["explicit"], postprocess.densify(space, raw_paths["explicit"], 0.05), *others]
    shortcuts, rounds = _spy_on_selection(monkeypatch, postprocess)
    chosen = postprocess.select_route(space, candidates, np.random.default_rng(0))
    coarse, fine = _vertex_shortcuts(shortcuts, candidates), shortcuts[len(candidates):]
    assert len(rounds) == len(candidates)  # every candidate's rounds, on its vertex-shortcut path
    for given, kw, _, _ in rounds:
        assert kw == postprocess.CONVERGED_RANKING.lbfgs
        assert any(np.array_equal(given, out) for _, out, _ in coarse)
    winner = min(rounds, key=lambda r: r[3])[2]
    assert len(fine) == 1 and fine[0][2] == 300  # the fine shortcut, of the winner alone
    np.testing.assert_array_equal(fine[0][0], postprocess.densify(space, winner, postprocess.SUBSTEP))
    np.testing.assert_array_equal(chosen, postprocess.densify(space, fine[0][1], postprocess.SUBSTEP))
    assert verify_path(ws.explicit, ws.collision, chosen).valid
    np.testing.assert_array_equal(chosen[0], candidates[0][0])
    np.testing.assert_array_equal(chosen[-1], candidates[0][-1])
