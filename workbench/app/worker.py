"""Plan -> smooth -> retime in one spawned worker process, with the progress, cancellation and crash isolation of
`workbench.jobs.Job` (this module reuses its message protocol and only swaps the process target).

The server never runs planning, smoothing or retiming itself: a `PipelineJob` returns a `PipelineOutput` of plain
arrays, which the app turns into a `Motion`.
"""

from __future__ import annotations

import contextlib
import functools
import os
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from workbench.jobs import Job


@dataclass
class PipelineOutput:
    """What a pipeline worker returns. `path` (N, dim) planning coordinates and `q` (N, 14) are the final path
    (smoothed if `smoothed`); `trajectory` is (t, q, dq, ddq) of the retimed motion, or None when retiming failed
    (then `notes` says why). `timings`: seconds per stage (plan, postprocess, smooth, retime, first_solution)."""

    outcome: Any
    path: np.ndarray
    q: np.ndarray
    lengths: dict[str, float]
    timings: dict[str, float]
    smoothed: bool = False
    trajectory: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
    notes: list[str] = field(default_factory=list)


def run_pipeline(request, smooth: bool, progress=None, cancel=None, ws=None) -> PipelineOutput:
    """Plan `request`; if it succeeded: optionally smooth, then retime. In-process (the worker calls this)."""
    from workbench.errors import WorkbenchError
    from workbench.motion import configurations, dense_configurations
    from workbench.planning.pipeline import plan
    from workbench.planning.postprocess import measure_lengths
    from workbench.planning.verify import verify_path
    from workbench.timing import retime
    from workbench.workspace import Workspace

    from . import smoothing

    ws = ws or Workspace.load(request.scene_path)
    outcome = plan(request, ws=ws, progress=progress, cancel=cancel)
    first = outcome.first_solution_time
    timings = {"plan": float(outcome.planning_time), "postprocess": float(outcome.postprocess_time),
               **({"first_solution": float(first)} if np.isfinite(first) else {})}
    out = PipelineOutput(outcome, outcome.path, outcome.configurations, dict(outcome.lengths), timings)
    if not outcome.success or (cancel and cancel()):
        return out
    if smooth:
        if progress:
            progress({"stage": "smoothing", "best_cost": outcome.cost, "iterations": outcome.iterations,
                      "elapsed": outcome.planning_time})
        t0 = time.perf_counter()
        try:
            path = smoothing.smooth_path(ws, request.representation, request.metric, outcome.path)
            check = verify_path(ws, request.representation, path)
            if not check.valid:
                out.notes.append(f"smoothed path rejected ({check.failure}); kept the planner's path")
            else:
                out.path, out.q, out.smoothed = path, configurations(ws, request.representation, path), True
                out.lengths = measure_lengths(ws, request.representation, path)
        except ImportError:
            out.notes.append(f"{smoothing.UNAVAILABLE}; planned without smoothing")
        except (WorkbenchError, ValueError, ArithmeticError) as exc:
            out.notes.append(f"smoothing failed ({exc}); kept the planner's path")
        out.timings["smooth"] = time.perf_counter() - t0
    if progress:
        progress({"stage": "retiming", "best_cost": outcome.cost, "iterations": outcome.iterations,
                  "elapsed": outcome.planning_time})
    t0 = time.perf_counter()
    try:
        traj = retime(dense_configurations(ws, request.representation, out.path), ws.robot.limits)
        out.trajectory = (traj.t, traj.q, traj.dq, traj.ddq)
    except WorkbenchError as exc:
        out.notes.append(f"retiming failed ({exc}); playback uses the geometric path")
    out.timings["retime"] = time.perf_counter() - t0
    return out


def pipeline_task(request, smooth: bool, progress=None, cancel=None, ws=None) -> PipelineOutput:
    """The pipeline job's task: `run_pipeline`, reusing a prepared workspace only when it is the request's scene."""
    same = ws is not None and request.scene_path is not None and \
        os.path.realpath(request.scene_path) == os.path.realpath(str(ws.scene.path))
    return run_pipeline(request, smooth, progress=progress, cancel=cancel, ws=ws if same else None)


WARMUP_ITERATIONS = 30  # a capped plan per representation loads the compiled kernels (~1.5 s on the first call)


def prepare_workspace(scene_path) -> dict:
    """Import everything, load the workspace with its cached models and run one tiny capped plan per
    representation (its result is dropped), before a request arrives: the first plan call in a process loads the
    compiled kernels, which would otherwise be on the clock of the user's first plan."""
    import workbench.timing  # noqa: F401 - toppra's import, for retiming
    from workbench.planning.pipeline import PlanRequest, plan
    from workbench.workspace import Workspace

    ws = Workspace.load(scene_path)
    ws.collision, ws.explicit, ws.implicit  # noqa: B018 - build the cached models now, not on the clock
    a, b = list(ws.scene.compartments)[:2]
    for representation in ("explicit", "implicit"):
        with contextlib.suppress(Exception):  # a warm-up only: the request reports its own errors
            plan(PlanRequest(a, b, representation, "euclidean", 60.0, 0, postprocess=False,
                             max_iterations=WARMUP_ITERATIONS, restarts=1, scene_path=str(ws.scene.path)), ws=ws)
    return {"ws": ws}


class PipelineJob(Job):
    """A `Job` whose worker runs plan -> (smooth) -> retime; `poll()` results carry a PipelineOutput."""

    def __init__(self, request, smooth: bool = False) -> None:
        super().__init__(request, task=pipeline_task, args=(request, smooth))
        self.smooth = smooth


class WarmPipelineJob(Job):
    """A pipeline worker started ahead of time: it imports and loads the scene while the user is still choosing, so
    a Plan click skips the 2-4 s of process start-up. `assign` gives it its one request; `discard` ends it unused."""

    def __init__(self, scene_path: str | None) -> None:
        super().__init__(None, task=pipeline_task, prepare=functools.partial(prepare_workspace, scene_path), warm=True)
        self.smooth = False

    def assign(self, request, smooth: bool = False) -> WarmPipelineJob:
        self.smooth = smooth
        return super().assign(request, smooth)


class WorkerPool:
    """At most one warm worker, for requests on `scene_path`; other requests get a fresh PipelineJob."""

    def __init__(self, scene_path: str | None) -> None:
        self.scene_path = scene_path
        self._warm: WarmPipelineJob | None = None
        self.refill()

    def refill(self) -> None:
        if self._warm is None or not self._warm.alive():
            self._warm = WarmPipelineJob(self.scene_path)

    def take(self, request, smooth: bool = False) -> Job:
        warm, self._warm = self._warm, None
        if warm is not None and warm.alive() and request.scene_path == self.scene_path:
            return warm.assign(request, smooth)
        if warm is not None:
            warm.discard()
        return PipelineJob(request, smooth)

    def close(self) -> None:
        if self._warm is not None:
            self._warm.discard()
            self._warm = None
