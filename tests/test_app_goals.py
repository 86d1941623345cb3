"""Custom endpoints in the web workbench (issue 15): a book pose dragged with the gizmo, resolved off the callback
thread onto the chart's branch (explicit) or onto Q (implicit), coloured green or red with the reason next to the
control, planned to as a PlanRequest with the 4x4 pose, labelled 'pose', refused by Export with the session's own
message; 'Plan from here' (the configuration at the playback time slider as the next start); the Play / Pause
toggle. On a real viser server (port 0) driven from Python; plans end at iteration caps, nothing asserts on time."""

from __future__ import annotations

import threading
from dataclasses import replace

import numpy as np
import pytest
import viser
import viser.transforms as vtf
from viser._scene_handles import TransformControlsEvent

from workbench.app.goals import CUSTOM, HERE, PoseCheck, PoseResolver, describe_pose, pose_matrix, tilt_degrees
from workbench.app.inputs import problem_refusals
from workbench.app.motions import endpoint_name, make_label, problem_name
from workbench.app.scene_view import BOOK_COLOR, REACHABLE_COLOR, UNREACHABLE_COLOR
from workbench.app.server import build_app
from workbench.app.worker import PipelineJob
from workbench.errors import SessionError
from workbench.motion import Motion
from workbench.planning.request import PlanRequest

SAFETY = 600.0  # s: budgets and waits are safety nets; plans end at their iteration cap
CAP = 2000  # M -> (T moved 6 cm back and 3 cm aside) explicit/Euclidean seed 0: solved (60 waypoints)


def _server() -> viser.ViserServer:
    return viser.ViserServer(host="127.0.0.1", port=0, verbose=False)


def _capped(task):
    return PipelineJob(replace(task.request, max_iterations=CAP), task.smooth)


def _near_top(ws) -> np.ndarray:
    """A reachable, collision-free book pose beside the top compartment's (4x4, world)."""
    pose = np.array(ws.scene.compartments["T"].book_pose, dtype=float)
    pose[0, 3] -= 0.06
    pose[1, 3] += 0.03
    return pose


def _drag(app, pose: np.ndarray) -> None:
    """What a browser's drag does: the gizmo's pose changes and its update callbacks run (in this thread)."""
    gizmo = app.view.gizmo
    gizmo._impl.position = pose[:3, 3].copy()
    gizmo._impl.wxyz = vtf.SO3.from_matrix(pose[:3, :3]).wxyz
    for callback in list(gizmo._impl_aux.update_cb):
        callback(TransformControlsEvent(None, None, gizmo, "update"))


@pytest.fixture
def app(ws, tmp_path):
    server = _server()
    app = build_app(server, ws, sessions_dir=tmp_path / "sessions", job_factory=_capped)
    app.panel.budget.value, app.panel.seed.value = str(SAFETY), "0"
    yield app
    app.close()
    server.stop()


# ------------------------------------------------------------------------------------------ plain data


def test_labels_and_titles_name_custom_endpoints():
    pose, q = np.eye(4), np.zeros(14)
    assert make_label(3, "B", "T", "explicit", "kinetic") == "m3_BT_exp_kinetic"
    assert make_label(4, "M", pose, "explicit", "euclidean") == "m4_M-pose_exp_euclidean"
    assert make_label(5, q, "T", "implicit", "kinetic") == "m5_here-T_imp_kinetic"
    assert (endpoint_name(pose), endpoint_name(q), endpoint_name("B")) == ("pose", "here", "B")
    assert problem_name("M", pose) == "M→pose"


def test_refusals_of_custom_choices():
    comps = ("B", "M", "T")
    extras = {"start_extra": (CUSTOM, HERE), "goal_extra": (CUSTOM,)}
    assert problem_refusals("M", CUSTOM, "explicit", "euclidean", comps, **extras) == {}
    assert problem_refusals(HERE, "T", "explicit", "euclidean", comps, **extras) == {}
    assert "cannot both be" in problem_refusals(CUSTOM, CUSTOM, "explicit", "euclidean", comps, **extras)["goal"]
    assert "goal" in problem_refusals("M", HERE, "explicit", "euclidean", comps, **extras)  # 'here' only starts
    assert "goal" in problem_refusals("M", CUSTOM, "explicit", "euclidean", comps)  # not offered: refused


