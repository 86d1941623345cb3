import itertools
import time

import numpy as np
import pytest

from workbench.collision import CollisionChecker
from workbench.jobs import Job
from workbench.motion import plan
from workbench.planning.grrt import GRRTStar, PlannerSettings, PlanningError, solve_with_restarts
from workbench.planning.request import PlanRequest
from workbench.planning.space import make_space
from workbench.planning.verify import verify_path
from workbench.scene import PROBLEMS

# Planning tests run on iteration caps; the time budgets are safety nets only, so that a busy machine changes how
# long a test takes, never its outcome.
SAFETY_BUDGET = 600.0
FIRST_SOLUTION_CAP = 10_000  # seed 3 finds every problem's first solution within 3,027 iterations (explicit B->M, T->B)


def _wait(condition, safety: float = 120.0) -> None:
    end = time.monotonic() + safety  # a safety net against a hung worker, not a performance bound
    while not condition():
        assert time.monotonic() < end, "the worker never got there"
        time.sleep(0.05)


def _planning(job: Job, iterations: int) -> bool:
    """Whether the job's worker has reported `iterations` (poll reads its progress messages); it must not end."""
    assert job.poll() is None, "the job ended before it was stopped"
    return job.progress.iterations >= iterations


@pytest.mark.parametrize("representation", ["explicit", "implicit"])
@pytest.mark.parametrize(("start", "goal"), PROBLEMS)
def test_every_problem_yields_an_independently_valid_path(ws, representation, start, goal):
    space = make_space(ws.geometry(representation, "euclidean"), ws.collision, seed=3)
    a, b = (space.point_of(ws.scene.compartments[c].q) for c in (start, goal))
    out = GRRTStar(space, PlannerSettings(budget=SAFETY_BUDGET, stop_at_first=True)).solve(
        a, b, np.random.default_rng(3), max_iterations=FIRST_SOLUTION_CAP)
    assert out.success, out.message
    assert out.iterations < FIRST_SOLUTION_CAP  # it stopped at its first solution, not at the cap
    check = verify_path(ws.manifold(representation), ws.collision, out.path)  # apart from the planner's own edge checks
    assert check.valid, check.failure
    assert check.max_constraint <= 1e-8 and check.max_gap <= 0.02
    np.testing.assert_allclose(out.configurations[0], ws.scene.compartments[start].q, atol=1e-12)
    np.testing.assert_allclose(out.configurations[-1], ws.scene.compartments[goal].q, atol=1e-12)


def test_verification_catches_a_colliding_path(ws):
    u = [ws.explicit.chart(ws.scene.compartments[c].q) for c in "BT"]
    check = verify_path(ws.explicit, ws.collision, np.stack(u))  # the chord collides (scene check)
    assert not check.valid and check.failure


def test_verification_checks_true_contact(ws):
    """The re-check holds every state to true contact, not to the checker's margins (the planners' buffer): the
    middle compartment's configuration passes under the scene's checker and under one whose margin (0.3 m) exceeds
    the book's distance to the shelf boards, which finds it colliding."""
    q = ws.scene.compartments["M"].q
    wide = CollisionChecker(ws.robot, margin=0.3, fast=False)
    assert ws.collision.collision_free(q) and not wide.collision_free(q)
    u = ws.explicit.chart(q)
    for checker in (ws.collision, wide):
        assert verify_path(ws.explicit, checker, np.stack([u, u])).valid


def test_fixed_seed_reproduces_the_path(ws):
    geo = ws.geometry("explicit", "kinetic")
    space = make_space(geo, ws.collision, seed=0)
    start, goal = (space.point_of(ws.scene.compartments[c].q) for c in "MT")
    runs = [GRRTStar(space, PlannerSettings(budget=SAFETY_BUDGET)).solve(start, goal, np.random.default_rng(5),
                                                               max_iterations=1500) for _ in range(2)]
    assert runs[0].success
    np.testing.assert_array_equal(runs[0].path, runs[1].path)
    assert runs[0].cost == runs[1].cost


def test_improve_for_ends_a_solved_run_but_not_an_unsolved_one(ws):
    space = make_space(ws.geometry("explicit", "euclidean"), ws.collision, seed=0)
    start, goal = (space.point_of(ws.scene.compartments[c].q) for c in "BT")
    run = GRRTStar(space, PlannerSettings(budget=SAFETY_BUDGET, improve_for=0.0)).solve(
        start, goal, np.random.default_rng(2), max_iterations=FIRST_SOLUTION_CAP)
    assert run.success  # the search for a first solution is not cut at improve_for ...
    assert run.history == [(run.first_solution_time, run.cost)]  # ... but the run ends right after it


