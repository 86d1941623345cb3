"""The app's planning workers: `workbench.motion.run` in spawned processes (`workbench.jobs.Job`), one kept warm.

The server never runs planning, smoothing or retiming itself: a `PipelineJob` returns the pipeline's
`workbench.motion.Motion`, which the app shows beside its view state.
"""

from __future__ import annotations

import functools

from workbench.jobs import Job, pipeline_task


def prepare_workspace(scene_path) -> dict:
    """Import everything, load the workspace with its cached models and warm the compiled kernels
    (`workbench.motion.warm_up`) before a request arrives."""
    import workbench.timing  # noqa: F401 - toppra's import, for retiming
    from workbench.motion import warm_up
    from workbench.workspace import Workspace

    ws = Workspace.load(scene_path)
    warm_up(ws)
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
