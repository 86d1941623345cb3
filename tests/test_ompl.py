"""OMPL around the workbench (`workbench.planning.ompl_bridge`): the grasp constraint as OMPL sees it (Jacobian
layout against OMPL's own finite differences, projection through OMPL's own project()), the peers on both spaces
solving M->T.

OMPL seeds its generator once per process, so the planning runs go to a fresh spawned process each; they stop at
an iteration cap (evaluations of the termination condition), their time budgets are safety nets."""

from __future__ import annotations

import multiprocessing as mp

import numpy as np
import pytest
from ompl import base as ob

from workbench.planning.ompl_bridge import (
    GraspConstraint,
    GraspFunction,
    ProjectedProblem,
    run_peer,
)
from workbench.planning.verify import verify_path

SAFETY_BUDGET = 900.0


def test_constraint_jacobian_matches_ompls_finite_differences(ws, chart_points):
    """Our analytic Jacobian written through OMPL's column-major `out` equals OMPL's C++ central differences of the
    same function (a Constraint without a Jacobian falls back to them), entry by entry: a transposed or row-major
    layout would not."""
    ours, theirs = GraspConstraint(ws), GraspFunction(ws)
    for u in chart_points[:10]:
        q = ws.explicit.phi(u)
        x = q + 0.01 * np.random.default_rng(0).standard_normal(14)  # on and off the manifold
        for point in (q, x):
            J, F = np.zeros((6, 14), order="F"), np.zeros((6, 14), order="F")
            ours.jacobian(point, J)
            theirs.jacobian(point, F)
            np.testing.assert_allclose(J, ws.implicit.constraint_jacobian(point), atol=1e-15)
            np.testing.assert_allclose(J, F, atol=1e-6 * np.abs(J).max())
    assert ours.getTolerance() == ob.CONSTRAINT_PROJECTION_TOLERANCE == 1e-4  # OMPL's default, as in its demos


def test_ompl_project_converges_onto_the_grasp_manifold(ws):
    """OMPL's own Newton projection (Constraint::project with our function and Jacobian) from states 0.05 rad
    around each compartment: it converges, to OMPL's tolerance of h, in a few iterations."""
    c = GraspConstraint(ws)
    calls = {"n": 0}
    function = c.function

    class Counted(GraspConstraint):
        def function(self, x, out) -> None:
            calls["n"] += 1
            function(x, out)

    counted = Counted(ws)
    rng = np.random.default_rng(3)
    for name in "BMT":
        for _ in range(5):
            x = ws.scene.compartments[name].q + 0.05 * rng.standard_normal(14)
            calls["n"] = 0
            assert counted.project(x)
            assert np.linalg.norm(ws.implicit.constraint(x)) <= ob.CONSTRAINT_PROJECTION_TOLERANCE
            assert calls["n"] <= 6  # quadratic convergence: the Jacobian is the function's


def test_projected_samplers_output_is_measured(ws):
    """Where OMPL's projected sampler lands: uniform joint-box samples projected by OMPL, then clamped to the box
    (ProjectedStateSampler::sampleUniform). Every state it returns on the manifold satisfies h to tolerance; most of
    its samples are not on the manifold (the 14-D joint box is far from Q), which is why the projected peers are
    slow here, not a fault of the constraint."""
    prob = ProjectedProblem(ws, ws.scene.compartments["M"].q, ws.scene.compartments["T"].q)
    try:
        prob.setup.setup()
        sampler = prob.space.allocStateSampler()
        state = prob.space.allocState()
        h = []
        for _ in range(30):
            sampler.sampleUniform(state)
            h.append(np.linalg.norm(ws.implicit.constraint(np.array([state[i] for i in range(14)]))))
        h = np.array(h)
        on = h <= ob.CONSTRAINT_PROJECTION_TOLERANCE * (1 + 1e-9)
        assert 0 < on.sum() < len(h)
    finally:
        prob.close()


