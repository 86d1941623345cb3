"""The app's planning workers: `workbench.motion.run` in spawned processes (`workbench.jobs.Job`), one kept warm.

The server never runs planning, smoothing or retiming itself: a `PipelineJob` returns the pipeline's
`workbench.motion.Motion`, which the app shows beside its view state.
"""

from __future__ import annotations

import contextlib
import functools

from workbench.geometry.names import REPRESENTATIONS
from workbench.jobs import Job, pipeline_task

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
    for representation in REPRESENTATIONS:
        with contextlib.suppress(Exception):  # a warm-up only: the request reports its own errors
            plan(PlanRequest(a, b, representation, "euclidean", 60.0, 0, postprocess=False,
                             max_iterations=WARMUP_ITERATIONS, restarts=1, scene_path=str(ws.scene.path)), ws=ws)
    return {"ws": ws}


class PipelineJob(Job):
    """A `Job` whose worker runs plan -> (smooth) -> retime; `poll()` results carry the Motion."""

    def __init__(self, request, smooth: bool = False) -> None:
        super().__init__(request, task=pipeline_task, args=(request, smooth, True))
        self.smooth = smooth


class WarmPipelineJob(Job):
    """A pipeline worker started ahead of time: it imports and loads the scene while the user is still choosing, so
    a Plan click skips the 2-4 s of process start-up. `assign` gives it its one request; `discard` ends it unused."""

    def __init__(self, scene_path: str | None) -> None:
        super().__init__(None, task=pipeline_task, prepare=functools.partial(prepare_workspace, scene_path), warm=True)
        self.smooth = False

    def assign(self, request, smooth: bool = False) -> WarmPipelineJob:
        self.smooth = smooth
        return super().assign(request, smooth, True)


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
