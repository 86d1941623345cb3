"""What to plan: `PlanRequest` (start, goal, representation, metric, budget, seed) and the resolution of its start
and goal (a compartment's name, a configuration or a book pose) to configurations on the grasp manifold."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.errors import WorkbenchError
from workbench.geometry.explicit import branch_label
from workbench.geometry.names import check_pair
from workbench.planning import DEFAULT_RESTARTS
from workbench.planning.grrt import PlanningError
from workbench.resolve import configuration_for_book_pose
from workbench.workspace import Workspace

GRASP_TOLERANCE = 1e-8  # max |h(q)| of a given start or goal configuration
POSE_MATCH = 1e-9  # max-abs difference of 4x4 book poses taken as the same pose

Endpoint = str | np.ndarray  # a compartment's name, a configuration q (14,) rad, or a book pose (4, 4) in the world


def _endpoint_kind(endpoint: object) -> str:
    if isinstance(endpoint, str):
        return "compartment"
    shape = np.shape(endpoint)
    if shape == (14,):
        return "configuration"
    if shape == (4, 4):
        return "book pose"
    raise WorkbenchError(f"a start or goal is a compartment name, a configuration (14,) or a book pose (4, 4); "
                         f"got {type(endpoint).__name__} of shape {shape}")


@dataclass(frozen=True, eq=False)
class PlanRequest:
    """What to plan. `start` and `goal` are each a compartment of the scene (its name), a configuration q (14,) on
    the grasp manifold, or a book pose (4x4, world frame) resolved onto the chart's branch. `budget` is the anytime
    budget in seconds, shared by `restarts` independent G-RRT* runs whose paths post-processing chooses from
    (`solve_with_restarts`); `max_iterations` caps the iterations (then a run is exactly repeatable)."""

    start: Endpoint
    goal: Endpoint
    representation: str = "explicit"
    metric: str = "euclidean"
    budget: float = 10.0
    seed: int = 0
    postprocess: bool = True
    max_iterations: int | None = None
    scene_path: str | None = None
    restarts: int = DEFAULT_RESTARTS

    def validate(self) -> None:
        kinds = _endpoint_kind(self.start), _endpoint_kind(self.goal)
        if kinds == ("compartment", "compartment") and self.start == self.goal:
            raise WorkbenchError("start and goal are the same compartment")
        if kinds[0] == kinds[1] != "compartment" and np.array_equal(np.asarray(self.start, dtype=float),
                                                                     np.asarray(self.goal, dtype=float)):
            raise WorkbenchError(f"start and goal are the same {kinds[0]}")
        check_pair(self.representation, self.metric)
        if not 1 <= self.restarts <= 20:
            raise WorkbenchError(f"restarts must be between 1 and 20, got {self.restarts}")
        if not 0 < self.budget <= 3600:
            raise WorkbenchError(f"budget must be in (0, 3600] seconds, got {self.budget}")


def endpoint_configuration(ws: Workspace, endpoint: Endpoint, what: str = "endpoint") -> np.ndarray:
    """The configuration q (14,) of a start or goal (see `PlanRequest`): a compartment's stored configuration, a
    given configuration (checked to lie on the grasp manifold, within limits and collision-free), or a book pose
    (4x4, world): a compartment's stored configuration when it holds the book at that very pose (to POSE_MATCH),
    else the pose resolved onto the chart's branch (on the leader branch of the scene's compartments when possible).
    PlanningError with the reason when it has none."""
    kind = _endpoint_kind(endpoint)
    if kind == "compartment":
        comps = ws.scene.compartments
        if endpoint not in comps:
            raise PlanningError(f"{what} {endpoint!r} is not a compartment of the scene ({', '.join(comps)})")
        if comps[endpoint].q is None:
            raise PlanningError(f"compartment {endpoint} has no resolved configuration: run `workbench scene resolve`")
        return np.asarray(comps[endpoint].q, dtype=float)
    if kind == "book pose":
        stored = [c.q for c in ws.scene.compartments.values() if c.q is not None]
        pose = np.asarray(endpoint, dtype=float)
        for q in stored:  # a compartment's own book pose: its stored configuration, as its name would give
            if np.allclose(ws.robot.book_pose(q), pose, rtol=0.0, atol=POSE_MATCH):
                return np.asarray(q, dtype=float)
        label = branch_label(stored[0][:7]) if stored else None
        try:
            return configuration_for_book_pose(ws.scene, ws.explicit, ws.collision, endpoint, label)
        except WorkbenchError as exc:
            raise PlanningError(f"{what}: {exc}") from exc
    q = np.asarray(endpoint, dtype=float)
    if not np.all(np.isfinite(q)):
        raise PlanningError(f"{what} configuration has non-finite entries")
    residual = float(np.max(np.abs(ws.implicit.constraint(q))))
    if residual > GRASP_TOLERANCE:
        raise PlanningError(f"{what} configuration does not hold the book (grasp error |h| = {residual:.2e}, "
                            f"tolerance {GRASP_TOLERANCE:.0e}): project it onto the grasp manifold first")
    if not ws.collision.valid(q):
        pairs = ws.collision.colliding_pairs(q)
        why = f"in collision ({', '.join(f'{a}-{b}' for a, b in pairs[:3])})" if pairs else "outside the joint limits"
        raise PlanningError(f"{what} configuration is {why}")
    return q


def endpoint_point(ws: Workspace, space, endpoint: Endpoint, what: str = "endpoint") -> np.ndarray:
    """The planning point of a start or goal in `space`'s coordinates; PlanningError when it is outside the chart."""
    q = endpoint_configuration(ws, endpoint, what)
    try:
        return space.point_of(q)
    except WorkbenchError as exc:
        raise PlanningError(f"{what} is outside the chart: {exc}") from exc


