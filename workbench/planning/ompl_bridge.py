"""OMPL around our planner: G-RRT* as an `ompl.base.Planner`, and OMPL's planners as peers on two spaces.

*Projected peers* (`ompl-projected-<Planner>`) plan on OMPL's ProjectedStateSpace over the 14 joints with the grasp
constraint h(q) = 0 (our Python function and analytic Jacobian, written into OMPL's column-major `out` views), set
up as OMPL's constrained planning demos set it up (demos/constraint/ConstrainedPlanningCommon.py): OMPL's default
projection tolerance (CONSTRAINT_PROJECTION_TOLERANCE = 1e-4) and iteration cap, the space's default delta
(CONSTRAINED_STATE_SPACE_DELTA = 0.05) and lambda (CONSTRAINED_STATE_SPACE_LAMBDA = 2), the planner's default range,
ConstrainedSpaceInformation, and the state validity (collision and joint limits) checked by the space's own motion
validator at every geodesic step. *Chart peers* (`ompl-chart-<Planner>`) plan on RealVectorStateSpace(8) over the
explicit chart's parameters u (the chart's domain box as bounds) with the explicit planning space's own validity
(in the chart, collision-free) and edge check (a state wherever some joint has moved 0.02 rad), as a user of the
chart would run them. Both under OMPL's C++ path-length objective of their space.

OMPL's `solve` holds the GIL, so run these in worker processes when a caller must stay responsive. Notes:
../shared/notes/ompl-python.md (return types must be exact `bool`/`ob.Cost`).
"""

from __future__ import annotations

import gc
import math
import time
from dataclasses import dataclass

import numpy as np
from ompl import base as ob
from ompl import geometric as og

from workbench.planning.grrt import GRRTStar, PlannerSettings
from workbench.planning.space import make_space
from workbench.workspace import Workspace

PEERS = ("RRTConnect", "RRTstar", "InformedRRTstar", "BITstar")
SPACES = ("projected", "chart")


class GraspConstraint(ob.Constraint):
    """h(q) = 0 of the implicit manifold as an OMPL constraint (ambient 14, co-dimension 6), with OMPL's default
    projection tolerance. `out` is a column-major view OMPL owns: written in place, never rebound."""

    def __init__(self, ws: Workspace, tolerance: float = ob.CONSTRAINT_PROJECTION_TOLERANCE) -> None:
        super().__init__(14, 6, tolerance)
        self.manifold = ws.implicit

    def function(self, x, out) -> None:
        out[:] = self.manifold.constraint(np.asarray(x))

    def jacobian(self, x, out) -> None:
        out[:, :] = self.manifold.constraint_jacobian(np.asarray(x))


class GraspFunction(ob.Constraint):
    """The same h without a Jacobian: OMPL's own Constraint::jacobian (central finite differences in C++) stands in,
    which is what the tests compare GraspConstraint's Jacobian against."""

    def __init__(self, ws: Workspace, tolerance: float = ob.CONSTRAINT_PROJECTION_TOLERANCE) -> None:
        super().__init__(14, 6, tolerance)
        self.manifold = ws.implicit

    def function(self, x, out) -> None:
        out[:] = self.manifold.constraint(np.asarray(x))


@dataclass
class PeerResult:
    """A peer's answer: path (N, dim) in its space's coordinates (q (N, 14) projected, u (N, 8) chart), densified
    along OMPL's own edges; time to first solution (s); solve time (s)."""

    name: str
    success: bool
    path: np.ndarray
    first_solution_time: float
    elapsed: float
    space: str = "projected"
    iterations: int = 0  # evaluations of the termination condition (about one per planner iteration)


def _state_values(state, n: int = 14) -> np.ndarray:
    return np.array([state[i] for i in range(n)])


def _bounds(lo: np.ndarray, hi: np.ndarray) -> ob.RealVectorBounds:
    bounds = ob.RealVectorBounds(len(lo))
    for i in range(len(lo)):
        bounds.setLow(i, float(lo[i]))
        bounds.setHigh(i, float(hi[i]))
    return bounds


