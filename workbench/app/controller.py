"""The App: what the panel's buttons do. Owns the motions, the job runner, playback, the overlays and the custom
endpoints (a book pose dragged with the gizmo, a configuration taken from playback).

Threads: panel callbacks (viser's pool, or the caller's thread when a handle is set from Python), the runner's
monitor thread (progress and results), the playback thread and the pose resolver's thread. `_lock` guards the motion
list and the custom endpoints; `robot_lock` guards pinocchio's and coal's shared scratch data (FK for timelines,
ellipsoids, resolving a dragged pose), which is not thread-safe.

Many tabs, one workspace: every browser tab sees and drives the same state (viser's `server.gui` and
`server.scene` are shared by all clients): one problem, one result list, one playback, one gizmo, one job at a time
(a second tab's Plan while a job runs is refused with a notification to that tab). A tab that closes mid-plan
leaves its job running to its end (its result is shown to the other tabs); nothing is tied to a client.
"""

from __future__ import annotations

import contextlib
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import viser

from workbench.errors import SessionError, WorkbenchError
from workbench.geometry.names import metrics_for
from workbench.motion import Motion
from workbench.planning.request import PlanRequest
from workbench.session import MAX_RESULTS, check_name, result_of

from . import plots, sessions
from .goals import CUSTOM, HERE, PoseCheck, PoseResolver, check_pose, configuration_on_q, describe_pose, pose_matrix
from .live import AnytimeTracker, sparkline
from .motions import METRIC_COLORS, View, book_points, free_shade, make_label, problem_name, table_html, title
from .overlays import Drawing, Overlays, prepare_drawing
from .panel import NO_MOTION, Panel, legend_html, show_pose_status
from .playback import Playback
from .runner import JobRunner, Task
from .scene_view import (
    BOOK_COLOR,
    CAMERA_PRESETS,
    REACHABLE_COLOR,
    RESOLVING_COLOR,
    UNREACHABLE_COLOR,
    SceneView,
    UrdfModel,
)

RESOLVED_ON = {"explicit": "on the explicit chart's branch",  # where a dragged pose's configuration lies
               "implicit": "on Q (the chart's configuration; it satisfies h(q) = 0)"}
STAGE_PROGRESS = {"postprocess": 0.88, "smoothing": 0.92, "retiming": 0.97}


