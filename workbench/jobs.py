"""Planning jobs in spawned worker processes: progress, cancellation and crash isolation.

A `Job` runs the pipeline (`workbench.motion.run`) in a fresh (spawn) process with single-threaded BLAS, so a long
plan never holds the caller's GIL. The worker streams progress messages (best cost, iterations, elapsed); `cancel()`
sets an event the planner polls every iteration; a worker that dies (crash, kill, out of memory) becomes a failed
`JobResult` naming its exit code, never an exception in the caller. Messages travel over a multiprocessing queue
between this process and the child it spawned; nothing is read from files.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue as queue_mod
import threading
import time
from dataclasses import dataclass, field
from typing import Any

BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@dataclass
class JobResult:
    """A finished job: `ok` with the task's return value (the pipeline's `workbench.motion.Motion`), or an error
    message (including crashes)."""

    ok: bool
    motion: Any = None
    error: str = ""
    cancelled: bool = False


@dataclass
class Progress:
    """Latest progress of a job."""

    stage: str = "starting"
    best_cost: float = float("inf")
    iterations: int = 0
    elapsed: float = 0.0
    extra: dict = field(default_factory=dict)


def die_with_parent(parent_pid: int, interval: float = 0.2) -> None:
    """End this worker process when `parent_pid` is gone: a daemon thread polls the parent pid every `interval`
    seconds and exits at once (status 1) when this process has been re-parented (its parent was killed with
    SIGKILL or SIGTERM, crashed, or exited). A worker never outlives the CLI, server or sweep that started it."""

    def watch() -> None:
        while True:
            if os.getppid() != parent_pid:
                os._exit(1)
            time.sleep(interval)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def pipeline_task(request, smooth: bool = False, retime: bool = False, progress=None, cancel=None, ws=None):
    """The default job: `workbench.motion.run` of one PlanRequest. `ws`, a workspace a warm worker prepared, is
    reused only when it is the request's scene."""
    from workbench.motion import run

    same = ws is not None and request.scene_path is not None and \
        os.path.realpath(request.scene_path) == os.path.realpath(str(ws.scene.path))
    return run(request, ws if same else None, smooth=smooth, retime=retime, progress=progress, cancel=cancel)


def _worker(task, args, messages, cancel_event, parent_pid: int, prepare=None, inbox=None) -> None:
    """The one worker-process body: die with the parent, single-threaded BLAS, optionally `prepare()` (its dict
    becomes keyword arguments of the task, e.g. a loaded workspace) and wait for the task's arguments on `inbox`,
    then run `task(*args, progress=, cancel=)` and send its result, or its error as a message."""
    die_with_parent(parent_pid)
    for key in BLAS_THREAD_VARIABLES:
        os.environ[key] = "1"
    from workbench.errors import WorkbenchError

    context: dict = {}
    if prepare is not None:
        try:
            context = prepare()
        except Exception:
            context = {}  # the task loads (and reports) what it needs itself
    if inbox is not None:
        args = inbox.get()
        if args is None:
            return

    def progress(info: dict) -> None:
        messages.put(("progress", info))

    try:
        messages.put(("result", task(*args, progress=progress, cancel=cancel_event.is_set, **context)))
    except WorkbenchError as exc:
        messages.put(("error", str(exc)))
    except Exception as exc:  # a bug in the worker must reach the caller as a message, not a hang
        messages.put(("error", f"worker failed: {type(exc).__name__}: {exc}"))


class Job:
    """One task in its own process; by default `pipeline_task(request)`. `task` is a module-level function
    `task(*args, progress=, cancel=, **prepared)` (args default to `(request,)`). With `warm=True` the process starts
    at once, runs `prepare()` and waits for `assign(*args)`. Not thread-safe: drive it from one thread."""

    def __init__(self, request=None, task=pipeline_task, args: tuple | None = None, prepare=None,
                 warm: bool = False) -> None:
        ctx = mp.get_context("spawn")
        self.request = request
        self._messages = ctx.Queue()
        self._cancel = ctx.Event()
        self._inbox = ctx.Queue() if warm else None
        self._process = ctx.Process(
            target=_worker, daemon=True,
            args=(task, (request,) if args is None else args, self._messages, self._cancel, os.getpid(), prepare,
                  self._inbox))
        self.progress = Progress()
        self._result: JobResult | None = None
        self.started_at = 0.0
        if warm:
            self._process.start()

    def start(self) -> Job:
        self.started_at = time.monotonic()
        if self._inbox is None:
            self._process.start()
        return self

    def alive(self) -> bool:
        return self._process.is_alive()

    def assign(self, request, *args) -> Job:
        """Give a warm job its one task: `task(request, *args)`."""
        self.request = request
        self._inbox.put((request, *args))
        return self

    def discard(self) -> None:
        """End a warm job that was never assigned."""
        if self._inbox is not None and self._process.is_alive():
            self._inbox.put(None)
            self._process.join(timeout=2.0)
        self.kill()

    @property
    def pid(self) -> int | None:
        return self._process.pid

    def cancel(self) -> None:
        """Ask the worker to stop; it returns the best path so far (or none) within one planner iteration."""
        self._cancel.set()

    def kill(self) -> None:
        """Terminate the worker at once (its result becomes a failure)."""
        if self._process.is_alive():
            self._process.kill()

    def poll(self) -> JobResult | None:
        """Consume pending messages; the result once the job has finished, else None."""
        if self._result is not None:
            return self._result
        while True:
            try:
                kind, payload = self._messages.get_nowait()
            except queue_mod.Empty:
                break
            self._handle(kind, payload)
            if self._result is not None:
                return self._result
        if not self._process.is_alive():
            # drain what the worker wrote just before it exited, then decide
            try:
                kind, payload = self._messages.get(timeout=0.5)
                self._handle(kind, payload)
            except queue_mod.Empty:
                pass
            if self._result is None:
                code = self._process.exitcode
                self._result = JobResult(False, error=f"the planning worker died (exit code {code}) without a "
                                                      f"result; nothing was lost in this process")
        return self._result

    def wait(self, timeout: float | None = None, interval: float = 0.05) -> JobResult | None:
        """Block until the result (or the timeout)."""
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            res = self.poll()
            if res is not None:
                self._process.join(timeout=1.0)
                return res
            if end is not None and time.monotonic() >= end:
                return None
            time.sleep(interval)

    def _handle(self, kind: str, payload) -> None:
        if kind == "progress":
            # extras stay until a later message replaces them (e.g. the raw path sent once before post-processing)
            self.progress = Progress(payload.get("stage", "planning"), payload.get("best_cost", float("inf")),
                                     payload.get("iterations", 0), payload.get("elapsed", 0.0),
                                     {**self.progress.extra, **payload})
        elif kind == "result":
            self._result = JobResult(True, motion=payload, cancelled=self._cancel.is_set())
        else:
            self._result = JobResult(False, error=str(payload), cancelled=self._cancel.is_set())