def test_restarts_share_the_budget_and_keep_every_runs_best(ws):
    space = make_space(ws.geometry("explicit", "kinetic"), ws.collision, seed=0)
    start, goal = (space.point_of(ws.scene.compartments[c].q) for c in "MT")
    planner = GRRTStar(space, PlannerSettings(budget=SAFETY_BUDGET))
    seen: list[list[dict]] = [[], []]
    runs = [solve_with_restarts(planner, start, goal, np.random.default_rng(7), restarts=3,
                                progress=seen[i].append, max_iterations=3000) for i in range(2)]
    result = runs[0]
    assert result.success and len(result.candidates) == 3
    assert result.iterations <= 3000
    costs = [space.geometry.length(p) for p in result.candidates]
    assert result.cost == pytest.approx(min(costs), rel=1e-9)
    np.testing.assert_array_equal(result.path, result.candidates[int(np.argmin(costs))])
    for p in result.candidates:  # every candidate joins start to goal and is valid
        np.testing.assert_array_equal(p[0], start)
        np.testing.assert_array_equal(p[-1], goal)
        assert verify_path(ws.explicit, ws.collision, p).valid
    assert len({p.tobytes() for p in result.candidates}) == 3  # independent runs, distinct paths
    times, values = zip(*result.history, strict=True)
    assert list(times) == sorted(times) and list(values) == sorted(values, reverse=True)
    assert values[-1] == pytest.approx(result.cost)
    assert {d["run"] for d in seen[0]} <= {0, 1, 2}
    assert all(b["iterations"] >= a["iterations"] for a, b in itertools.pairwise(seen[0]))  # one running count
    np.testing.assert_array_equal(runs[0].path, runs[1].path)  # deterministic for a seed


@pytest.mark.parametrize("rep, runs", [("implicit", 2), ("explicit", 8)])
def test_short_budgets_give_the_implicit_planner_fewer_longer_runs(ws, rep, runs):
    """Eight restarts in a 2.5 s budget: the implicit space's runs get at least min_run_seconds (1 s) each, so two
    runs; the explicit space sets no minimum, so eight. The count follows from the budget alone (the iteration cap
    keeps the test short, and nothing asserted needs the runs to finish in time), and the progress reports and
    candidates say it."""
    space = make_space(ws.geometry(rep, "euclidean"), ws.collision, seed=0, chart=ws.explicit)
    start, goal = (space.point_of(ws.scene.compartments[c].q) for c in "MT")
    seen: list[dict] = []
    result = solve_with_restarts(GRRTStar(space, PlannerSettings(budget=2.5, progress_interval=0.0)), start, goal,
                                 np.random.default_rng(3), restarts=8, progress=seen.append, max_iterations=800)
    assert seen
    assert {d["runs"] for d in seen} == {runs}
    assert {d["run"] for d in seen} <= set(range(runs)) and 1 <= len(result.candidates) <= runs


def test_goal_in_collision_or_outside_the_chart_is_a_clear_error(ws):
    geo = ws.geometry("explicit", "euclidean")
    space = make_space(geo, ws.collision)
    planner = GRRTStar(space, PlannerSettings(budget=1))
    start = space.point_of(ws.scene.compartments["B"].q)
    q_bad = ws.scene.compartments["M"].q.copy()
    lowered = None
    for dz in np.linspace(0.0, -0.6, 61):  # push the leader's shoulder down until the book hits a board
        u = space.point_of(q_bad).copy()
        u[1] += dz
        q = ws.explicit.try_phi(u)
        if q is not None and not ws.collision.valid(q):
            lowered = u
            break
    assert lowered is not None
    with pytest.raises(PlanningError, match="goal configuration collides"):
        planner.solve(start, lowered, np.random.default_rng(0))
    outside = start.copy()
    outside[3] = 0.5
    with pytest.raises(PlanningError, match="outside the explicit chart"):
        planner.solve(start, outside, np.random.default_rng(0))


def test_pipeline_postprocesses_and_measures(ws):
    out = plan(PlanRequest("M", "T", "explicit", "euclidean", budget=SAFETY_BUDGET, seed=1, max_iterations=2000), ws)
    assert out.success and out.verification.endswith("states ok")  # success means the re-check passed
    assert out.cost <= out.raw_cost + 1e-9
    assert set(out.lengths) == {"euclidean", "kinetic"} and all(v > 0 for v in out.lengths.values())


