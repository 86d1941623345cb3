"""Playback of one motion's timeline: play/pause, seek, speed, loop; one thread advances time at `fps`.

Every frame goes through `render(t)` (also used by the time slider); the lock keeps the playback thread and a
slider drag from interleaving. `on_time(t)` lets the panel move its slider from code; the panel must not call
`seek` back for those updates (`in_playback_thread()` tells it).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable

from .motions import Timeline
from .scene_view import SceneView


class Playback:
    def __init__(self, view: SceneView, fps: float = 30.0) -> None:
        self.view = view
        self.fps = fps
        self.timeline: Timeline | None = None
        self.time = 0.0
        self.speed = 1.0
        self.loop = True
        self.on_time: Callable[[float], None] | None = None
        self.frames = 0
        self.render_seconds = 0.0
        self._lock = threading.RLock()
        self._playing = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="workbench-playback", daemon=True)
        self._thread.start()

    @property
    def playing(self) -> bool:
        return self._playing.is_set()

    def in_playback_thread(self) -> bool:
        return threading.current_thread() is self._thread

    def load(self, timeline: Timeline | None) -> None:
        """Show `timeline` from its start (None: keep the current pose, stop)."""
        with self._lock:
            self.timeline = timeline
            self.time = 0.0
            if timeline is None:
                self._playing.clear()
                return
            self.render(0.0)

    def play(self) -> None:
        if self.timeline is not None:
            with self._lock:
                if self.time >= self.timeline.duration:
                    self.time = 0.0
            self._playing.set()

    def pause(self) -> None:
        self._playing.clear()

    def seek(self, t: float) -> None:
        with self._lock:
            if self.timeline is not None:
                self.time = min(max(float(t), 0.0), self.timeline.duration)
                self.render(self.time)

    def render(self, t: float) -> None:
        """Pose the scene at time t of the timeline."""
        with self._lock:
            tl = self.timeline
            if tl is None:
                return
            t0 = time.perf_counter()
            i = tl.index(t)
            self.view.show(tl.q[i], tl.book[i])
            self.frames += 1
            self.render_seconds += time.perf_counter() - t0

    def close(self) -> None:
        self._stop.set()
        self._playing.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        period = 1.0 / self.fps
        last = time.monotonic()
        while not self._stop.is_set():
            if not self._playing.wait(timeout=0.2):
                last = time.monotonic()
                continue
            if self._stop.is_set():
                break
            now = time.monotonic()
            dt, last = now - last, now
            with self._lock:
                tl = self.timeline
                if tl is None:
                    self._playing.clear()
                    continue
                t = self.time + dt * self.speed
                if t >= tl.duration:
                    if self.loop:
                        t = 0.0 if self.time >= tl.duration else tl.duration
                    else:
                        t = tl.duration
                        self._playing.clear()
                self.time = t
                with contextlib.suppress(Exception):  # a failed frame (server shutting down) must not stop playback
                    self.render(t)
            if self.on_time is not None:
                with contextlib.suppress(Exception):
                    self.on_time(t)
            time.sleep(max(0.0, period - (time.monotonic() - now)))