class _Problem:
    """One OMPL problem: `setup` (SimpleSetup), `si`, `objective`; `dim` coordinates per state."""

    dim = 14

    def _finish(self, x_start: np.ndarray, x_goal: np.ndarray) -> None:
        start, goal = self.space.allocState(), self.space.allocState()
        for state, x in ((start, x_start), (goal, x_goal)):
            values = np.asarray(x, dtype=float).tolist()
            if hasattr(state, "copy"):  # a constrained state (a wrapper around the ambient one)
                state.copy(values)
            else:
                for i, v in enumerate(values):
                    state[i] = v
        self.setup.setStartAndGoalStates(start, goal)
        self.objective = ob.PathLengthOptimizationObjective(self.si)
        self.setup.setOptimizationObjective(self.objective)

    def close(self) -> None:
        """Drop the OMPL objects (they hold Python callbacks) before interpreter shutdown."""
        for name in ("setup", "si", "space", "ambient", "objective", "motion_validator", "constraint"):
            if hasattr(self, name):
                delattr(self, name)
        gc.collect()


class ProjectedProblem(_Problem):
    """OMPL's ProjectedStateSpace set up for one problem (start and goal configurations (14,)), as OMPL's constrained
    demos do (module docstring); `delta` and `lambda_` None keep OMPL's defaults. `validity(q)` (default: the
    scene's collision and limit check) lets a caller change the obstacles (the shelf-free sanity check)."""

    dim = 14

    def __init__(self, ws: Workspace, q_start: np.ndarray, q_goal: np.ndarray, delta: float | None = None,
                 lambda_: float | None = None, validity=None) -> None:
        lim = ws.robot.limits
        self.ambient = rvss = ob.RealVectorStateSpace(14)
        rvss.setBounds(_bounds(lim.q_lo, lim.q_hi))
        self.constraint = GraspConstraint(ws)
        self.space = ob.ProjectedStateSpace(rvss, self.constraint)
        if delta is not None:
            self.space.setDelta(delta)
        if lambda_ is not None:
            self.space.setLambda(lambda_)
        self.si = ob.ConstrainedSpaceInformation(self.space)
        self.setup = og.SimpleSetup(self.si)
        check = validity or ws.collision.valid
        self._validity = lambda s: bool(check(_state_values(s)))
        self.setup.setStateValidityChecker(self._validity)
        self._finish(q_start, q_goal)


class _EdgeValidator(ob.MotionValidator):
    """A whole edge of the chart space, checked by the explicit planning space (its resolution and validity)."""

    def __init__(self, si, space) -> None:
        super().__init__(si)
        self.space = space

    def checkMotion(self, a, b) -> bool:  # noqa: N802 - the name of OMPL's virtual
        return bool(self.space.edge_valid(_state_values(a, 8), _state_values(b, 8)))


class ChartProblem(_Problem):
    """RealVectorStateSpace(8) over the explicit chart's u for one problem (start and goal chart points (8,)): the
    chart's domain box as bounds, the explicit planning space's point validity and edge check."""

    dim = 8

    def __init__(self, ws: Workspace, u_start: np.ndarray, u_goal: np.ndarray, seed: int = 0) -> None:
        chart = ws.explicit
        self.planning_space = make_space(ws.geometry("explicit", "flat"), ws.collision, seed=seed)
        self.space = ob.RealVectorStateSpace(8)
        self.space.setBounds(_bounds(chart.lower, chart.upper))
        self.si = ob.SpaceInformation(self.space)
        self.setup = og.SimpleSetup(self.si)
        point_valid = self.planning_space.point_valid
        self._validity = lambda s: bool(point_valid(_state_values(s, 8)))
        self.setup.setStateValidityChecker(self._validity)
        self.motion_validator = _EdgeValidator(self.si, self.planning_space)
        self.si.setMotionValidator(self.motion_validator)
        self._finish(u_start, u_goal)


def peer_name(space: str, planner: str) -> str:
    """The benchmark's key of a peer: `ompl-projected-RRTConnect`, `ompl-chart-BITstar`, ..."""
    return f"ompl-{space}-{planner}"


