"""The GUI panel: every control, and callbacks that hand the work to the App (controller). Nothing here plans.

Each callback is wrapped so that an exception becomes a notification and a status line, never a dead server.
Callbacks run on viser's thread pool (browser events) or in the calling thread (a handle's value set from Python,
with `event.client` None), so they only read the controls and call one App method.
"""

from __future__ import annotations

import html
import time
import traceback
from collections.abc import Callable

import numpy as np
import viser

from workbench.errors import WorkbenchError
from workbench.geometry.names import METRICS, REPRESENTATIONS

from . import inputs, plots
from .goals import CUSTOM, HERE
from .motions import METRIC_COLORS, title

NO_MOTION = "(none)"


class Panel:
    def __init__(self, server: viser.ViserServer, app) -> None:
        self.server, self.app = server, app
        gui = server.gui
        gui.configure_theme(control_width="large", show_share_button=False)
        gui.set_panel_label("Induced-metric workbench")
        self.progress = gui.add_progress_bar(0.0, animated=False, color="blue")
        self.status = gui.add_markdown("Ready. Pick a problem and press **Plan**.")
        self.legend = gui.add_html(legend_html([]))
        tabs = gui.add_tab_group()
        self.tabs = tabs
        with tabs.add_tab("Plan", icon=viser.Icon.ROUTE):
            names = tuple(app.ws.scene.compartments)
            self.compartments = names
            self.start = gui.add_dropdown("Start", (*names, CUSTOM, HERE), initial_value=names[0],
                                          hint=f"a compartment; {CUSTOM!r}: drag the book's gizmo; {HERE!r}: the "
                                               "configuration 'Plan from here' took from playback")
            self.start_refusal = _refusal_box(gui)
            self.goal = gui.add_dropdown("Goal", (*names, CUSTOM), initial_value=names[-1],
                                         hint=f"a compartment, or {CUSTOM!r}: drag the book's gizmo")
            self.goal_refusal = _refusal_box(gui)
            self.pose_status = gui.add_html("", visible=False)
            self.representation = gui.add_dropdown("Representation", REPRESENTATIONS,
                                                   initial_value="explicit")
            self.metric = gui.add_dropdown("Metric", METRICS, initial_value="euclidean",
                                           hint="flat is the identity in the explicit chart's parameters u "
                                                "(explicit representation only)")
            self.metric_refusal = _refusal_box(gui)
            self.budget = gui.add_text("Budget (s)", "5", hint=f"planning time in seconds, "
                                       f"{inputs.BUDGET_MIN:g} to {inputs.BUDGET_MAX:g} (a point for decimals)")
            self.budget_refusal = _refusal_box(gui)
            self.seed = gui.add_text("Seed", "0", hint="a whole number in [0, 2^31 - 1]")
            self.seed_refusal = _refusal_box(gui)
            self.smoothing = gui.add_checkbox("Smoothing", False, hint="convex-relaxation smoother after planning")
            self.plan_button = gui.add_button("Plan", color="blue", icon=viser.Icon.PLAYER_PLAY)
            self.compare_button = gui.add_button("Compare metrics", icon=viser.Icon.CHART_LINE,
                                                 hint="plan every metric for this problem and overlay them")
            self.cancel_button = gui.add_button("Cancel", color="red", icon=viser.Icon.PLAYER_STOP, disabled=True)
            self.anytime = gui.add_uplot(
                (np.array([0.0, 0.0]), np.array([np.nan, np.nan])),
                ({"label": "time (s)"}, {"label": "best cost", "stroke": "rgb(35,105,225)", "width": 2,
                                         "spanGaps": True}),
                title="Anytime: best cost against planning time", aspect=2.0,
                scales={"x": {"time": False}}, legend={"show": False})
            self.anytime_note = gui.add_markdown("No plan yet.")
            self.table = gui.add_html(app.table_html())
        with tabs.add_tab("Show", icon=viser.Icon.EYE):
            self.show_paths = gui.add_checkbox("Book paths", True)
            self.show_ellipsoids = gui.add_checkbox("Velocity ellipsoids", True,
                                                    hint="the book's velocity ellipsoid under the induced metric")
            self.show_ghosts = gui.add_checkbox("Ghost arms", False, hint="arms at intermediate configurations of "
                                                                          "the motion selected for playback")
            self.ghost_count = gui.add_slider("Ghosts", 1, 8, 1, 4)
            legend = " ".join(f"<span style='color:rgb{c}'>■</span> {m}" for m, c in METRIC_COLORS.items())
            gui.add_html(f"<div style='font-size:0.8em'>{legend} (each further motion of a metric: a new "
                         "shade)</div>")
            self.camera = gui.add_button_group("Camera", CAMERA_PRESETS)
            self.low_graphics = gui.add_checkbox(
                "Low graphics", bool(getattr(app, "test_lighting", False)),
                hint="no shadows, no environment map, an ambient light: for software WebGL (no GPU); "
                     "serve --low-graphics starts with it")
            self.motions_folder = gui.add_folder("Motions")
            self.clear_button = gui.add_button("Clear results", icon=viser.Icon.TRASH)
        with tabs.add_tab("Playback", icon=viser.Icon.PLAYER_TRACK_NEXT):
            self.play_motion = gui.add_dropdown("Motion", (NO_MOTION,), initial_value=NO_MOTION)
            self.play_controls = gui.add_button_group("Playback", ("Play", "Pause", "Restart"))
            self.play_toggle = gui.add_button("Play / Pause", icon=viser.Icon.PLAYER_PAUSE,
                                              hint="Space toggles it while it has the keyboard focus")
            self.time = gui.add_slider("Time (s)", 0.0, 1.0, 0.01, 0.0)
            self.speed = gui.add_slider("Speed", 0.1, 4.0, 0.1, 1.0)
            self.loop = gui.add_checkbox("Loop", True)
            self.play_status = gui.add_markdown("No motion selected.")
            self.here_button = gui.add_button("Plan from here", icon=viser.Icon.ARROW_FORWARD_UP,
                                              hint="the configuration at the time slider becomes the next start")
        with tabs.add_tab("Plots", icon=viser.Icon.CHART_LINE):
            self.plot_note = gui.add_markdown("Select a motion (Playback tab) to plot its retimed trajectory.")
            self.limit_plots = {kind: {side: gui.add_uplot(
                plots.empty_limit_data(kind), plots.empty_limit_series(kind), title=f"{side} arm {kind}",
                aspect=1.6, scales={"x": {"time": False}}) for side in ("Left", "Right")} for kind in plots.KINDS}
            self.velocity_plots = self.limit_plots["velocity"]
            self.book_plots = {what: gui.add_uplot(
                (np.array([0.0, 1.0]), np.array([np.nan, np.nan])), ({"label": "t (s)"}, {"label": what}),
                title=f"Book {what}", aspect=2.0, scales={"x": {"time": False}}, legend={"show": False})
                for what in ("height", "tilt")}
            self.csv_button = gui.add_button("Download trajectory CSV", icon=viser.Icon.DOWNLOAD,
                                             hint="the selected motion's retimed 1 kHz trajectory: t, q, dq, ddq")
        with tabs.add_tab("Session", icon=viser.Icon.DEVICE_FLOPPY):
            self.session_name = gui.add_text("Session name", time.strftime("session-%Y%m%d-%H%M%S"))
            self.export_button = gui.add_button("Export", icon=viser.Icon.DOWNLOAD,
                                                hint="save under sessions/, record a replay, download a ZIP")
            self.export_refusal = _refusal_box(gui)
            self.saved = gui.add_dropdown("Saved sessions", (NO_MOTION,), initial_value=NO_MOTION)
            self.refresh_button = gui.add_button("Refresh list", icon=viser.Icon.REFRESH)
            self.load_button = gui.add_button("Load", icon=viser.Icon.FOLDER_OPEN)
            self.upload = gui.add_upload_button("Upload session (.zip)", icon=viser.Icon.UPLOAD, mime_type=".zip")
        self.visibility: dict[str, viser.GuiCheckboxHandle] = {}
        self._wire()

    # ----------------------------------------------------------------------------------------------- wiring
    def _guard(self, fn: Callable[[viser.GuiEvent], None]) -> Callable[[viser.GuiEvent], None]:
        def handler(event: viser.GuiEvent) -> None:
            try:
                fn(event)
            except WorkbenchError as exc:
                self.app.error(str(exc), event.client)
            except Exception as exc:
                traceback.print_exc()
                self.app.error(f"internal error: {type(exc).__name__}: {exc}", event.client)
        return handler

    def _wire(self) -> None:
        app, g = self.app, self._guard
        self.plan_button.on_click(g(lambda e: app.plan(e.client)))
        self.compare_button.on_click(g(lambda e: app.compare(e.client)))
        self.cancel_button.on_click(g(lambda e: app.cancel(e.client)))
        self.representation.on_update(g(self._on_representation))
        self.metric.on_update(g(lambda e: self.show_refusals()))
        self.budget.on_update(g(lambda e: self.show_refusals()))
        self.seed.on_update(g(lambda e: self.show_refusals()))
        self.start.on_update(g(lambda e: app.problem_changed(e.client)))
        self.goal.on_update(g(lambda e: app.problem_changed(e.client)))
        self.camera.on_click(g(lambda e: app.camera_preset(self.camera.value, e.client)))
        self.low_graphics.on_update(g(lambda e: app.view.set_low_graphics(bool(self.low_graphics.value))))
        self.csv_button.on_click(g(lambda e: app.download_csv(e.client)))
        self.show_paths.on_update(g(lambda e: app.overlays.set_layer("paths", self.show_paths.value)))
        self.show_ellipsoids.on_update(g(lambda e: app.overlays.set_layer("ellipsoids",
                                                                         self.show_ellipsoids.value)))
        self.show_ghosts.on_update(g(lambda e: app.update_ghosts()))
        self.ghost_count.on_update(g(lambda e: app.update_ghosts()))
        self.clear_button.on_click(g(lambda e: app.clear(e.client)))
        self.play_motion.on_update(g(lambda e: app.select_playback(self.play_motion.value)))
        self.play_controls.on_click(g(self._on_play_controls))
        self.play_toggle.on_click(g(lambda e: app.toggle_playback()))
        self.here_button.on_click(g(lambda e: app.plan_from_here(e.client)))
        app.view.gizmo.on_update(g(lambda e: app.drag_pose(e.target.position, e.target.wxyz)))
        self.time.on_update(g(self._on_time))
        self.speed.on_update(g(lambda e: setattr(app.playback, "speed", float(self.speed.value))))
        self.loop.on_update(g(lambda e: setattr(app.playback, "loop", bool(self.loop.value))))
        self.export_button.on_click(g(lambda e: app.export(e.client)))
        self.refresh_button.on_click(g(lambda e: self.refresh_sessions()))
        self.load_button.on_click(g(lambda e: app.load_saved(self.saved.value, e.client)))
        self.upload.on_upload(g(lambda e: app.load_upload(e.target.value.name, e.target.value.content, e.client)))

    def _on_representation(self, event: viser.GuiEvent) -> None:
        self.show_refusals()  # flat with implicit is refused next to the metric, never rewritten

    def _on_play_controls(self, event: viser.GuiEvent) -> None:
        choice = self.play_controls.value
        pb = self.app.playback
        if choice == "Play":
            pb.play()
        elif choice == "Pause":
            pb.pause()
        else:
            pb.seek(0.0)
            pb.play()
        self.app.update_play_status()

    def _on_time(self, event: viser.GuiEvent) -> None:
        pb = self.app.playback
        if pb.in_playback_thread():
            return
        pb.seek(float(self.time.value))
        self.app.update_play_status()

    # ------------------------------------------------------------------------------------------- read/update
    def fields(self) -> dict:
        return {"start": self.start.value, "goal": self.goal.value, "representation": self.representation.value,
                "metric": self.metric.value, "budget": self.budget.value, "seed": self.seed.value}

    def show_refusals(self) -> dict[str, str]:
        """Show each field's refusal next to its control (hidden when the field is fine); return them."""
        refusals = inputs.field_refusals(self.fields(), self.compartments, (CUSTOM, HERE), (CUSTOM,))
        endpoints = self.app.endpoint_refusals()
        for key, reason in endpoints.items():
            refusals.setdefault(key, reason)
        for key, box in (("start", self.start_refusal), ("goal", self.goal_refusal), ("metric", self.metric_refusal),
                         ("budget", self.budget_refusal), ("seed", self.seed_refusal)):
            reason = refusals.get(key)
            dragged = key in endpoints and reason == endpoints[key] and self.fields()[key] == CUSTOM
            _show_refusal(box, None if dragged else reason)  # a dragged pose's verdict is shown under Goal
        return refusals

    def problem(self) -> dict:
        """The chosen problem, checked (the server refuses bad browser values before they land; this also covers
        values set from Python): WorkbenchError with the first refusal otherwise, also shown next to its control.
        Nothing is rewritten: the fields keep what was typed."""
        refusals = self.show_refusals()
        for key in ("start", "goal", "representation", "metric", "budget", "seed"):
            if key in refusals:
                raise WorkbenchError(refusals[key])
        p = self.fields()
        return {**p, "budget": inputs.parse_budget(p["budget"]), "seed": inputs.parse_seed(p["seed"]),
                "smooth": bool(self.smoothing.value)}

    def set_problem(self, start: str, goal: str, representation: str, metric: str) -> None:
        self.start.value, self.goal.value = start, goal
        self.metric.value = metric
        self.representation.value = representation
        self.show_refusals()

    def show_export_refusal(self, reason: str | None) -> None:
        """Why Export refused (next to its button), or hide it (None)."""
        _show_refusal(self.export_refusal, reason)

    def set_busy(self, busy: bool) -> None:
        self.plan_button.disabled = busy
        self.compare_button.disabled = busy
        self.cancel_button.disabled = not busy
        self.load_button.disabled = busy
        self.here_button.disabled = busy

    def add_motion(self, motion, view) -> None:
        r, g, b = view.color
        with self.motions_folder:
            cb = self.server.gui.add_checkbox(f"{motion.label}", view.visible,
                                              hint=f"{title(motion)}; colour rgb({r},{g},{b})")
        cb.on_update(self._guard(lambda e, label=motion.label: self.app.set_visible(label, bool(e.target.value))))
        self.visibility[motion.label] = cb

    def remove_motion(self, label: str) -> None:
        cb = self.visibility.pop(label, None)
        if cb is not None:
            cb.remove()

    def set_motion_options(self, labels: list[str], selected: str | None) -> None:
        options = tuple(labels) or (NO_MOTION,)
        self.play_motion.options = options
        value = selected if selected in options else options[-1]
        if self.play_motion.value != value:
            self.play_motion.value = value

    def set_duration(self, duration: float) -> None:
        self.time.value = 0.0
        self.time.max = max(round(duration, 2), 0.01)

    def refresh_sessions(self, select: str | None = None) -> list[str]:
        names = self.app.saved_sessions()
        options = tuple(names) or (NO_MOTION,)
        self.saved.options = options
        self.saved.value = select if select in options else options[0]
        return names