def test_cancellation_stops_the_worker():
    # uncapped, the run would plan for the whole 600 s budget: ending at all means the cancel stopped it
    job = Job(PlanRequest("B", "T", "explicit", "euclidean", budget=SAFETY_BUDGET, seed=0)).start()

    _wait(lambda: _planning(job, 50))
    job.cancel()
    result = job.wait(timeout=120)
    assert result is not None and result.cancelled
    if result.ok:  # the plan returned what it had when it was told to stop, long before its budget
        assert result.motion.planning_time < SAFETY_BUDGET / 2


def test_killed_worker_is_a_failure_result():
    job = Job(PlanRequest("B", "T", "explicit", "euclidean", budget=SAFETY_BUDGET, seed=0)).start()
    _wait(lambda: _planning(job, 1))  # killed while planning, not while starting up
    job.kill()
    result = job.wait(timeout=30)
    assert result is not None and not result.ok and "died" in result.error


def test_bad_request_in_worker_is_an_error_result():
    result = Job(PlanRequest("B", "B", "explicit", "euclidean", budget=1)).start().wait(timeout=60)
    assert result is not None and not result.ok and "same compartment" in result.error


@pytest.mark.parametrize("representation", ["explicit", "implicit"])
def test_informed_points_fill_the_prolate_hyperspheroid_uniformly(ws, representation):
    """Every informed point satisfies |x - a|_A + |b - x|_A <= c, and the points are uniform in the hyperspheroid:
    the fraction inside the concentric copy scaled by s = 2^(-1/dim) about the centre is s^dim = 1/2 (binomial
    5-sigma band), and the mean is the centre."""
    space = make_space(ws.geometry(representation, "euclidean"), ws.collision, seed=0, bound_samples=30)
    rng = np.random.default_rng(5)
    a, b = rng.standard_normal(space.dim), rng.standard_normal(space.dim)
    lb = float(space.lower_bounds(a, b[None])[0])
    c = 1.5 * lb
    X = np.concatenate([space.informed_points(rng, a, b, c, 4000) for _ in range(10)])
    est = space.lower_bounds(a, X) + space.lower_bounds(b, X)
    assert est.max() <= c * (1 + 1e-12)
    assert est.max() >= 0.99 * c  # the points reach the boundary
    centre = 0.5 * (a + b)
    scale = 0.5 ** (1.0 / space.dim)
    grown = centre + (X - centre) / scale  # x is in the scaled copy iff this point is in the set
    inside = np.mean(space.lower_bounds(a, grown) + space.lower_bounds(b, grown) <= c)
    p = 0.5
    assert abs(inside - p) <= 5 * np.sqrt(p * (1 - p) / len(X)) + 1e-12
    spread = (X - centre) @ space.L
    assert np.all(np.abs(spread.mean(axis=0)) <= 5 * spread.std(axis=0) / np.sqrt(len(X)))


def test_informed_samples_are_admitted_points_and_follow_the_threshold(ws):
    """`sample_informed` hands out admitted points of the informed set; a smaller threshold keeps only the pending
    points inside the new set, and a larger one drops them all (they would be uniform in the smaller set only)."""
    space = make_space(ws.geometry("explicit", "euclidean"), ws.collision, seed=0, bound_samples=30)
    rng = np.random.default_rng(2)
    a, b = (space.point_of(ws.scene.compartments[name].q) for name in ("B", "T"))
    lb = float(space.lower_bounds(a, b[None])[0])
    for c in (3.0 * lb, 1.2 * lb):
        got = [space.sample_informed(rng, a, b, c) for _ in range(30)]
        got = np.array([x for x in got if x is not None])
        assert len(got) >= 10
        assert all(space.manifold.try_phi(x) is not None for x in got)
        assert np.max(space.lower_bounds(a, got) + space.lower_bounds(b, got)) <= c * (1 + 1e-12)
    assert space._informed_pending  # a batch is pending at 1.2 lb
    space.sample_informed(rng, a, b, 3.0 * lb)
    est = [float(space.lower_bounds(a, x[None])[0] + space.lower_bounds(b, x[None])[0])
           for x, _ in space._informed_pending]
    assert max(est) > 1.2 * lb  # a fresh batch of the larger set, not the smaller set's leftovers