def run_peer(ws: Workspace, name: str, q_start: np.ndarray, q_goal: np.ndarray, budget: float,
             seed: int = 0, space: str = "projected", planner_range: float | None = None,
             max_iterations: int | None = None) -> PeerResult:
    """Run OMPL planner `name` on `space` ('projected' or 'chart') from configuration q_start to q_goal (14,) for
    `budget` seconds (RRTConnect stops at its first solution); `planner_range` None keeps the planner's default.
    `max_iterations` also stops it after that many evaluations of its termination condition (OMPL's planners
    evaluate it once per iteration of their main loop), for runs that do not depend on the machine's speed; OMPL
    seeds its generator once per process (`seed` takes effect only in a process that has not sampled yet)."""
    from ompl import util as ou

    if space not in SPACES:
        raise ValueError(f"space must be one of {SPACES}, got {space!r}")
    ou.RNG.setSeed(int(seed) + 1)
    ou.setLogLevel(ou.LOG_WARN)
    if space == "projected":
        prob: _Problem = ProjectedProblem(ws, q_start, q_goal)
    else:
        prob = ChartProblem(ws, ws.explicit.chart(q_start), ws.explicit.chart(q_goal), seed=seed)
    try:
        planner = getattr(og, name)(prob.si)
        if planner_range is not None and hasattr(planner, "setRange"):
            planner.setRange(planner_range)
        prob.setup.setPlanner(planner)
        prob.setup.setup()
        t0 = time.perf_counter()
        first = [math.nan]
        evaluations = [0]

        def stop() -> bool:
            now = time.perf_counter() - t0
            evaluations[0] += 1
            if math.isnan(first[0]) and hasattr(planner, "bestCost") and math.isfinite(planner.bestCost().value()):
                first[0] = now
            return now >= budget or (max_iterations is not None and evaluations[0] > max_iterations)

        status = prob.setup.solve(ob.PlannerTerminationCondition(stop))
        elapsed = time.perf_counter() - t0
        solved = bool(status) and prob.setup.haveExactSolutionPath()
        if not solved:
            return PeerResult(name, False, np.empty((0, prob.dim)), math.nan, elapsed, space, evaluations[0])
        if math.isnan(first[0]):
            first[0] = elapsed  # RRTConnect: its first solution ends the solve
        path = prob.setup.getSolutionPath()
        path.interpolate()  # states along OMPL's own edges (projected: <= delta apart)
        X = np.array([_state_values(s, prob.dim) for s in path.getStates()])
        return PeerResult(name, True, X, first[0], elapsed, space, evaluations[0])
    finally:
        prob.close()


def without_shelf(ws: Workspace) -> Workspace:
    """The same scene with every shelf box removed (robots, book, grasp and compartment configurations kept): the
    peers' sanity check, built in memory (no scene file)."""
    import dataclasses

    return Workspace(dataclasses.replace(ws.scene, shelf=()))


def sampler_evidence(ws: Workspace, space: str = "projected", samples: int = 200, seed: int = 0) -> dict:
    """What a peer's own sampler gives on `space`, measured on `samples` draws of OMPL's samplers (seeded with
    `seed`; OMPL seeds once per process, so call this in a fresh one).

    projected: uniform samples of the ambient joint box (the RealVectorStateSampler that OMPL's
    ProjectedStateSampler draws from), each projected by OMPL's own Constraint::project (Newton with our h and
    Jacobian): `converged` (project() returned true and |h| <= OMPL's tolerance), `converged_in_bounds` (and the
    result inside the joint limits, which ProjectedStateSampler::sampleUniform enforces by clamping afterwards),
    `converged_valid` (and collision-free); then the ProjectedStateSampler's own output: `sampler_on_manifold`
    (|h| <= tolerance) and `sampler_valid` (on the manifold and collision-free). chart: uniform samples of the
    chart's box (RealVectorStateSampler over u): `in_chart` (phi(u) exists on the chart's branch) and `valid`
    (the chart space's point validity). Fractions of `samples`."""
    from ompl import util as ou

    if space not in SPACES:
        raise ValueError(f"space must be one of {SPACES}, got {space!r}")
    ou.RNG.setSeed(int(seed) + 1)
    ou.setLogLevel(ou.LOG_WARN)
    qa, qb = ws.scene.compartments["M"].q, ws.scene.compartments["T"].q
    out: dict = {"space": space, "samples": int(samples), "seed": int(seed)}
    if space == "projected":
        prob: _Problem = ProjectedProblem(ws, qa, qb)
        try:
            prob.setup.setup()
            tol = prob.constraint.getTolerance()
            lim = ws.robot.limits
            ambient_sampler = prob.ambient.allocDefaultStateSampler()
            a = prob.ambient.allocState()
            counts = dict.fromkeys(("converged", "converged_in_bounds", "converged_valid"), 0)
            for _ in range(samples):
                ambient_sampler.sampleUniform(a)
                x = _state_values(a)
                ok = bool(prob.constraint.project(x)) and bool(np.linalg.norm(ws.implicit.constraint(x)) <= tol)
                inside = ok and bool(np.all(x >= lim.q_lo) and np.all(x <= lim.q_hi))
                counts["converged"] += ok
                counts["converged_in_bounds"] += inside
                counts["converged_valid"] += inside and bool(ws.collision.valid(x))
            sampler, state = prob.space.allocStateSampler(), prob.space.allocState()
            on = valid = 0
            for _ in range(samples):
                sampler.sampleUniform(state)
                q = _state_values(state)
                hit = bool(np.linalg.norm(ws.implicit.constraint(q)) <= tol * (1 + 1e-9))
                on += bool(hit)
                valid += bool(hit and ws.collision.valid(q))
            out.update({k: v / samples for k, v in counts.items()}, sampler_on_manifold=on / samples,
                       sampler_valid=valid / samples, tolerance=float(tol))
        finally:
            prob.close()
    else:
        prob = ChartProblem(ws, ws.explicit.chart(qa), ws.explicit.chart(qb), seed=seed)
        try:
            prob.setup.setup()
            sampler, state = prob.space.allocDefaultStateSampler(), prob.space.allocState()
            in_chart = valid = 0
            for _ in range(samples):
                sampler.sampleUniform(state)
                u = _state_values(state, 8)
                in_chart += prob.planning_space.configuration(u) is not None
                valid += bool(prob.planning_space.point_valid(u))
            out.update(in_chart=in_chart / samples, valid=valid / samples)
        finally:
            prob.close()
    return out


