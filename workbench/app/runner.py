"""One planning job at a time: a batch of tasks (one plan, or one per metric for 'Compare metrics') runs in
worker processes, one after the other, watched by one monitor thread. No viser here; the app passes callbacks.

`submit` refuses a second batch while one runs (so a second Plan click never starts a second job); `cancel` asks
the running worker to stop, drops the queued tasks, and kills the worker if it has not stopped after `kill_grace`
seconds. Callbacks run in the monitor thread; an exception in one is reported through `on_error`, never lost.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from .worker import WorkerPool


@dataclass(frozen=True)
class Task:
    """One job of a batch: a PlanRequest, whether to smooth, and its place in the batch."""

    request: object
    smooth: bool = False
    position: int = 0
    count: int = 1


class JobRunner:
    def __init__(self, on_progress: Callable[[Task, object], None], on_finish: Callable[[Task, object], None],
                 on_error: Callable[[str], None], on_idle: Callable[[bool], None] | None = None,
                 job_factory: Callable[[Task], object] | None = None, poll_interval: float = 0.05,
                 kill_grace: float = 5.0, warm_scene: str | None = None) -> None:
        self._on_progress, self._on_finish, self._on_error = on_progress, on_finish, on_error
        self._on_idle = on_idle or (lambda cancelled: None)
        self._pool = None if job_factory is not None else WorkerPool(warm_scene)
        self._factory = job_factory or (lambda task: self._pool.take(task.request, task.smooth))
        self._poll, self._grace = poll_interval, kill_grace
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._cancel = threading.Event()
        self._closed = False
        self.job = None
        self.jobs_started = 0
        self.started_at = 0.0

    @property
    def busy(self) -> bool:
        with self._lock:
            return self._thread is not None

    def submit(self, tasks: list[Task]) -> bool:
        """Start a batch; False (nothing started) if one is already running or the runner is closed."""
        with self._lock:
            if self._thread is not None or self._closed or not tasks:
                return False
            self._cancel.clear()
            self.started_at = time.monotonic()
            self._thread = threading.Thread(target=self._run, args=(list(tasks),), name="workbench-jobs",
                                            daemon=True)
            self._thread.start()
            return True

    def cancel(self) -> bool:
        """Stop the running batch; False if nothing was running."""
        with self._lock:
            if self._thread is None:
                return False
            self._cancel.set()
            job = self.job
        if job is not None:
            job.cancel()
        return True

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Block until no batch runs; False on timeout."""
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            with self._lock:
                thread = self._thread
            if thread is None:
                return True
            left = None if end is None else end - time.monotonic()
            if left is not None and left <= 0:
                return False
            thread.join(timeout=0.1 if left is None else min(0.1, left))

    def close(self, timeout: float = 10.0) -> None:
        """Cancel, kill a worker that does not stop, and wait for the monitor thread."""
        with self._lock:
            self._closed = True
        self.cancel()
        if not self.wait_idle(timeout / 2):
            job = self.job
            if job is not None:
                job.kill()
            self.wait_idle(timeout / 2)
        if self._pool is not None:
            self._pool.close()

    # ------------------------------------------------------------------------------------------ monitor thread
    def _run(self, tasks: list[Task]) -> None:
        try:
            for task in tasks:
                if self._cancel.is_set():
                    break
                self._run_one(task)
        except Exception as exc:  # never leave the runner stuck busy
            self._report(f"job monitor failed: {type(exc).__name__}: {exc}")
        finally:
            cancelled = self._cancel.is_set()
            with self._lock:
                self.job = None
            try:  # before the runner counts as idle, so that `wait_idle` returns with the panel already reset
                self._on_idle(cancelled)
            except Exception as exc:
                self._report(f"{type(exc).__name__}: {exc}")
            with self._lock:
                self._thread = None

    def _run_one(self, task: Task) -> None:
        job = self._factory(task)
        with self._lock:
            self.job = job
        job.start()
        self.jobs_started += 1
        cancelled_at = None
        while (result := job.poll()) is None:
            if self._cancel.is_set():
                if cancelled_at is None:
                    job.cancel()
                    cancelled_at = time.monotonic()
                elif time.monotonic() - cancelled_at > self._grace:
                    job.kill()
            try:
                self._on_progress(task, job.progress)
            except Exception as exc:
                self._report(f"{type(exc).__name__}: {exc}")
            time.sleep(self._poll)
        if self._cancel.is_set():
            result.cancelled = True
        try:
            self._on_finish(task, result)
        except Exception as exc:
            self._report(f"showing the result failed: {type(exc).__name__}: {exc}")
        job.wait(timeout=1.0)  # reap the worker (after showing the result: its exit can take a while)
        with self._lock:
            refill = self._pool is not None and not self._closed
        if refill:
            self._pool.refill()  # after the job, so the next worker's start-up does not compete with planning

    def _report(self, message: str) -> None:
        with contextlib.suppress(Exception):
            self._on_error(message)
