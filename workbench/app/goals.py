"""Custom start and goal endpoints, as plain data and one resolver thread (no viser): a book pose dragged with the
gizmo, resolved onto the chart's branch, and a configuration taken from playback ("plan from here").

A dragged pose is resolved by the library's own `workbench.planning.request.endpoint_configuration`, the very
function the planner's worker calls on the same 4x4 pose, so the arms shown are the configuration the plan will
start or end at. In the explicit representation that configuration lies on the chart's branch; in the implicit one
it is the same configuration (it satisfies h(q) = 0, so it is on Q). When it has none, the resolver's own reason
(`workbench.resolve.why_unreachable`: the leader's reach, the follower's grasp on the chart's branch, the colliding
pairs) is shown.

`PoseResolver` resolves the latest submitted pose only: a drag emits many updates, each replaces the pending one,
and a result is reported only when no newer pose arrived while it was being resolved. It runs in its own thread
under the app's robot lock (pinocchio's and coal's shared data are not thread-safe).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import viser.transforms as vtf

from workbench.errors import WorkbenchError
from workbench.planning.request import endpoint_configuration
from workbench.resolve import UnreachablePoseError

CUSTOM = "pose (drag)"  # the Start/Goal dropdowns' choice for a dragged book pose
HERE = "here (playback)"  # the Start dropdown's choice for the configuration taken from playback


def pose_matrix(position: np.ndarray, wxyz: np.ndarray) -> np.ndarray:
    """The 4x4 world pose of a position (3,) m and a unit quaternion wxyz (4,)."""
    T = np.eye(4)
    T[:3, :3] = vtf.SO3(np.asarray(wxyz, dtype=float)).as_matrix()
    T[:3, 3] = np.asarray(position, dtype=float)
    return T


def tilt_degrees(poses: np.ndarray) -> np.ndarray:
    """Angle (deg) between the book's own z axis and the world's +z for poses (..., 4, 4): 0 when it lies flat."""
    return np.degrees(np.arccos(np.clip(np.asarray(poses)[..., 2, 2], -1.0, 1.0)))


def describe_pose(pose: np.ndarray) -> str:
    """'x 0.420, y 0.000, z 0.910 m, tilt 0°' for a book pose (4, 4)."""
    x, y, z = pose[:3, 3]
    return f"x {x:.3f}, y {y:.3f}, z {z:.3f} m, tilt {float(tilt_degrees(pose)):.0f}°"


@dataclass(frozen=True, eq=False)
class PoseCheck:
    """The verdict on a book pose (4, 4) for endpoint `what` ('start' or 'goal'): the configuration q (14,) that holds
    the book there on the chart's branch (None when there is none) and, then, `reason` in words."""

    what: str
    pose: np.ndarray
    q: np.ndarray | None
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.q is not None


def check_pose(ws, pose: np.ndarray, what: str) -> PoseCheck:
    """Resolve a dragged book pose (4x4, world) for endpoint `what` as the planner will (call under the robot
    lock); when it has no configuration, the resolver's reason in words."""
    try:
        return PoseCheck(what, pose, endpoint_configuration(ws, pose, what))
    except WorkbenchError as exc:
        cause = exc.__cause__
        return PoseCheck(what, pose, None, cause.reason if isinstance(cause, UnreachablePoseError) else str(exc))


def configuration_on_q(ws, q: np.ndarray) -> np.ndarray:
    """A configuration (14,) on Q next to q (14,) (a sample of the retimed trajectory, which interpolates between
    waypoints on Q): phi of its chart parameters when it lies in the chart (exactly on the chart's branch),
    else its Newton projection onto Q; then checked as a start (`endpoint_configuration`: PlanningError with the
    reason when it is in collision or off the manifold). Call under the robot lock."""
    q = np.asarray(q, dtype=float)
    on = ws.explicit.try_phi(ws.explicit.chart(q))
    if on is None:
        projected = ws.implicit.project(q)
        on = projected.q
    return endpoint_configuration(ws, on, "start")


class PoseResolver:
    """One thread that resolves the latest submitted pose with `resolve(what, pose) -> PoseCheck` and reports it
    with `on_result(check)`, unless a newer pose was submitted meanwhile (then only that one is reported)."""

    def __init__(self, resolve: Callable[[str, np.ndarray], PoseCheck],
                 on_result: Callable[[PoseCheck], None], on_error: Callable[[str], None]) -> None:
        self._resolve, self._on_result, self._on_error = resolve, on_result, on_error
        self._cond = threading.Condition()
        self._pending: tuple[int, str, np.ndarray] | None = None
        self._generation = 0
        self._busy = False
        self._closed = False
        self.resolved = 0  # poses actually resolved (stale ones dropped before resolution are not counted)
        self._thread = threading.Thread(target=self._run, name="workbench-pose-resolver", daemon=True)
        self._thread.start()

    def submit(self, what: str, pose: np.ndarray) -> None:
        """Resolve `pose` (4, 4) for `what` next, replacing any pose still waiting."""
        with self._cond:
            self._generation += 1
            self._pending = (self._generation, what, np.array(pose, dtype=float))
            self._cond.notify_all()

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Block until nothing waits and nothing is being resolved; False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: self._pending is None and not self._busy, timeout)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(timeout=5.0)

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._pending is not None or self._closed)
                if self._closed:
                    return
                generation, what, pose = self._pending
                self._pending = None
                self._busy = True
            try:
                check = self._resolve(what, pose)
                self.resolved += 1
                with self._cond:
                    current = self._generation == generation
                if current:
                    self._on_result(check)
            except Exception as exc:  # a failed resolution must not end the thread
                self._on_error(f"resolving the dragged pose failed: {type(exc).__name__}: {exc}")
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()
