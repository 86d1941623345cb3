"""The live anytime display and the readable results of the web workbench (issue 15), on a real viser server
(port 0) driven from Python: the planner's paths drawn while it runs, the cost curve, the progress bar after a
failure, motion shades, labels, legend, best-per-column marks, camera presets, low graphics, the Plots tab and
the CSV download. Plans end at iteration caps; nothing here asserts on time."""

from __future__ import annotations

import csv
import io
import math
from dataclasses import replace

import numpy as np
import pytest
import viser

from workbench.app import plots
from workbench.app.live import MAX_POINTS, AnytimeTracker, sparkline
from workbench.app.motions import METRIC_COLORS, shade_color, table_html
from workbench.app.server import build_app
from workbench.app.worker import PipelineJob
from workbench.jobs import JobResult, Progress
from workbench.session import CSV_HEADER

SAFETY_BUDGET = "600"  # the panel's budget (text): a safety net, the plans end at their iteration cap


def _server() -> viser.ViserServer:
    return viser.ViserServer(host="127.0.0.1", port=0, verbose=False)


def _segment(ws, a: str, b: str, n: int = 6) -> list[list[float]]:
    """A joint path (n, 14) between two compartments' configurations, as a progress message carries it."""
    qa, qb = ws.scene.compartments[a].q, ws.scene.compartments[b].q
    return [list(qa + s * (qb - qa)) for s in np.linspace(0.0, 1.0, n)]


# ------------------------------------------------------------------------------------------------ tracker


def test_tracker_draws_each_better_path_once_and_keeps_the_curve():
    tr = AnytimeTracker()
    q1, q2, q3 = ([[float(i + k)] * 14 for i in range(4)] for k in range(3))
    assert tr.feed("planning", math.inf, 0.1, {}) is None and tr.times == []  # no solution yet: no point
    first = tr.feed("planning", 5.0, 0.2, {"best_q": q1})
    assert first is not None and first.kind == "anytime" and first.cost == 5.0 and first.q.shape == (4, 14)
    assert tr.feed("planning", 5.0, 0.3, {"best_q": q1}) is None  # the same list again: kept from before
    second = tr.feed("planning", 4.0, 0.4, {"best_q": q2})
    assert second is not None and second.cost == 4.0 and tr.shown_cost == 4.0
    # a later run's path that is not better than the one on screen is not drawn
    assert tr.feed("planning", 4.0, 0.5, {"best_q": q3, "run": 1}) is None
    # with the run's own cost of best_q, that cost decides
    q4 = [[0.5] * 14] * 3
    assert tr.feed("planning", 3.9, 0.6, {"best_q": q4, "best_q_cost": 4.5, "run": 1}) is None
    q5 = [[0.25] * 14] * 3
    assert tr.feed("planning", 3.9, 0.7, {"best_q": q5, "best_q_cost": 3.5, "run": 1}).cost == 3.5
    raw = tr.feed("postprocess", 3.5, 0.8, {"best_q": q5, "raw_q": q1})
    assert raw is not None and raw.kind == "raw"
    assert tr.times == [0.2, 0.3, 0.4, 0.5, 0.6, 0.7] and tr.costs == [5.0, 5.0, 4.0, 4.0, 3.9, 3.9]
    assert tr.first_solution == 0.2 and tr.paths_drawn == 4
    t, c = tr.curve()
    assert list(t) == tr.times and list(c) == tr.costs
    tr.reset()
    assert tr.times == [] and tr.shown_cost == math.inf and np.isnan(tr.curve()[1]).all()


def test_tracker_refuses_malformed_paths_and_thins_a_long_curve():
    tr = AnytimeTracker()
    assert tr.feed("planning", 2.0, 0.1, {"best_q": [[1.0] * 13] * 3}) is None  # not 14 joints
    assert tr.feed("planning", 2.0, 0.2, {"best_q": [[float("nan")] * 14] * 3}) is None
    assert tr.feed("planning", 2.0, 0.3, {"best_q": [[1.0] * 14]}) is None  # one configuration is no path
    for k in range(3 * MAX_POINTS):
        tr.feed("planning", 10.0 - k * 1e-3, 1.0 + k * 0.01, {})
    assert len(tr.times) <= MAX_POINTS + 1 and tr.times[0] == 0.1 and tr.times[-1] == pytest.approx(
        1.0 + (3 * MAX_POINTS - 1) * 0.01)
    assert np.all(np.diff(tr.times) > 0)
    assert sparkline([3.0, 2.0, 1.0]) == "█▅▁" and sparkline([]) == "" and sparkline([2.0, 2.0]) == "▁▁"


