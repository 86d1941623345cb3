"""OMPL around our planner: G-RRT* as an `ompl.base.Planner`, and OMPL's planners on ProjectedStateSpace as peers.

The peers plan on OMPL's ProjectedStateSpace with the same grasp constraint (our Python function and analytic
Jacobian), the same validity (collision and limits) and edges stepped at `delta` = 0.02 rad, under OMPL's C++
path-length objective (the Euclidean metric). OMPL's `solve` holds the GIL, so run these in worker processes when
a caller must stay responsive. Notes: ../shared/notes/ompl-python.md (return types must be exact `bool`/`ob.Cost`).
"""

from __future__ import annotations

import gc
import math
import time
from dataclasses import dataclass

import numpy as np
from ompl import base as ob
from ompl import geometric as og

from workbench.context import Workspace
from workbench.planning.grrt import GRRTStar, PlannerSettings
from workbench.planning.space import make_space

PEERS = ("RRTConnect", "RRTstar", "InformedRRTstar", "BITstar")


class GraspConstraint(ob.Constraint):
    """h(q) = 0 of the implicit manifold as an OMPL constraint (ambient 14, co-dimension 6)."""

    def __init__(self, ws: Workspace, tolerance: float = 1e-9) -> None:
        super().__init__(14, 6, tolerance)
        self.manifold = ws.implicit

    def function(self, x, out) -> None:
        out[:] = self.manifold.constraint(np.asarray(x))

    def jacobian(self, x, out) -> None:
        out[:, :] = self.manifold.constraint_jacobian(np.asarray(x))


@dataclass
class PeerResult:
    """A peer's answer: path (N, 14) densified along OMPL's own edges, time to first solution (s), solve time."""

    name: str
    success: bool
    path: np.ndarray
    first_solution_time: float
    elapsed: float


def _state_values(state) -> np.ndarray:
    return np.array([state[i] for i in range(14)])


class ProjectedProblem:
    """OMPL's ProjectedStateSpace set up for one problem (start and goal configurations (14,))."""

    def __init__(self, ws: Workspace, q_start: np.ndarray, q_goal: np.ndarray, delta: float = 0.02) -> None:
        lim = ws.robot.limits
        rvss = ob.RealVectorStateSpace(14)
        bounds = ob.RealVectorBounds(14)
        for i in range(14):
            bounds.setLow(i, float(lim.q_lo[i]))
            bounds.setHigh(i, float(lim.q_hi[i]))
        rvss.setBounds(bounds)
        self.constraint = GraspConstraint(ws)
        self.space = ob.ProjectedStateSpace(rvss, self.constraint)
        self.space.setDelta(delta)
        self.si = ob.ConstrainedSpaceInformation(self.space)
        self.setup = og.SimpleSetup(self.si)
        checker = ws.collision
        self._validity = lambda s: bool(checker.valid(_state_values(s)))
        self.setup.setStateValidityChecker(self._validity)
        start, goal = self.space.allocState(), self.space.allocState()
        start.copy(q_start.tolist())
        goal.copy(q_goal.tolist())
        self.setup.setStartAndGoalStates(start, goal)
        self.objective = ob.PathLengthOptimizationObjective(self.si)
        self.setup.setOptimizationObjective(self.objective)

    def close(self) -> None:
        """Drop the OMPL objects (they hold Python callbacks) before interpreter shutdown."""
        for name in ("setup", "si", "space", "objective"):
            if hasattr(self, name):
                delattr(self, name)
        gc.collect()


def run_peer(ws: Workspace, name: str, q_start: np.ndarray, q_goal: np.ndarray, budget: float,
             seed: int = 0, planner_range: float = 0.3) -> PeerResult:
    """Run one OMPL planner for `budget` seconds (RRTConnect stops at its first solution)."""
    from ompl import util as ou

    ou.RNG.setSeed(int(seed) + 1)
    ou.setLogLevel(ou.LOG_WARN)
    prob = ProjectedProblem(ws, q_start, q_goal)
    try:
        planner = getattr(og, name)(prob.si)
        if hasattr(planner, "setRange"):
            planner.setRange(planner_range)
        prob.setup.setPlanner(planner)
        prob.setup.setup()
        t0 = time.perf_counter()
        first = [math.nan]

        def stop() -> bool:
            now = time.perf_counter() - t0
            if math.isnan(first[0]) and hasattr(planner, "bestCost") and math.isfinite(planner.bestCost().value()):
                first[0] = now
            return now >= budget

        status = prob.setup.solve(ob.PlannerTerminationCondition(stop))
        elapsed = time.perf_counter() - t0
        solved = bool(status) and prob.setup.haveExactSolutionPath()
        if not solved:
            return PeerResult(name, False, np.empty((0, 14)), math.nan, elapsed)
        if math.isnan(first[0]):
            first[0] = elapsed  # RRTConnect: its first solution ends the solve
        path = prob.setup.getSolutionPath()
        path.interpolate()  # states along OMPL's own edges, <= delta apart
        Q = np.array([_state_values(s) for s in path.getStates()])
        return PeerResult(name, True, Q, first[0], elapsed)
    finally:
        prob.close()


class GRRTStarPlanner(ob.Planner):
    """Our G-RRT* behind OMPL's Planner interface, so it runs through SimpleSetup and OMPL's benchmark tooling.
    The OMPL space must be a 14-D state space of joint configurations on Q (e.g. ProjectedProblem.si)."""

    def __init__(self, si, ws: Workspace, metric: str = "euclidean", seed: int = 0,
                 settings: PlannerSettings | None = None) -> None:
        super().__init__(si, "GRRTstar")
        self.ws = ws
        self.space = make_space(ws.geometry("implicit", metric), ws.collision, seed=seed)
        self.settings = settings or PlannerSettings()
        self.seed = seed
        self.result = None

    def solve(self, ptc):
        pdef = self.getProblemDefinition()
        start = _state_values(pdef.getStartState(0))
        goal = _state_values(pdef.getGoal().getState())
        settings = PlannerSettings(**{**self.settings.__dict__, "budget": math.inf})
        self.result = GRRTStar(self.space, settings).solve(start, goal, np.random.default_rng(self.seed),
                                                          cancel=lambda: bool(ptc()))
        if not self.result.success:
            return ob.PlannerStatus(ob.PlannerStatus.TIMEOUT)
        path = og.PathGeometric(self.getSpaceInformation())
        for q in self.result.path:
            state = self.getSpaceInformation().allocState()
            state.copy(q.tolist())
            path.append(state)
        pdef.addSolutionPath(path)
        return ob.PlannerStatus(ob.PlannerStatus.EXACT_SOLUTION)