def _peer(args) -> tuple:
    """In a fresh process: run one peer on M->T; (success, iterations, valid after our verification)."""
    space, name, seed, cap = args
    from workbench.workspace import Workspace

    ws = Workspace.load()
    r = run_peer(ws, name, ws.scene.compartments["M"].q, ws.scene.compartments["T"].q, SAFETY_BUDGET, seed=seed,
                 space=space, max_iterations=cap)
    if not r.success:
        return False, r.iterations, None, r.path.shape
    rep = "implicit" if space == "projected" else "explicit"
    constraint = max(np.linalg.norm(ws.implicit.constraint(q)) for q in r.path) if rep == "implicit" else 0.0
    ends = r.path[[0, -1]] if rep == "implicit" else np.array([ws.explicit.phi(u) for u in r.path[[0, -1]]])
    at_ends = np.allclose(ends, np.stack([ws.scene.compartments[c].q for c in "MT"]), atol=1e-6)
    checked = verify_path(ws.manifold(rep), ws.collision, r.path).states > 0
    return True, r.iterations, (constraint, at_ends, checked), r.path.shape


def _in_fresh_process(args) -> tuple:
    with mp.get_context("spawn").Pool(1) as pool:
        return pool.apply(_peer, (args,))


@pytest.mark.parametrize(("space", "seed", "cap"), [("chart", 1, 20_000), ("projected", 1, 400)])
def test_rrtconnect_solves_m_to_t(space, seed, cap):
    ok, iterations, checks, shape = _in_fresh_process((space, "RRTConnect", seed, cap))
    assert ok, f"{space} RRTConnect: no M->T path in {iterations} iterations"
    assert iterations <= cap
    constraint, at_ends, _ = checks
    assert at_ends and shape[1] == (8 if space == "chart" else 14)
    assert constraint <= 1e-3  # projected: every state of the path is OMPL-projected (|h| within tolerance-ish)

GRRT_WRAPPER_SCRIPT = r'''
import json
import numpy as np
from ompl import base as ob
from workbench.planning.grrt import PlannerSettings
from workbench.planning.ompl_bridge import GRRTStarPlanner, ProjectedProblem
from workbench.workspace import Workspace

ws = Workspace.load()
qa, qb = ws.scene.compartments["M"].q, ws.scene.compartments["T"].q
prob = ProjectedProblem(ws, qa, qb)
planner = GRRTStarPlanner(prob.si, ws, seed=0, settings=PlannerSettings(stop_at_first=True), max_iterations=5000)
prob.setup.setPlanner(planner)
solved = []
for _ in range(2):  # a second solve on the same planner hands out the same start and goal again
    status = prob.setup.solve(ob.PlannerTerminationCondition(lambda: False))
    path = prob.setup.getSolutionPath()
    X = np.array([[s[i] for i in range(14)] for s in path.getStates()])
    solved.append({"exact": bool(prob.setup.haveExactSolutionPath()), "status": str(status),
                   "start": bool(np.allclose(X[0], qa, atol=1e-9)), "goal": bool(np.allclose(X[-1], qb, atol=1e-9)),
                   "same_as_planner": bool(np.allclose(X, planner.result.path, atol=1e-12)),
                   "residual": float(max(np.linalg.norm(ws.implicit.constraint(q)) for q in X))})
    prob.setup.clear()
print(json.dumps(solved))
'''


def test_grrt_planner_wrapper_solves_and_exits_cleanly(tmp_path):
    """Our G-RRT* as an ob.Planner through SimpleSetup on M->T, twice, in a subprocess: it solves from the
    ProblemDefinition's start to its goal, and the interpreter exits with status 0 (no double free of the start
    state at teardown: ProblemDefinition.getStartState's binding hands its State* to Python to own)."""
    import json
    import os
    import subprocess
    import sys

    script = tmp_path / "wrapper.py"
    script.write_text(GRRT_WRAPPER_SCRIPT)
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=1800)
    assert done.returncode == 0, f"exit status {done.returncode}: {done.stderr[-2000:]}"
    solved = json.loads(done.stdout.strip().splitlines()[-1])
    assert len(solved) == 2
    for s in solved:
        assert s["exact"] and s["start"] and s["goal"] and s["same_as_planner"], s
        assert s["residual"] < 1e-6