@pytest.mark.parametrize("metric", ["euclidean", "kinetic"])
def test_chart_informed_points_are_chart_configurations_in_the_informed_set(ws, metric):
    """The implicit space's chart draws are configurations phi(u) on the grasp manifold, inside the informed set;
    the set's shadow on u they are drawn from contains every chart point of the set (checked against draws from the
    chart's whole box); the informed draws mix them with the hyperspheroid's, in the space's proportion."""
    from workbench.geometry.explicit import PARAMETER_JOINTS

    ex = ws.explicit
    space = make_space(ws.geometry("implicit", metric), ws.collision, seed=0, bound_samples=30, chart=ex)
    a, b = ws.scene.compartments["B"].q, ws.scene.compartments["M"].q
    # thresholds with ~60 chart points of the set in 8 rounds (the kinetic-energy bound is looser)
    c = {"euclidean": 1.6, "kinetic": 6.0}[metric] * float(space.lower_bounds(a, b[None])[0])
    rng = np.random.default_rng(4)
    Q = space.chart_informed_points(rng, a, b, c, 60)
    assert len(Q) == 60 and np.all(space.in_informed_set(a, b, c, Q))
    np.testing.assert_allclose(ex.phi_batch(Q[:, PARAMETER_JOINTS])[0], Q, rtol=0, atol=1e-12)
    centre, factor = space.chart_informed_shadow(a, b, c)
    assert np.abs(ws.implicit.constraint_batch(Q)[0]).max() <= 1e-8
    edge = np.linalg.norm(np.linalg.solve(factor, (Q[:, PARAMETER_JOINTS] - centre).T), axis=0)
    assert edge.max() <= 1.0 and edge.max() >= 0.5  # the shadow is not much larger than the set's chart points
    wide = 2.5 * c  # where the chart's whole box holds enough of the set's points to check the shadow with
    centre, factor = space.chart_informed_shadow(a, b, wide)
    Qall, ok = ex.phi_batch(rng.uniform(ex.lower, ex.upper, size=(200_000, 8)))
    inside = Qall[ok][space.in_informed_set(a, b, wide, Qall[ok])][:, PARAMETER_JOINTS]
    assert len(inside) >= 20
    assert np.linalg.norm(np.linalg.solve(factor, (inside - centre).T), axis=0).max() <= 1.0
    X = space.informed_points(rng, a, b, c, 64)
    on_manifold = np.abs(ws.implicit.constraint_batch(X)[0]).max(axis=1) <= 1e-8  # the chart's draws, not projected
    assert len(X) == 64 and on_manifold.sum() == round(space.chart_informed_fraction * 64)
    assert not on_manifold[:32].all() and on_manifold[:32].any()  # shuffled together


def test_the_steering_step_changes_to_improve_range_at_the_first_solution(ws, monkeypatch):
    space = make_space(ws.geometry("explicit", "euclidean"), ws.collision, seed=0)
    steps = []
    steer = space.steer
    monkeypatch.setattr(space, "steer", lambda x, y, eta: steps.append(eta) or steer(x, y, eta))
    settings = PlannerSettings(budget=SAFETY_BUDGET, range=1.1, improve_range=0.7, compiled_greedy_iterations=0,
                               compiled_improvement=False)  # the Python loop, whose steering the spy sees
    a, b = (space.point_of(ws.scene.compartments[name].q) for name in ("M", "T"))
    result = GRRTStar(space, settings).solve(a, b, np.random.default_rng(1), max_iterations=600)
    assert result.success and steps[0] == 1.1 and 0.7 in steps and set(steps) == {1.1, 0.7}
    assert 1.1 not in steps[steps.index(0.7):]  # the greedy step never comes back in the run
    assert GRRTStar(make_space(ws.geometry("implicit", "euclidean"), ws.collision)).settings.improve_range == 0.6


@pytest.mark.parametrize("representation, metric", [("explicit", "euclidean"), ("implicit", "kinetic")])
def test_metric_bounds_are_sampled_once_per_geometry_and_seed(ws, representation, metric, monkeypatch):
    """A space's metric bounds A (its lower bounds' matrix) are those sampled from its seed, bit for bit; a second
    space of the same geometry and seed takes them without sampling again, as a copy of its own; another seed
    samples anew."""
    geo = ws.geometry(representation, metric)
    first = make_space(geo, ws.collision, seed=11, chart=ws.explicit)
    sampled, _ = first._metric_bounds(np.random.default_rng(11), 300)
    np.testing.assert_array_equal(first.A, sampled)
    calls = []
    original = type(first)._metric_bounds
    monkeypatch.setattr(type(first), "_metric_bounds",
                        lambda self, rng, n: calls.append(n) or original(self, rng, n))
    second = make_space(geo, ws.collision, seed=11, chart=ws.explicit)
    assert calls == []
    np.testing.assert_array_equal(second.A, first.A)
    second.A[:] = 0.0
    np.testing.assert_array_equal(make_space(geo, ws.collision, seed=11, chart=ws.explicit).A, first.A)
    other = make_space(geo, ws.collision, seed=12, chart=ws.explicit)
    assert calls == [300] and not np.array_equal(other.A, first.A)