# ---------------------------------------------------------------------------------- scripted progress


class _ScriptedJob:
    """A job whose progress follows a script (one snapshot per poll of the runner), then fails like a planner
    that found nothing."""

    def __init__(self, snapshots, result):
        self.snapshots, self.result = list(snapshots), result
        self.progress = Progress()

    def start(self):
        return self

    def poll(self):
        if self.snapshots:
            self.progress = self.snapshots.pop(0)
            return None
        return self.result

    def wait(self, timeout=None):
        return self.result

    def cancel(self):
        pass

    def kill(self):
        pass


def test_anytime_paths_are_drawn_while_planning_and_the_bar_resets_after_a_failure(ws, tmp_path):
    path1 = _segment(ws, "M", "T", 6)
    path2 = _segment(ws, "M", "B", 5) + _segment(ws, "B", "T", 5)[1:]  # a longer detour: more book points
    snapshots = [Progress("planning", math.inf, 10, 0.1, {}),
                 Progress("planning", 6.0, 50, 0.2, {"best_q": path1, "run": 0}),
                 Progress("planning", 6.0, 90, 0.3, {"best_q": path1, "run": 0}),
                 Progress("planning", 5.0, 130, 0.4, {"best_q": path2, "run": 0})]
    drawn = []
    server = _server()
    app = build_app(server, ws, sessions_dir=tmp_path,
                    job_factory=lambda task: _ScriptedJob(snapshots, JobResult(False, error="no path found")))
    original = app.overlays.show_preview

    def spy(points, color, text=None):
        original(points, color, text)
        drawn.append((len(points), color, text, app.overlays.preview, app.panel.anytime.data[0].copy()))

    app.overlays.show_preview = spy
    try:
        p = app.panel
        p.start.value, p.goal.value, p.budget.value = "M", "T", SAFETY_BUDGET
        p.plan_button.value = True
        assert app.wait_idle(60)
        # each better path was drawn once, in the metric's colour, labelled with its cost; the curve grew
        assert [d[2] for d in drawn] == ["euclidean: best so far 6.000", "euclidean: best so far 5.000"]
        assert all(d[1] == METRIC_COLORS["euclidean"] for d in drawn)
        assert drawn[1][0] > drawn[0][0]  # the second path drawn is the detour
        assert drawn[0][3] is not drawn[1][3]  # a new line replaced the old one
        assert list(app.tracker.times) == [0.2, 0.3, 0.4] and app.tracker.costs == [6.0, 6.0, 5.0]
        t, c = p.anytime.data
        assert list(t) == [0.2, 0.3, 0.4] and list(c) == [6.0, 6.0, 5.0]
        assert "first solution at 0.20 s" in p.anytime_note.content and "best 5.000" in p.anytime_note.content
        assert "click_to_first_anytime_path_s" in app.measurements
        # the failed plan: an error, no motion, no preview left, and the progress bar back at 0
        assert app.notifications[-1][0] == "Error" and "no path found" in app.notifications[-1][1]
        assert app.motions == [] and app.overlays.preview is None and app.overlays.preview_label is None
        assert p.progress.value == 0.0 and not p.plan_button.disabled
    finally:
        app.close()
        server.stop()


# ---------------------------------------------------------------------------------------- real plans


def _capped(max_iterations: int):
    return lambda task: PipelineJob(replace(task.request, max_iterations=max_iterations), task.smooth)


