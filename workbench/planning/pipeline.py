"""One planning problem end to end: G-RRT* on a compartment pair, post-processing, independent verification, and
the path's induced lengths under both measures. Pure data in, pure data out, so it runs in worker processes."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from workbench.context import Workspace
from workbench.errors import WorkbenchError
from workbench.planning.grrt import GRRTStar, PlannerSettings, PlanningError, solve_with_restarts
from workbench.planning.postprocess import measure_lengths, postprocess
from workbench.planning.space import make_space
from workbench.planning.verify import verify_path
from workbench.scene import COMPARTMENTS

REPRESENTATIONS = ("explicit", "implicit")


@dataclass(frozen=True)
class PlanRequest:
    """What to plan. `budget` is the anytime budget in seconds, shared by `restarts` independent G-RRT* runs whose
    paths post-processing chooses from (`solve_with_restarts`); `max_iterations` makes a run exactly repeatable."""

    start: str
    goal: str
    representation: str = "explicit"
    metric: str = "euclidean"
    budget: float = 10.0
    seed: int = 0
    postprocess: bool = True
    max_iterations: int | None = None
    scene_path: str | None = None
    restarts: int = 3

    def validate(self) -> None:
        if self.start not in COMPARTMENTS or self.goal not in COMPARTMENTS:
            raise WorkbenchError(f"start and goal must be compartments {', '.join(COMPARTMENTS)}; "
                                 f"got {self.start!r} -> {self.goal!r}")
        if self.start == self.goal:
            raise WorkbenchError("start and goal are the same compartment")
        if self.representation not in REPRESENTATIONS:
            raise WorkbenchError(f"representation must be explicit or implicit, got {self.representation!r}")
        if self.metric not in ("flat", "euclidean", "kinetic"):
            raise WorkbenchError(f"metric must be flat, euclidean or kinetic, got {self.metric!r}")
        if self.metric == "flat" and self.representation != "explicit":
            raise WorkbenchError("the flat metric lives in the explicit chart's parameters: use --repr explicit")
        if not 1 <= self.restarts <= 20:
            raise WorkbenchError(f"restarts must be between 1 and 20, got {self.restarts}")
        if not 0 < self.budget <= 3600:
            raise WorkbenchError(f"budget must be in (0, 3600] seconds, got {self.budget}")


@dataclass
class PlanOutcome:
    """A finished problem. `path` (N, dim) in planning coordinates, `configurations` (N, 14); `raw_*` before
    post-processing; `lengths` maps 'euclidean'/'kinetic' to induced lengths of the final path."""

    request: PlanRequest
    success: bool
    message: str
    path: np.ndarray
    configurations: np.ndarray
    raw_path: np.ndarray
    raw_cost: float
    cost: float
    lengths: dict[str, float]
    first_solution_time: float
    iterations: int
    planning_time: float
    postprocess_time: float
    history: list[tuple[float, float]] = field(default_factory=list)
    verified: bool = False
    verification: str = ""


def plan(request: PlanRequest, ws: Workspace | None = None, progress: Callable[[dict], None] | None = None,
         cancel: Callable[[], bool] | None = None) -> PlanOutcome:
    """Plan, post-process, verify and measure one problem. PlanningError for an invalid start or goal."""
    request.validate()
    ws = ws or Workspace.load(request.scene_path)
    geo = ws.geometry(request.representation, request.metric)
    space = make_space(geo, ws.collision, seed=request.seed)
    for name in (request.start, request.goal):
        if ws.scene.compartments[name].q is None:
            raise PlanningError(f"compartment {name} has no resolved configuration: run `workbench scene resolve`")
    try:
        start = space.point_of(ws.scene.compartments[request.start].q)
        goal = space.point_of(ws.scene.compartments[request.goal].q)
    except WorkbenchError as exc:
        raise PlanningError(f"start or goal is outside the chart: {exc}") from exc
    rng = np.random.default_rng(request.seed)
    planner = GRRTStar(space, PlannerSettings(budget=request.budget))
    result = solve_with_restarts(planner, start, goal, rng, request.restarts, progress=progress, cancel=cancel,
                                 max_iterations=request.max_iterations)
    empty = np.empty((0, space.dim))
    if not result.success:
        return PlanOutcome(request, False, result.message, empty, np.empty((0, 14)), empty, np.inf, np.inf, {},
                           np.nan, result.iterations, result.elapsed, 0.0, result.history)
    t0 = time.perf_counter()
    path = result.path
    if request.postprocess and not (cancel and cancel()):
        if progress:
            progress({"stage": "postprocess", "best_cost": result.cost, "iterations": result.iterations,
                      "elapsed": result.elapsed, "raw_q": result.configurations.tolist()})
        path = postprocess(space, result.candidates, rng)
    post_time = time.perf_counter() - t0
    check = verify_path(ws, request.representation, path)
    Q = np.array([space.configuration(x) for x in path])
    return PlanOutcome(
        request=request, success=check.valid, message="solved" if check.valid else f"invalid: {check.failure}",
        path=path, configurations=Q, raw_path=result.path, raw_cost=result.cost, cost=geo.length(path),
        lengths=measure_lengths(ws, request.representation, path), first_solution_time=result.first_solution_time,
        iterations=result.iterations, planning_time=result.elapsed, postprocess_time=post_time,
        history=result.history, verified=check.valid, verification=check.failure or f"{check.states} states ok",
    )