CAMERA_PRESETS = ("Front", "Side", "Top")


def _refusal_box(gui):
    return gui.add_html("", visible=False)


def show_pose_status(box, text: str | None, ok: bool | None) -> None:
    """The dragged pose's verdict under the Goal control: green (reachable and collision-free, `ok` True), red with
    the reason (False), amber while it is being resolved (None); `text` None hides it."""
    if text is None:
        if box.visible:
            box.visible = False
        return
    color = {True: "#2f9e44", False: "#e03131", None: "#e8590c"}[ok]
    mark = {True: "✓", False: "✗", None: "…"}[ok]
    role = " role='alert'" if ok is False else " role='status'"
    content = (f"<div{role} style='color:{color};font-size:0.8em;margin:-4px 0 4px 0'>{mark} "
               f"{html.escape(text, quote=False)}</div>")
    if box.content != content:
        box.content = content
    if not box.visible:
        box.visible = True


def _show_refusal(box, reason: str | None) -> None:
    if reason is None:
        if box.visible:
            box.visible = False
        return
    content = ("<div role='alert' style='color:#e03131;font-size:0.8em;margin:-4px 0 4px 0'>⚠ "
               f"{html.escape(reason, quote=False)}</div>")
    if box.content != content:
        box.content = content
    if not box.visible:
        box.visible = True


def legend_html(entries: list[tuple[str, str, tuple[int, int, int], bool]]) -> str:
    """The on-screen legend: one line per motion (label, title, colour, visible)."""
    if not entries:
        return "<div style='font-size:0.75em;opacity:0.7;margin:2px 0 6px 0'>Legend: no motions yet.</div>"
    rows = []
    for label, name, (r, g, b), visible in entries:
        swatch = (f"<span style='display:inline-block;width:18px;height:4px;margin-right:4px;vertical-align:middle;"
                  f"background:rgb({r},{g},{b})'></span>")
        rows.append(f"<div style='opacity:{1.0 if visible else 0.4}'>{swatch}<b>{html.escape(label)}</b> "
                    f"{html.escape(name)}</div>")
    return "<div style='font-size:0.75em;margin:2px 0 6px 0'>" + "".join(rows) + "</div>"