@pytest.fixture(scope="module")
def planned(ws, tmp_path_factory):
    """M->T explicit/euclidean planned in a worker, capped at 2,000 iterations, with the drawn previews recorded."""
    server = _server()
    app = build_app(server, ws, sessions_dir=tmp_path_factory.mktemp("sessions"), job_factory=_capped(2000))
    events = []
    show, add = app.overlays.show_preview, app.overlays.add

    def spy_preview(points, color, text=None):
        show(points, color, text)
        events.append(("preview", text))

    def spy_add(motion, drawing, view):
        add(motion, drawing, view)
        events.append(("final", motion.label))

    app.overlays.show_preview, app.overlays.add = spy_preview, spy_add
    p = app.panel
    p.start.value, p.goal.value = "M", "T"
    p.budget.value, p.seed.value = SAFETY_BUDGET, "0"
    p.plan_button.value = True
    assert app.wait_idle(float(SAFETY_BUDGET)), "the plan did not finish"
    app.events = events
    yield app
    app.close()
    server.stop()


def test_the_planners_first_path_is_drawn_before_the_final_motion(planned):
    assert [m.label for m in planned.motions] == ["m1_MT_exp_euclidean"], planned.panel.status.content
    kinds = [e[0] for e in planned.events]
    assert kinds[0] == "preview" and kinds[-1] == "final" and kinds.count("final") == 1
    assert planned.events[0][1].startswith("euclidean: best so far")  # G-RRT*'s own path, before post-processing
    assert any(e[1].startswith("euclidean: raw path") for e in planned.events if e[0] == "preview")
    assert planned.overlays.preview is None and planned.overlays.preview_label is None
    t, c = planned.panel.anytime.data
    assert len(t) >= 1 and np.all(np.isfinite(c)) and np.all(np.diff(c) <= 1e-12)  # best cost never rises
    assert planned.panel.progress.value == 100.0


def test_motions_get_their_own_shade_label_legend_and_best_marks(planned):
    app = planned
    base = app.motions[0]
    assert app.views[base.label].color == METRIC_COLORS["euclidean"]
    longer = replace(base, label="m9_MT_exp_euclidean", lengths={k: v * 1.5 for k, v in base.lengths.items()})
    app.add_motion(longer)
    try:
        second = app.motion("m9_MT_exp_euclidean")
        view = app.views[second.label]
        assert view.shade == 1 and view.color == shade_color(METRIC_COLORS["euclidean"], 1)
        assert view.color != app.views[base.label].color
        line = app.overlays.handles(second.label)[0]
        assert tuple(line.colors.reshape(-1, 3)[0]) == view.color
        assert app.overlays.labels[second.label].text == second.label
        assert app.overlays.labels[base.label].text == base.label
        legend = app.panel.legend.content
        assert base.label in legend and second.label in legend and "rgb({},{},{})".format(*view.color) in legend
        # the shorter motion's lengths carry the best mark, the longer one's do not
        table = app.panel.table.content
        assert f"<b>{base.lengths['euclidean']:.3f} ★</b>" in table
        assert f"{second.lengths['euclidean']:.3f} ★" not in table
        app.panel.visibility[second.label].value = False
        assert not app.overlays.labels[second.label].visible and "opacity:0.4" in app.panel.legend.content
    finally:
        app.panel.visibility[longer.label].value = True
        with app._lock:
            app._remove(longer.label)
    assert longer.label not in app.overlays.labels and longer.label not in app.panel.legend.content
    one = table_html([base], app.views)
    assert "★</b>" not in one  # a single motion has nothing to be best against


def test_plots_tab_shows_velocities_against_limits_with_the_bottleneck(planned, ws):
    app = planned
    app.select_playback(app.motions[0].label)
    m = app.motions[0]
    dq = m.trajectory.dq
    for side, arm in (("Left", slice(0, 7)), ("Right", slice(7, 14))):
        plot = app.panel.velocity_plots[side]
        t, *series, limit = plot.data
        assert len(series) == 7 and np.all(limit == 1.0) and t[0] == 0.0 and t[-1] == pytest.approx(m.duration)
        ratios = np.abs(dq[:, arm]) / ws.robot.limits.dq_max[arm]
        joint = int(np.argmax(ratios.max(axis=0)))
        assert 0.2 < ratios.max() <= 1.0 + 1e-6  # retimed within the limits, and not crawling
        marked = [k for k, s in enumerate(plot.series[1:8]) if "bottleneck" in s["label"]]
        assert marked == [joint]
        assert [s["width"] for s in plot.series[1:8]] == [3.0 if k == joint else 1.0 for k in range(7)]
        assert f"J{joint + 1}" in plot.title
        assert np.max(np.array(series)) == pytest.approx(ratios.max(), rel=0.05)
    assert "bottleneck" in app.panel.plot_note.content