def test_pose_helpers():
    R = vtf.SO3.from_rpy_radians(0.3, 0.0, 0.0)
    pose = pose_matrix(np.array([0.4, 0.1, 0.8]), R.wxyz)
    assert np.allclose(pose[:3, :3], R.as_matrix()) and np.allclose(pose[:3, 3], [0.4, 0.1, 0.8])
    assert float(tilt_degrees(pose)) == pytest.approx(np.degrees(0.3))
    assert float(tilt_degrees(np.eye(4))) == 0.0
    assert describe_pose(pose).startswith("x 0.400, y 0.100, z 0.800 m, tilt 17°")


def test_resolver_reports_only_the_latest_pose():
    release, entered = threading.Event(), threading.Event()
    seen, reported = [], []

    def resolve(what, pose):
        seen.append(pose[0, 3])
        entered.set()
        release.wait(SAFETY)
        return PoseCheck(what, pose, None, "x")

    resolver = PoseResolver(resolve, reported.append, lambda msg: reported.append(msg))
    try:
        poses = [np.eye(4) for _ in range(3)]
        for k, p in enumerate(poses):
            p[0, 3] = k
        resolver.submit("goal", poses[0])
        assert entered.wait(SAFETY)  # the first pose is being resolved ...
        resolver.submit("goal", poses[1])  # ... while the drag goes on: this one is replaced before it starts
        resolver.submit("goal", poses[2])
        release.set()
        assert resolver.wait_idle(SAFETY)
        assert seen == [0.0, 2.0]  # the middle pose was never resolved
        assert [c.pose[0, 3] for c in reported] == [2.0]  # the first one's result was stale: not reported
    finally:
        release.set()
        resolver.close()


# ------------------------------------------------------------------------------------------------- app


def test_dragged_goal_is_resolved_coloured_and_explained(app, ws):
    p = app.panel
    assert not app.view.gizmo.visible
    p.start.value = "M"
    p.goal.value = CUSTOM
    assert app.dragged_endpoint() == "goal" and app.view.gizmo.visible
    top = ws.scene.compartments["T"].book_pose
    assert np.allclose(app.view.gizmo.position, top[:3, 3])  # starts at the goal compartment shown before
    assert app.wait_resolved(SAFETY)
    check = app.pose_checks["goal"]
    assert check.ok and np.allclose(ws.robot.book_pose(check.q), top, atol=1e-8)  # it holds the book there
    assert app.view.book.color == REACHABLE_COLOR and "reachable and collision-free" in p.pose_status.content
    assert np.allclose(app.view.q, check.q)  # the arms hold the book there

    far = top.copy()
    far[0, 3] += 0.5  # half a metre behind the shelf's back: no arm reaches it
    q_before = app.view.q.copy()
    _drag(app, far)
    assert app.wait_resolved(SAFETY)
    assert not app.pose_checks["goal"].ok
    assert app.view.book.color == UNREACHABLE_COLOR and np.allclose(app.view.book.position, far[:3, 3])
    assert "out of the left arm's reach" in p.pose_status.content and "role='alert'" in p.pose_status.content
    assert not p.goal_refusal.visible  # the verdict above says it once
    assert np.allclose(app.view.q, q_before)  # the arms stay where they were
    p.plan_button.value = True  # refused with the reason, nothing started
    assert app.runner.jobs_started == 0 and "out of the left arm's reach" in p.status.content

    low = top.copy()
    low[2, 3] -= 0.5  # into the board below the top compartment
    _drag(app, low)
    assert app.wait_resolved(SAFETY)
    assert app.pose_checks["goal"].reason.startswith("in collision: ") and "shelf" in p.pose_status.content

    p.goal.value = "T"  # back to a compartment: gizmo hidden, book back in its own colour at the start
    assert not app.view.gizmo.visible and not p.pose_status.visible and app.view.book.color == BOOK_COLOR
    assert not p.goal_refusal.visible