class App:
    def __init__(self, server: viser.ViserServer, ws, sessions_dir: Path | None = None, test_lighting: bool = False,
                 model: UrdfModel | None = None, ghost_model: UrdfModel | None = None, job_factory=None) -> None:
        self.server, self.ws = server, ws
        self.sessions_dir = Path(sessions_dir) if sessions_dir is not None else sessions.default_sessions_dir()
        self.test_lighting = test_lighting
        scene = ws.scene
        from workbench.workspace import check_scene

        check_scene(ws)  # the checks every command runs on a scene it loads
        self.robot_lock = threading.RLock()
        self._lock = threading.RLock()
        self._export_lock = threading.Lock()
        self.model = model or UrdfModel.load(scene.urdf_path, scene.finger_opening)
        self.ghost_model = ghost_model or UrdfModel.load(scene.urdf_path, scene.finger_opening, collision=True)
        self.view = SceneView(server, scene, self.model, test_lighting)
        self.overlays = Overlays(server, self.ghost_model)
        self.overlays.set_bases(scene.base_left, scene.base_right)
        self.playback = Playback(self.view)
        self.motions: list[Motion] = []
        self.views: dict[str, View] = {}  # label -> how the motion is shown
        self.drawings: dict[str, Drawing] = {}
        self.selected: str | None = None
        self.notifications: list[tuple[str, str, str]] = []
        self.refusals: list[str] = []
        self.measurements: dict[str, float] = {}
        self._next_index = 1
        self._clicked_at = 0.0
        self._first_drawn = self._final_drawn = False
        self.tracker = AnytimeTracker()
        self._tracked: Task | None = None
        self._plot_sent = 0.0
        self._failed = False
        self.last_download: tuple[str, bytes] | None = None
        self.camera: str | None = None
        self.last_export: sessions.ExportResult | None = None
        # custom endpoints: the dragged book pose (4x4 world) of 'start' / 'goal' and its verdict (None: resolving),
        # the configuration (14,) 'Plan from here' took, and the compartment each dropdown showed last
        self.custom_pose: dict[str, np.ndarray | None] = {"start": None, "goal": None}
        self.pose_checks: dict[str, PoseCheck | None] = {"start": None, "goal": None}
        self.here_q: np.ndarray | None = None
        self.here_source = ""
        names = list(scene.compartments)
        self._last_compartment = {"start": names[0], "goal": names[-1]}
        self.resolver = PoseResolver(self._resolve_pose, self._on_pose_checked, lambda msg: self.error(msg))
        self.runner = JobRunner(self._on_progress, self._on_finish, lambda msg: self.error(msg),
                                self._on_idle, job_factory=job_factory, warm_scene=str(scene.path))
        self.panel = Panel(server, self)
        from .server import install_message_guards

        install_message_guards(server, sessions.MAX_UPLOAD_BYTES, self._refused)
        self.playback.on_time = self._on_playback_time
        self.panel.refresh_sessions()
        self.problem_changed(None)

    # ------------------------------------------------------------------------------------------ messages
    def notify(self, title: str, body: str, color: str = "blue", client: viser.ClientHandle | None = None) -> None:
        """A notification to `client`, or to every connected browser when the event came from Python."""
        self.notifications.append((title, body, color))
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            with contextlib.suppress(Exception):  # a browser that just left
                c.add_notification(title, body, color=color, auto_close_seconds=8.0, with_close_button=True)

    def _refused(self, client_id: int, reason: str) -> None:
        """A browser's message was refused (`server.install_message_guards`): tell that browser only."""
        self.refusals.append(reason)
        client = self.server.get_clients().get(client_id)
        if client is not None:
            self.notify("RefusalError", reason, "red", client)

    def error(self, message: str, client: viser.ClientHandle | None = None) -> None:
        self.set_status(f"**Error:** {message}")
        self.notify("Error", message, "red", client)

    def set_status(self, text: str) -> None:
        self.panel.status.content = text

    def table_html(self) -> str:
        with self._lock:
            return table_html(list(self.motions), dict(self.views))

    # ------------------------------------------------------------------------------------------- planning
    def _request(self, metric: str | None = None) -> tuple[PlanRequest, bool]:
        p = self.panel.problem()
        metric = metric or p["metric"]
        if p["start"] == p["goal"]:
            raise WorkbenchError("start and goal are the same compartment: pick two different ones")
        start, goal = self.endpoint("start", p["start"]), self.endpoint("goal", p["goal"])
        request = PlanRequest(start, goal, p["representation"], metric, p["budget"], p["seed"],
                              postprocess=True, scene_path=str(self.ws.scene.path))
        request.validate()
        smooth = p["smooth"]
        return request, smooth

    def plan(self, client: viser.ClientHandle | None = None) -> bool:
        """Plan the panel's problem; False (with a notification) when a job already runs."""
        request, smooth = self._request()
        return self._submit([Task(request, smooth)], client)

    def compare(self, client: viser.ClientHandle | None = None) -> bool:
        """Plan every metric of the chosen representation for the chosen problem, one after the other."""
        rep = self.panel.representation.value
        requests = [self._request(m) for m in metrics_for(rep)]
        tasks = [Task(r, s, i, len(requests)) for i, (r, s) in enumerate(requests)]
        return self._submit(tasks, client)

    def _submit(self, tasks: list[Task], client) -> bool:
        if self.runner.busy:
            self.notify("Busy", "a plan is already running: wait for it or press Cancel", "yellow", client)
            return False
        self._clicked_at = time.monotonic()
        self._first_drawn = self._final_drawn = False
        self._failed = False
        self._tracked = None
        if not self.runner.submit(tasks):
            self.notify("Busy", "a plan is already running: wait for it or press Cancel", "yellow", client)
            return False
        self.panel.set_busy(True)
        self.panel.progress.value = 0.0
        r = tasks[0].request
        self.set_status(f"Starting {problem_name(r.start, r.goal)} {r.representation}/{r.metric} "
                        f"({'1 job' if len(tasks) == 1 else f'{len(tasks)} jobs, one after the other'})…")
        return True

    def cancel(self, client: viser.ClientHandle | None = None) -> bool:
        if not self.runner.cancel():
            self.notify("Cancel", "nothing is running", "gray", client)
            return False
        self.set_status("Cancelling…")
        return True

    def wait_idle(self, timeout: float | None = None) -> bool:
        return self.runner.wait_idle(timeout)

    def _on_progress(self, task: Task, progress) -> None:
        r = task.request
        stage = progress.stage
        with self._lock:
            if task is not self._tracked:  # a new job (Compare metrics runs several): a new anytime curve
                self._tracked = task
                self.tracker.reset()
                self._start_curve(task)
            live = self.tracker.feed(stage, progress.best_cost, progress.elapsed, progress.extra)
        if live is not None:
            with self.robot_lock:
                points = book_points(self.ws.robot, live.q)
            what = "best so far" if live.kind == "anytime" else "raw path, post-processing"
            self.overlays.show_preview(points, METRIC_COLORS[r.metric], f"{r.metric}: {what} {live.cost:.3f}")
            self._mark_drawn()
            self.measurements.setdefault("click_to_first_anytime_path_s", time.monotonic() - self._clicked_at)
        now = time.monotonic()
        if live is not None or now - self._plot_sent >= 0.25:
            self._plot_sent = now
            self._update_curve(task, stage)
        if stage in STAGE_PROGRESS:
            frac = STAGE_PROGRESS[stage]
        else:
            frac = 0.85 * min(progress.elapsed / r.budget, 1.0) if r.budget > 0 else 0.0
        self.panel.progress.value = round(100.0 * (task.position + frac) / task.count, 1)
        best = "no solution yet" if progress.best_cost == float("inf") else f"best cost {progress.best_cost:.3f}"
        what = {"starting": "starting worker", "planning": "planning", "postprocess": "post-processing",
                "smoothing": "smoothing", "retiming": "retiming"}.get(stage, stage)
        batch = f" ({task.position + 1}/{task.count})" if task.count > 1 else ""
        self.set_status(f"**{what}**{batch} {problem_name(r.start, r.goal)} {r.representation}/{r.metric}: "
                        f"{progress.elapsed:.1f}/{r.budget:.1f} s, {best}, {progress.iterations} iterations")

    def _start_curve(self, task: Task) -> None:
        r = task.request
        red, green, blue = METRIC_COLORS[r.metric]
        plot = self.panel.anytime
        with self.server.atomic():
            plot.series = ({"label": "time (s)"}, {"label": f"best cost ({r.metric})",
                                                   "stroke": f"rgb({red},{green},{blue})", "width": 2,
                                                   "spanGaps": True})
            plot.data = self.tracker.curve()
        self.panel.anytime_note.content = (f"{problem_name(r.start, r.goal)} {r.representation}/{r.metric}: no "
                                           "solution yet.")

    def _update_curve(self, task: Task, stage: str) -> None:
        with self._lock:
            t, c = self.tracker.curve()
            first, n, shown = self.tracker.first_solution, len(self.tracker.costs), self.tracker.shown_cost
            drawn = self.tracker.paths_drawn
            spark = sparkline(self.tracker.costs)
        self.panel.anytime.data = (t, c)
        r = task.request
        if n == 0:
            text = f"{problem_name(r.start, r.goal)} {r.representation}/{r.metric}: no solution yet."
        else:
            text = (f"{problem_name(r.start, r.goal)} {r.representation}/{r.metric}: first solution at {first:.2f} s; "
                    f"best "
                    f"{float(c[-1]):.3f} at {float(t[-1]):.2f} s"
                    + (f"; path on screen {shown:.3f}" if drawn else "") + f" `{spark}`")
        if self.panel.anytime_note.content != text:
            self.panel.anytime_note.content = text

    def _on_finish(self, task: Task, result) -> None:
        r = task.request
        name = f"{problem_name(r.start, r.goal)} {r.representation}/{r.metric}"
        if result.cancelled:
            self.set_status(f"Cancelled {name}.")
            return
        if not result.ok:
            self._failed = True
            self.error(f"{name}: {result.error}")
            return
        out = result.motion
        if not out.success:
            self._failed = True
            self.error(f"{name}: {out.message}")
            return
        with self._lock:
            taken = {m.label for m in self.motions}
            while True:
                index = self._next_index
                self._next_index += 1
                label = make_label(index, r.start, r.goal, r.representation, r.metric)
                if label not in taken:
                    break
        motion = replace(out, label=label)
        self.overlays.clear_preview()
        self.add_motion(motion)
        self._mark_drawn()
        if not self._final_drawn:
            self._final_drawn = True
            self.measurements["click_to_first_final_path_s"] = time.monotonic() - self._clicked_at
        for note in motion.notes:
            self.notify("Note", f"{name}: {note}", "yellow")
        d = motion.duration
        self.set_status(f"Done {name}: L Euclid. {motion.lengths['euclidean']:.3f}, L kinetic "
                        f"{motion.lengths['kinetic']:.3f}" + ("" if d is None else f", duration {d:.2f} s"))

    def _mark_drawn(self) -> None:
        """Record the time from the Plan click to the first path on screen (the raw preview or a finished motion)."""
        if not self._first_drawn:
            self._first_drawn = True
            self.measurements["click_to_first_path_s"] = time.monotonic() - self._clicked_at

    def _on_idle(self, cancelled: bool) -> None:
        self.overlays.clear_preview()
        self.panel.set_busy(False)
        # full only when every job of the batch gave a motion; a failed or cancelled plan resets the bar
        self.panel.progress.value = 0.0 if cancelled or self._failed else 100.0

    # -------------------------------------------------------------------------------------------- motions
    def add_motion(self, motion: Motion, select: bool = True) -> None:
        """Keep a finished motion: overlays, table row, visibility toggle, playback entry."""
        with self.robot_lock:
            drawing = prepare_drawing(self.ws, motion)
        with self._lock:
            while len(self.motions) >= MAX_RESULTS:
                old = self.motions[0]
                self.notify("Results", f"keeping at most {MAX_RESULTS} motions: dropped {old.label}", "yellow")
                self._remove(old.label)
            view = View(motion.metric, shade=free_shade(list(self.views.values()), motion.metric))
            self.motions.append(motion)
            self.views[motion.label] = view
            self.drawings[motion.label] = drawing
            self.overlays.add(motion, drawing, view)
            self.panel.add_motion(motion, view)
            self.panel.table.content = table_html(self.motions, self.views)
            self._update_legend()
            labels = [m.label for m in self.motions]
        if select:
            self.panel.set_motion_options(labels, motion.label)
            self.select_playback(motion.label)
        else:
            self.panel.set_motion_options(labels, self.selected)

    def _remove(self, label: str) -> None:
        self.motions = [m for m in self.motions if m.label != label]
        self.views.pop(label, None)
        self.drawings.pop(label, None)
        self.overlays.remove(label)
        self.panel.remove_motion(label)
        self._update_legend()

    def _update_legend(self) -> None:
        with self._lock:
            entries = [(m.label, title(m), self.views[m.label].color, self.views[m.label].visible)
                       for m in self.motions]
        self.panel.legend.content = legend_html(entries)

    def clear(self, client: viser.ClientHandle | None = None) -> None:
        with self._lock:
            for m in list(self.motions):
                self._remove(m.label)
            self.panel.table.content = table_html(self.motions, self.views)
        self.selected = None
        self.playback.load(None)
        self.panel.set_motion_options([], None)
        self.update_plots()
        self.overlays.show_ghosts(None, 0)
        self.show_endpoints()

    def set_visible(self, label: str, visible: bool) -> None:
        with self._lock:
            if label in self.views:
                self.views[label].visible = visible
            self.overlays.set_visible(label, visible)
            self.panel.table.content = table_html(self.motions, self.views)
            self._update_legend()

    def motion(self, label: str | None) -> Motion | None:
        with self._lock:
            return next((m for m in self.motions if m.label == label), None)

    def select_playback(self, label: str | None) -> None:
        motion = self.motion(label)
        if motion is None:
            if label not in (None, NO_MOTION):
                raise WorkbenchError(f"no motion {label!r}")
            return
        if label == self.selected and self.playback.timeline is self.drawings[label].timeline:
            return
        self.selected = label
        timeline = self.drawings[label].timeline
        self.playback.pause()
        self.playback.load(timeline)
        self.panel.set_duration(timeline.duration)
        if self.panel.play_motion.value != label:
            self.panel.play_motion.value = label
        self.update_ghosts()
        self.update_play_status()
        self.update_plots()

    # ---------------------------------------------------------------------------------------------- plots
    def update_plots(self) -> None:
        """The Plots tab for the selected motion: joint positions, velocities and accelerations against their limits
        per arm (bottleneck marked), and the book's height and tilt over time."""
        motion = self.motion(self.selected)
        panel = self.panel
        if motion is None or motion.trajectory is None:
            panel.plot_note.content = ("Select a motion (Playback tab) to plot its retimed trajectory."
                                       if motion is None
                                       else f"{motion.label} has no retimed trajectory (retiming failed): "
                                            "nothing to plot.")
            with self.server.atomic():
                for kind, side_plots in panel.limit_plots.items():
                    for plot in side_plots.values():
                        plot.data = plots.empty_limit_data(kind)
                for plot in panel.book_plots.values():
                    plot.data = (np.array([0.0, 1.0]), np.array([np.nan, np.nan]))
            return
        figures = {kind: plots.limit_figures(motion, self.ws.robot.limits, kind) for kind in plots.KINDS}
        book = plots.book_figures(self.drawings[motion.label].timeline)
        with self.server.atomic():
            for kind, figs in figures.items():
                for fig, plot in zip(figs, panel.limit_plots[kind].values(), strict=True):
                    plot.series = fig.series
                    plot.data = fig.data
                    plot.title = fig.title
            for fig, plot in zip(book, panel.book_plots.values(), strict=True):
                plot.series = fig.series
                plot.data = fig.data
                plot.title = fig.title
        lines = [f"**{motion.label}** ({title(motion)})"]
        lines += ["; ".join(f.summary for f in figs) for figs in figures.values()]
        lines.append("; ".join(f.summary for f in book))
        panel.plot_note.content = "  \n".join(lines)

    def download_csv(self, client: viser.ClientHandle | None = None) -> tuple[str, bytes] | None:
        """Offer the selected motion's retimed trajectory as CSV (to `client`; kept in `last_download`)."""
        motion = self.motion(self.selected)
        if motion is None:
            raise WorkbenchError("no motion selected: plan one, or pick one in the Playback tab")
        if motion.trajectory is None:
            raise WorkbenchError(f"{motion.label} has no retimed trajectory (retiming failed): no CSV to download")
        name, data = plots.trajectory_csv(motion)
        self.last_download = (name, data)
        if client is not None:
            client.send_file_download(name, data)
        self.notify("CSV", f"{name}: {len(data) / 1e6:.1f} MB, {len(motion.trajectory.t)} samples", "green",
                    client)
        return name, data

    # --------------------------------------------------------------------------------------------- camera
    def camera_preset(self, name: str, client: viser.ClientHandle | None = None) -> None:
        """Move the camera of `client` (every browser when the event came from Python) to a preset view."""
        if name not in CAMERA_PRESETS:
            raise WorkbenchError(f"no camera preset {str(name)[:20]!r}: pick one of {', '.join(CAMERA_PRESETS)}")
        position, look_at = CAMERA_PRESETS[name]
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            with contextlib.suppress(Exception), c.atomic():  # a browser that just left
                c.camera.up_direction = (0.0, 0.0, 1.0)
                c.camera.position = position
                c.camera.look_at = look_at
        self.camera = name

    def update_ghosts(self) -> None:
        motion = self.motion(self.selected)
        on = self.panel.show_ghosts.value and motion is not None
        self.overlays.set_layer("ghosts", on)
        if on:
            self.overlays.show_ghosts(self.drawings[motion.label].timeline, int(self.panel.ghost_count.value),
                                      self.views[motion.label].color, self.ws.scene.book_size)

    def _on_playback_time(self, t: float) -> None:
        self.panel.time.value = round(t, 2)
        self.update_play_status()

    def update_play_status(self) -> None:
        pb, motion = self.playback, self.motion(self.selected)
        if pb.timeline is None or motion is None:
            self.panel.play_status.content = "No motion selected."
            return
        kind = "retimed trajectory" if motion.trajectory is not None else "geometric path, constant joint speed"
        state = "playing" if pb.playing else "paused"
        self.panel.play_status.content = (f"{title(motion)}: t = {pb.time:.2f} / {pb.timeline.duration:.2f} s, "
                                          f"{state} ({kind})")

    def toggle_playback(self) -> None:
        """Play when paused, pause when playing (the Play / Pause button; Space while it has the focus)."""
        if self.playback.playing:
            self.playback.pause()
        else:
            self.playback.play()
        self.update_play_status()

    def problem_changed(self, client: viser.ClientHandle | None = None) -> None:
        """Start or Goal changed: a compartment is remembered as the place a new dragged pose starts from; choosing
        the dragged pose shows the gizmo there and resolves it."""
        start, goal = self.panel.start.value, self.panel.goal.value
        for what, value in (("start", start), ("goal", goal)):
            if value in self.ws.scene.compartments:
                self._last_compartment[what] = value
            elif value == CUSTOM and self.custom_pose[what] is None:
                pose = self.ws.scene.compartments[self._last_compartment[what]].book_pose
                self._submit_pose(what, np.array(pose, dtype=float))
        self.view.mark_problem(start, goal)
        dragged = self.dragged_endpoint()
        self.view.place_gizmo(None if dragged is None else self.custom_pose[dragged])
        self.panel.show_refusals()
        if start == goal:
            self.set_status("Start and goal are the same compartment: pick two different ones."
                            if start in self.ws.scene.compartments else
                            f"Start and goal cannot both be {start!r}: pick a compartment for one of them.")
        self.playback.pause()
        self.show_endpoints()

    # ------------------------------------------------------------------------------------- custom endpoints
    def dragged_endpoint(self) -> str | None:
        """Which endpoint the gizmo drags: 'goal' when Goal is the dragged pose, else 'start' when Start is, else
        None (the gizmo is hidden)."""
        if self.panel.goal.value == CUSTOM:
            return "goal"
        return "start" if self.panel.start.value == CUSTOM else None

    def drag_pose(self, position: np.ndarray, wxyz: np.ndarray) -> None:
        """The gizmo moved (any drag phase): the book follows it, amber while the pose is resolved off this thread
        (only the latest pose of a drag is resolved)."""
        what = self.dragged_endpoint()
        if what is not None:
            self._submit_pose(what, pose_matrix(position, wxyz))

    def set_custom_pose(self, what: str, pose: np.ndarray) -> None:
        """Set the dragged pose (4x4 world) of `what` ('start' or 'goal') from Python, as a drag would, and move the
        gizmo there."""
        if what not in ("start", "goal"):
            raise WorkbenchError(f"a custom endpoint is 'start' or 'goal', not {what!r}")
        self._submit_pose(what, np.array(pose, dtype=float))
        if self.dragged_endpoint() == what:
            self.view.place_gizmo(self.custom_pose[what])

    def _submit_pose(self, what: str, pose: np.ndarray) -> None:
        with self._lock:
            self.custom_pose[what] = pose
            self.pose_checks[what] = None
        if self.dragged_endpoint() == what:
            self.view.show_book(pose, RESOLVING_COLOR)
            show_pose_status(self.panel.pose_status, f"{what} pose {describe_pose(pose)}: resolving…", None)
        self.resolver.submit(what, pose)

    def _resolve_pose(self, what: str, pose: np.ndarray) -> PoseCheck:
        with self.robot_lock:
            return check_pose(self.ws, pose, what)

    def _on_pose_checked(self, check: PoseCheck) -> None:
        """The resolver's verdict on the latest pose of `check.what` (the resolver's thread)."""
        with self._lock:
            current = self.custom_pose[check.what]
            if current is None or not np.array_equal(current, check.pose):
                return  # the endpoint moved on (a newer pose, or set back to a compartment)
            self.pose_checks[check.what] = check
        if self.dragged_endpoint() == check.what:
            self._show_custom(check)
        self.panel.show_refusals()

    def _show_custom(self, check: PoseCheck) -> None:
        where = describe_pose(check.pose)
        if check.ok:
            onto = RESOLVED_ON[self.panel.representation.value]
            self.view.show(check.q, check.pose, REACHABLE_COLOR)
            show_pose_status(self.panel.pose_status, f"{check.what} pose {where}: reachable and collision-free, "
                                                     f"resolved {onto}", True)
        else:
            self.view.show_book(check.pose, UNREACHABLE_COLOR)
            show_pose_status(self.panel.pose_status, f"{check.what} pose {where}: {check.reason}", False)

    def wait_resolved(self, timeout: float | None = None) -> bool:
        """Block until the dragged poses submitted so far are resolved and shown; False on timeout."""
        return self.resolver.wait_idle(timeout)

    def endpoint_refusals(self) -> dict[str, str]:
        """Refusals of the custom endpoints, keyed 'start' / 'goal': a dragged pose without a configuration (its
        reason), 'here' before 'Plan from here' took a configuration."""
        out = {}
        with self._lock:
            for what in ("start", "goal"):
                value = self.panel.start.value if what == "start" else self.panel.goal.value
                check = self.pose_checks[what]
                if value == CUSTOM and check is not None and not check.ok:
                    out[what] = f"the dragged {what} pose has no configuration: {check.reason}"
            if self.panel.start.value == HERE and self.here_q is None:
                out["start"] = ("no configuration taken from playback yet: pick a motion, move the time slider and "
                                "press 'Plan from here' (Playback tab)")
        return out

    def endpoint(self, what: str, value: str) -> str | np.ndarray:
        """The PlanRequest endpoint of a Start/Goal choice: a compartment's name, the dragged book pose (4, 4) or
        the configuration taken from playback (14,)."""
        with self._lock:
            if value == CUSTOM:
                pose = self.custom_pose[what]
                if pose is None:
                    raise WorkbenchError(f"no {what} pose dragged yet: move the book's gizmo")
                return pose.copy()
            if value == HERE:
                if self.here_q is None:
                    raise WorkbenchError("no configuration taken from playback yet: press 'Plan from here'")
                return self.here_q.copy()
        return value

    def plan_from_here(self, client: viser.ClientHandle | None = None) -> np.ndarray:
        """Take the configuration at the playback time slider as the next start (Start becomes 'here'); return it
        (14,). The retimed trajectory interpolates between waypoints, so its sample is put back on Q
        (`goals.configuration_on_q`); WorkbenchError when no motion is selected or that configuration is not a
        valid start (in collision within the planning margin)."""
        motion = self.motion(self.selected)
        timeline = self.playback.timeline
        if motion is None or timeline is None:
            raise WorkbenchError("no motion to take a configuration from: plan one and select it in the Playback tab")
        self.playback.pause()
        t = float(self.playback.time)
        with self.robot_lock:
            q = configuration_on_q(self.ws, timeline.q[timeline.index(t)])
        with self._lock:
            self.here_q = q
            self.here_source = f"t = {t:.2f} s of {motion.label}"
        if self.panel.start.value != HERE:
            self.panel.start.value = HERE  # runs problem_changed: the arms show the new start
        else:
            self.problem_changed(client)
        self.set_status(f"Start: the configuration at {self.here_source} ('{HERE}'); pick a goal and press **Plan**.")
        return q

    def show_endpoints(self) -> None:
        """Pose the arms at the chosen start (a compartment's configuration, the configuration from playback), or
        at the dragged pose when Start or Goal is one (green when it resolved, red with the book alone when not)."""
        dragged = self.dragged_endpoint()
        if dragged is not None:
            with self._lock:
                pose, check = self.custom_pose[dragged], self.pose_checks[dragged]
            if check is not None:
                self._show_custom(check)
                return
            if pose is not None:
                self.view.show_book(pose, RESOLVING_COLOR)
            return
        show_pose_status(self.panel.pose_status, None, None)
        start = self.panel.start.value
        if start == HERE:
            with self._lock:
                q = self.here_q
            if q is not None:
                with self.robot_lock:
                    pose = self.ws.robot.book_pose(q)
                self.view.show(q, pose, BOOK_COLOR)
            return
        compartment = self.ws.scene.compartments.get(start)
        if compartment is None:
            raise WorkbenchError(f"no compartment {str(start)[:20]!r}: pick one of "
                                 f"{', '.join(self.ws.scene.compartments)}")
        q = compartment.q
        if q is None:
            raise WorkbenchError(f"compartment {start} has no resolved configuration: run "
                                 "`workbench scene resolve`")
        with self.robot_lock:
            pose = self.ws.robot.book_pose(q)
        self.view.show(q, pose, BOOK_COLOR)

    # ------------------------------------------------------------------------------------------- sessions
    def saved_sessions(self) -> list[str]:
        return sessions.list_sessions(self.sessions_dir)

    def session_results(self) -> list:
        with self._lock:
            return [result_of(m) for m in self.motions]

    def export(self, client: viser.ClientHandle | None = None) -> sessions.ExportResult | None:
        """Save the session (files, recording, HTML replay) and offer it as a download."""
        name = self.panel.session_name.value.strip()
        try:
            check_name(name)
        except SessionError as exc:
            self.panel.show_export_refusal(str(exc))
            raise
        if not self._export_lock.acquire(blocking=False):
            self.notify("Export", "an export is already running", "yellow", client)
            return None
        try:
            with self._lock:
                motions, drawings, views = list(self.motions), dict(self.drawings), dict(self.views)
            if not motions:
                self.panel.show_export_refusal("nothing to export: plan a motion first")
                raise SessionError("nothing to export: plan a motion first")
            self.set_status(f"Exporting {name}…")
            try:
                result = sessions.export_session(self.ws, self.model, motions, drawings, views, self.sessions_dir,
                                                 name, test_lighting=self.test_lighting)
            except SessionError as exc:  # e.g. a motion to or from a dragged pose: sessions hold compartments only
                self.panel.show_export_refusal(str(exc))
                raise
            self.panel.show_export_refusal(None)
            self.last_export = result
            self.panel.refresh_sessions(select=name)
            self.set_status(f"Exported **{name}** to `{result.json_path.parent}` ({len(motions)} motions, "
                            f"recording and HTML replay) in {result.seconds:.1f} s.")
            self.notify("Exported", f"{result.json_path.parent}", "green", client)
            if client is not None:
                client.send_file_download(result.zip_name, result.zip_bytes)
            return result
        finally:
            self._export_lock.release()

    def load_saved(self, name: str, client: viser.ClientHandle | None = None) -> bool:
        if name in (None, "", NO_MOTION):
            raise SessionError(f"no saved session selected (sessions live in {self.sessions_dir})")
        return self.load_path(sessions.session_json(self.sessions_dir, name), client)

    def load_upload(self, filename: str, content: bytes, client: viser.ClientHandle | None = None) -> bool:
        try:
            path = sessions.read_upload(filename, content, self.sessions_dir)
        except WorkbenchError as exc:
            self.error(f"cannot load the upload: {exc}", client)
            return False
        if not self.load_path(path, client):
            import shutil

            shutil.rmtree(path.parent, ignore_errors=True)  # an upload that does not load is not kept
            return False
        return True

    def load_path(self, json_path: Path, client: viser.ClientHandle | None = None) -> bool:
        """Replace the results with a saved session's. Errors become a notification and the status line."""
        if self.runner.busy:
            self.notify("Busy", "wait for the running plan (or Cancel it) before loading a session", "yellow",
                        client)
            return False
        try:
            with self.robot_lock:
                session, motions = sessions.load_motions(Path(json_path), self.ws)
        except WorkbenchError as exc:
            self.error(f"cannot load the session: {exc}", client)
            return False
        self.clear()
        for m in motions:
            self.add_motion(m, select=False)
        with self._lock:
            last = self.motions[-1].label if self.motions else None
        self.panel.set_problem(session.start, session.goal, session.representation, session.metric)
        if last is not None:
            self.select_playback(last)
        self.panel.session_name.value = session.name
        self.set_status(f"Loaded **{session.name}**: {len(motions)} motions.")
        self.notify("Loaded", f"{session.name}: {len(motions)} motions", "green", client)
        return True

    # ---------------------------------------------------------------------------------------------- close
    def close(self) -> None:
        self.runner.close()
        self.resolver.close()
        self.playback.close()