def test_plots_tab_shows_positions_and_accelerations_against_limits_and_the_book(planned, ws):
    app = planned
    app.select_playback(app.motions[0].label)
    m = app.motions[0]
    lim = ws.robot.limits
    traj = m.trajectory
    for side, arm in (("Left", slice(0, 7)), ("Right", slice(7, 14))):
        plot = app.panel.limit_plots["position"][side]
        t, *series, upper, lower = plot.data
        assert len(series) == 7 and np.all(upper == 1.0) and np.all(lower == -1.0)
        ratios = (traj.q[:, arm] - 0.5 * (lim.q_hi[arm] + lim.q_lo[arm])) / (0.5 * (lim.q_hi[arm] - lim.q_lo[arm]))
        assert np.all(np.abs(ratios) <= 1.0)  # within the joint ranges
        joint = int(np.argmax(np.abs(ratios).max(axis=0)))
        assert [k for k, s in enumerate(plot.series[1:8]) if "bottleneck" in s["label"]] == [joint]
        assert np.max(np.abs(np.array(series))) == pytest.approx(np.abs(ratios).max(), rel=0.05)

        plot = app.panel.limit_plots["acceleration"][side]
        t, *series, limit = plot.data
        assert len(series) == 7 and np.all(limit == 1.0) and t[-1] == pytest.approx(m.duration)
        ratios = np.abs(traj.ddq[:, arm]) / lim.ddq_max[arm]
        assert 0.05 < ratios.max() <= 1.0 + 1e-6
        marked = [k for k, s in enumerate(plot.series[1:8]) if "bottleneck" in s["label"]]
        assert len(marked) == 1 and f"J{marked[0] + 1}" in plot.title
    timeline = app.drawings[m.label].timeline
    t, z = app.panel.book_plots["height"].data
    assert z[0] == pytest.approx(ws.scene.compartments[m.start].book_pose[2, 3], abs=1e-6)
    assert z[-1] == pytest.approx(ws.scene.compartments[m.goal].book_pose[2, 3], abs=1e-6)
    assert t[-1] == pytest.approx(timeline.duration)
    t, tilt = app.panel.book_plots["tilt"].data
    assert tilt[0] == pytest.approx(0.0, abs=1e-3) and np.all(tilt >= 0.0) and np.all(tilt < 90.0)
    assert "book height" in app.panel.plot_note.content and "acceleration bottleneck" in app.panel.plot_note.content
    for kind in plots.KINDS:  # a blank chart has one column per series
        assert len(plots.empty_limit_data(kind)) == len(plots.empty_limit_series(kind)) == len(
            app.panel.limit_plots[kind]["Left"].series)


def test_csv_download_is_the_retimed_trajectory(planned):
    app = planned
    app.select_playback(app.motions[0].label)
    app.panel.csv_button.value = True
    name, data = app.last_download
    m = app.motions[0]
    assert name == f"{m.label}.trajectory.csv"
    rows = list(csv.reader(io.StringIO(data.decode("ascii"))))
    assert ",".join(rows[0]) == CSV_HEADER and len(rows) - 1 == len(m.trajectory.t)
    table = np.array(rows[1:], dtype=float)
    np.testing.assert_array_equal(table[:, 0], m.trajectory.t)
    np.testing.assert_array_equal(table[:, 1:15], m.trajectory.q)
    np.testing.assert_array_equal(table[:, 15:29], m.trajectory.dq)


def test_camera_presets_and_low_graphics(planned):
    app = planned
    for name in ("Front", "Side", "Top"):
        app.panel.camera.value = name
        assert app.camera == name
    view = app.view
    assert view.low_graphics is False and view._ambient is None
    app.panel.low_graphics.value = True
    assert view.low_graphics is True and view._ambient is not None
    app.panel.low_graphics.value = False
    assert view.low_graphics is False and view._ambient is None