def test_implicit_uses_the_same_configuration_on_q(app, ws):
    p = app.panel
    p.representation.value, p.metric.value = "implicit", "euclidean"
    p.start.value, p.goal.value = "M", CUSTOM
    app.set_custom_pose("goal", _near_top(ws))
    assert app.wait_resolved(SAFETY)
    check = app.pose_checks["goal"]
    assert check.ok and "on Q" in p.pose_status.content
    assert np.max(np.abs(ws.implicit.constraint(check.q))) < 1e-8


def test_start_and_goal_cannot_both_be_dragged(app):
    p = app.panel
    p.start.value = CUSTOM
    assert app.dragged_endpoint() == "start"
    p.goal.value = CUSTOM
    assert "cannot both be" in p.goal_refusal.content and p.goal_refusal.visible


def test_plan_to_a_dragged_goal_then_plan_from_here(app, ws):
    p = app.panel
    p.start.value, p.goal.value = "M", CUSTOM
    target = _near_top(ws)
    _drag(app, target)
    assert app.wait_resolved(SAFETY) and app.pose_checks["goal"].ok
    p.plan_button.value = True
    assert app.wait_idle(SAFETY), "the plan did not finish"
    assert [m.label for m in app.motions] == ["m1_M-pose_exp_euclidean"], p.status.content
    motion = app.motions[0]
    assert np.shape(motion.request.goal) == (4, 4) and np.allclose(motion.request.goal, target)
    assert np.allclose(ws.robot.book_pose(motion.q[-1]), target, atol=1e-8)  # it ends holding the book there
    assert np.allclose(motion.q[-1], app.pose_checks["goal"].q, atol=1e-6)  # ... at the configuration shown
    assert "M→pose exp" in p.table.content and "M→pose" in p.legend.content

    # Export meets a motion to a pose: the session's own refusal is shown next to Export
    p.session_name.value = "with_pose"
    with pytest.raises(SessionError) as refused:
        app.export()
    assert "not a compartment" in str(refused.value)
    assert p.export_refusal.visible and "not a compartment" in p.export_refusal.content
    assert app.last_export is None

    # plan from here: the configuration at the time slider becomes the next start
    timeline = app.drawings[motion.label].timeline
    p.time.value = round(timeline.duration / 2, 2)
    p.here_button.value = True
    assert p.start.value == HERE and app.here_q is not None, p.status.content
    here = app.here_q
    assert np.max(np.abs(ws.implicit.constraint(here))) < 1e-8  # back on Q (the trajectory interpolates)
    assert np.max(np.abs(here - timeline.q[timeline.index(app.playback.time)])) < 1e-3
    assert app.view.gizmo.visible and app.dragged_endpoint() == "goal"  # Goal is still the dragged pose
    p.goal.value = "T"
    assert not app.view.gizmo.visible and app.view.book.color == BOOK_COLOR
    assert np.allclose(app.view.book.position, ws.robot.book_pose(here)[:3, 3])  # the arms show the new start
    p.plan_button.value = True
    assert app.wait_idle(SAFETY), "the plan did not finish"
    assert [m.label for m in app.motions][-1] == "m2_here-T_exp_euclidean", p.status.content
    second = app.motions[-1]
    assert np.shape(second.request.start) == (14,) and np.allclose(second.q[0], here, atol=1e-9)
    assert "here→T exp" in p.table.content


def test_here_needs_a_motion_and_a_configuration(app):
    p = app.panel
    p.start.value = HERE
    assert p.start_refusal.visible and "Plan from here" in p.start_refusal.content
    p.here_button.value = True  # no motion yet: refused in words
    assert "no motion to take a configuration from" in p.status.content


def test_play_pause_toggle(app, ws):
    qa, qb = ws.scene.compartments["M"].q, ws.scene.compartments["T"].q
    q = np.array([qa + s * (qb - qa) for s in np.linspace(0.0, 1.0, 6)])
    motion = Motion(PlanRequest("M", "T", "implicit", "euclidean"), True, "solved", q, q,
                    lengths={"euclidean": 1.0, "kinetic": 1.0}, label="m9_MT_imp_euclidean")
    app.add_motion(motion)
    pb = app.playback
    assert not pb.playing
    app.panel.play_toggle.value = True
    assert pb.playing and "playing" in app.panel.play_status.content
    app.panel.play_toggle.value = True
    assert not pb.playing and "paused" in app.panel.play_status.content