class GRRTStarPlanner(ob.Planner):
    """Our G-RRT* behind OMPL's Planner interface, so it runs through SimpleSetup and OMPL's benchmark tooling.
    The OMPL space must be a 14-D state space of joint configurations on Q (e.g. ProjectedProblem.si).
    `max_iterations` caps each solve (None: only OMPL's termination condition stops it).

    Start and goal come from the planner's PlannerInputStates (`nextStart`, `nextGoal`), as OMPL's C++ planners
    take them, never from `ProblemDefinition.getStartState`: the 2.0.1 binding returns that `State*` without a
    return-value policy, so nanobind's default (take_ownership for a pointer) makes the Python wrapper delete the
    ProblemDefinition's own start state when the wrapper dies; the ProblemDefinition then reads freed memory and
    frees it a second time when it is destroyed (the double free at interpreter teardown). `nextStart`/`nextGoal`
    are bound with reference_internal; the path's states come from `si.allocState()`, a shared_ptr whose deleter
    is the space's freeState."""

    def __init__(self, si, ws: Workspace, metric: str = "euclidean", seed: int = 0,
                 settings: PlannerSettings | None = None, max_iterations: int | None = None) -> None:
        super().__init__(si, "GRRTstar")
        self.ws = ws
        self.space = make_space(ws.geometry("implicit", metric), ws.collision, seed=seed)
        self.settings = settings or PlannerSettings()
        self.seed = seed
        self.max_iterations = max_iterations
        self.result = None

    def solve(self, ptc):
        inputs = self.getPlannerInputStates()
        inputs.restart()  # every solve starts afresh: hand out the start and goal again
        start_state = inputs.nextStart()
        if start_state is None:
            return ob.PlannerStatus(ob.PlannerStatus.INVALID_START)
        start = _state_values(start_state)  # copied out: no Python reference to OMPL's state is kept
        goal_state = inputs.nextGoal(ptc)
        if goal_state is None:
            return ob.PlannerStatus(ob.PlannerStatus.INVALID_GOAL)
        goal = _state_values(goal_state)
        settings = PlannerSettings(**{**self.settings.__dict__, "budget": math.inf})
        self.result = GRRTStar(self.space, settings).solve(start, goal, np.random.default_rng(self.seed),
                                                          cancel=lambda: bool(ptc()),
                                                          max_iterations=self.max_iterations)
        if not self.result.success:
            return ob.PlannerStatus(ob.PlannerStatus.TIMEOUT)
        si = self.getSpaceInformation()
        path = og.PathGeometric(si)
        state = si.allocState()  # one scratch state: append copies it
        for q in self.result.path:
            state.copy(q.tolist())
            path.append(state)
        self.getProblemDefinition().addSolutionPath(path)
        return ob.PlannerStatus(ob.PlannerStatus.EXACT_SOLUTION)
