"""The web workbench's panel logic on a real viser server (port 0), driven from Python the way viser's own tests
do it: setting a handle's value runs its callbacks synchronously in this thread (with `event.client` None)."""

from __future__ import annotations

import json
import shutil
import time
import urllib.request
import zipfile
from dataclasses import replace
from io import BytesIO

import numpy as np
import pytest
import viser

from workbench.app.overlays import ghost_indices
from workbench.app.replay import replay
from workbench.app.server import build_app
from workbench.app.worker import PipelineJob
from workbench.jobs import JobResult, Progress

SAFETY_BUDGET = 600.0  # planning budgets are safety nets; the plans end at an iteration cap


def _server() -> viser.ViserServer:
    return viser.ViserServer(host="127.0.0.1", port=0, verbose=False)


def _capped_jobs(max_iterations: int):
    """A job factory that runs the panel's request in a pipeline worker with an iteration cap, so that the plan's
    outcome does not depend on how busy the machine is."""
    return lambda task: PipelineJob(replace(task.request, max_iterations=max_iterations), task.smooth)


def _until(condition, safety: float = 120.0) -> None:
    end = time.monotonic() + safety  # a safety net, not a performance bound
    while not condition():
        assert time.monotonic() < end, "the condition never came true"
        time.sleep(0.02)


@pytest.fixture
def app(ws, tmp_path):
    server = _server()
    app = build_app(server, ws, sessions_dir=tmp_path / "sessions")
    yield app
    app.close()
    server.stop()


@pytest.fixture(scope="module")
def planned(ws, tmp_path_factory):
    """An app that planned M->T explicit/euclidean, capped at 2,000 iterations."""
    server = _server()
    app = build_app(server, ws, sessions_dir=tmp_path_factory.mktemp("sessions"), job_factory=_capped_jobs(2000))
    p = app.panel
    p.start.value, p.goal.value = "M", "T"
    p.representation.value, p.metric.value = "explicit", "euclidean"
    p.budget.value, p.seed.value = SAFETY_BUDGET, 0
    p.plan_button.value = True
    assert app.wait_idle(SAFETY_BUDGET), "the plan did not finish"
    yield app
    app.close()
    server.stop()


def _wait_for_job(app, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while app.runner.jobs_started == 0 and time.monotonic() < end:
        time.sleep(0.05)
    assert app.runner.jobs_started == 1


def test_plan_adds_a_result_row_and_overlays(planned):
    assert [m.label for m in planned.motions] == ["m1_MT_exp_euclidean"], planned.panel.status.content
    m = planned.motions[0]
    assert m.q.shape[1] == 14 and m.path.shape[1] == 8 and m.trajectory is not None
    table = planned.panel.table.content
    assert "M→T exp" in table and "euclidean" in table and f"{m.lengths['kinetic']:.3f}" in table
    assert planned.panel.status.content.startswith("Done M→T explicit/euclidean")
    assert planned.panel.plan_button.disabled is False and planned.panel.cancel_button.disabled is True
    line, ell = planned.overlays.handles(m.label)
    assert line.points.shape[1:] == (2, 3) and len(line.points) > 10
    n = len(ell.batched_positions)
    assert n >= 5 and ell.batched_scales.shape == (n, 3) and ell.batched_wxyzs.shape == (n, 4)
    assert len(ell.batched_colors) == n and np.all(ell.batched_scales > 0)
    assert tuple(line.colors.reshape(-1, 3)[0]) == (35, 105, 225)  # Euclidean blue
    # the raw planner path was previewed before post-processing finished, and removed with the final motion
    assert planned.measurements["click_to_first_path_s"] < planned.measurements["click_to_first_final_path_s"]
    assert planned.overlays.preview is None
    # the visibility toggle hides the motion's overlays
    planned.panel.visibility[m.label].value = False
    assert not line.visible and not ell.visible
    planned.panel.visibility[m.label].value = True
    assert line.visible and ell.visible


def test_playback_moves_the_arms(planned):
    p, pb = planned.panel, planned.playback
    assert p.play_motion.value == "m1_MT_exp_euclidean"
    duration = pb.timeline.duration
    assert duration == pytest.approx(planned.motions[0].duration, abs=0.02)
    start = planned.view.book.position.copy()
    p.time.value = duration / 2
    assert pb.time == pytest.approx(duration / 2, abs=0.01)
    assert np.linalg.norm(planned.view.book.position - start) > 0.01
    assert "t = " in p.play_status.content
    p.speed.value = 2.0
    frames, t = pb.frames, pb.time
    p.play_controls.value = "Play"
    _until(lambda: pb.frames >= frames + 4)  # frames advance while playing ...
    assert pb.playing and pb.time != t
    p.play_controls.value = "Pause"
    assert not pb.playing
    time.sleep(0.3)  # a frame that was already being drawn when Pause came may still land
    frames, t = pb.frames, pb.time
    time.sleep(0.3)
    assert (pb.frames, pb.time) == (frames, t)  # ... and stop when paused
    p.show_ghosts.value = True
    ghosts = planned.overlays._ghosts
    assert len(ghosts) == 4 and all(g.frame.visible for g in ghosts) and planned.overlays.layers["ghosts"].visible
    # the ghosts carry the book: each ghost's book is where the book is at that ghost's time
    timeline = planned.drawings[planned.selected].timeline
    for g, i in zip(ghosts, ghost_indices(timeline, 4), strict=True):
        assert np.allclose(g.book.position, timeline.book[i][:3, 3])
    # ... and fade along time: the earliest ghost is the faintest, the arms' meshes carry that opacity
    opacities = [g.opacity for g in ghosts]
    assert opacities == sorted(opacities) and opacities[0] < opacities[-1]
    assert all(m.opacity == pytest.approx(g.opacity) for g in ghosts for m in g.left._meshes)
    assert [g.book.position[2] for g in ghosts] != [ghosts[0].book.position[2]] * 4  # the book moves between them
    p.ghost_count.value = 2
    assert sum(g.frame.visible for g in planned.overlays._ghosts) == 2
    p.show_ghosts.value = False
    assert not planned.overlays.layers["ghosts"].visible


def _export(app, name: str):
    app.panel.session_name.value = name
    app.panel.export_button.value = True
    result = app.last_export
    assert result is not None and result.json_path.name == f"{name}.json", app.panel.status.content
    return result


def test_export_then_load_gives_equal_results(planned):
    before = planned.session_results()
    result = _export(planned, "roundtrip")
    folder = result.json_path.parent
    names = {p.name for p in folder.iterdir()}
    assert {"roundtrip.json", "roundtrip.npz", "roundtrip.viser", "roundtrip.html",
            "roundtrip.m1_MT_exp_euclidean.trajectory.csv"} <= names
    assert result.viser_path.stat().st_size > 100_000
    assert b"__VISER_EMBED_DATA__" in result.html_path.read_bytes()[:2_000_000] or \
        "__VISER_EMBED_DATA__" in result.html_path.read_text()
    with zipfile.ZipFile(BytesIO(result.zip_bytes)) as zf:
        assert {"roundtrip.json", "roundtrip.npz"} <= set(zf.namelist())
    assert "roundtrip" in planned.panel.saved.options
    doc = json.loads(result.json_path.read_text())
    assert doc["settings"]["motions"][0][:5] == ["m1_MT_exp_euclidean", "M", "T", "explicit", "euclidean"]

    planned.panel.clear_button.value = True
    assert planned.motions == [] and "no results yet" in planned.panel.table.content
    planned.panel.saved.value = "roundtrip"
    planned.panel.load_button.value = True
    assert planned.session_results() == before, planned.panel.status.content
    assert planned.panel.status.content.startswith("Loaded **roundtrip**")
    assert "M→T exp" in planned.panel.table.content and planned.playback.timeline is not None
    assert (planned.panel.start.value, planned.panel.goal.value) == ("M", "T")
    # the downloaded ZIP loads back too
    assert planned.load_upload("roundtrip.zip", result.zip_bytes)
    assert planned.session_results() == before


def test_replay_serves_viewer_and_recording(planned):
    result = _export(planned, "replayed")  # its own export: no dependence on another test having run first
    httpd = replay(str(result.json_path), "127.0.0.1", 0, block=False)
    try:
        base = f"http://127.0.0.1:{httpd.server_address[1]}"
        page = urllib.request.urlopen(f"{base}/viser-client/?playbackPath=/recordings/replayed.viser").read()
        assert b"<html" in page[:2000].lower()
        rec = urllib.request.urlopen(f"{base}/recordings/replayed.viser").read()
        assert rec == result.viser_path.read_bytes()
        with pytest.raises(urllib.error.HTTPError):
            urllib.request.urlopen(f"{base}/../replayed.json")
    finally:
        httpd.shutdown()
        httpd.server_close()


def test_replay_records_a_session_saved_without_recording(planned, tmp_path):
    result = _export(planned, "unrecorded")
    for f in result.json_path.parent.iterdir():
        if f.suffix in (".json", ".npz", ".csv"):
            shutil.copy(f, tmp_path / f.name)
    assert not (tmp_path / "unrecorded.viser").exists()
    httpd = replay(str(tmp_path / "unrecorded.json"), "127.0.0.1", 0, block=False)
    try:
        assert (tmp_path / "unrecorded.viser").stat().st_size > 100_000
        assert "/recordings/unrecorded.viser" in httpd.url
    finally:
        httpd.shutdown()
        httpd.server_close()


def test_second_click_does_not_start_a_second_job_and_cancel_works(app):
    p = app.panel
    # uncapped, this plan would run for its whole 600 s budget: ending at all means the cancel stopped it
    p.start.value, p.goal.value, p.budget.value = "B", "T", SAFETY_BUDGET
    p.plan_button.value = True
    _wait_for_job(app)
    assert p.plan_button.disabled and not p.cancel_button.disabled
    p.plan_button.value = True
    p.compare_button.value = True
    assert app.runner.jobs_started == 1
    assert [n[0] for n in app.notifications].count("Busy") == 2
    p.cancel_button.value = True
    assert app.wait_idle(120), "cancel did not stop the job"
    assert app.runner.jobs_started == 1 and app.motions == []
    assert p.status.content.startswith("Cancelled")
    assert not p.plan_button.disabled and p.cancel_button.disabled


def test_bad_session_files_give_errors_not_exceptions(app, tmp_path):
    bad = app.sessions_dir / "broken"
    bad.mkdir(parents=True)
    (bad / "broken.json").write_text("{not json")
    app.panel.refresh_button.value = True
    assert "broken" in app.panel.saved.options
    app.panel.saved.value = "broken"
    app.panel.load_button.value = True
    assert app.panel.status.content.startswith("**Error:** cannot load the session")
    assert app.notifications[-1][0] == "Error" and "not valid JSON" in app.notifications[-1][1]
    assert not app.load_upload("evil.zip", b"PK\x03\x04 not really a zip")
    assert app.notifications[-1][0] == "Error"
    buf = BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("../escape.json", "{}")
    assert not app.load_upload("evil.zip", buf.getvalue())
    assert "unexpected members" in app.notifications[-1][1]
    assert not (tmp_path / "escape.json").exists()
    app.panel.export_button.value = True  # nothing to export: an error, not an exception
    assert "nothing to export" in app.notifications[-1][1]
    app.panel.session_name.value = "no spaces allowed"
    app.panel.export_button.value = True
    assert "session name" in app.notifications[-1][1]


def test_bad_input_is_reported(app):
    p = app.panel
    p.start.value = p.goal.value = "M"
    p.plan_button.value = True
    assert app.runner.jobs_started == 0 and "same compartment" in app.notifications[-1][1]
    p.goal.value = "T"
    p.metric.value = "flat"
    p.representation.value = "implicit"
    assert p.metric.value == "flat" and "explicit representation" in p.metric_refusal.content  # refused, kept
    p.representation.value = "explicit"
    assert not p.metric_refusal.visible
    before = len(app.notifications)
    p.play_motion.value = "(none)"  # nothing to play: no error, nothing loaded
    assert len(app.notifications) == before and app.playback.timeline is None and not app.playback.playing
    p.smoothing.value = True  # ticking "smooth" is no error and starts nothing
    assert len(app.notifications) == before and app.runner.jobs_started == 0


def test_start_compartment_poses_the_arms(app, ws):
    for name in ("B", "T"):
        app.panel.start.value = name
        expected = ws.robot.book_pose(ws.scene.compartments[name].q)[:3, 3]
        np.testing.assert_allclose(app.view.book.position, expected, atol=1e-6)
        assert app.view.labels[name].text == f"{name} (start)"


class _FakeJob:
    """A job that fails like a crashed worker."""

    def __init__(self, task):
        self.progress = Progress()

    def start(self):
        return self

    def poll(self):
        return JobResult(False, error="the planning worker died (exit code -9) without a result")

    def wait(self, timeout=None):
        return self.poll()

    def cancel(self):
        pass

    def kill(self):
        pass


def test_a_crashed_worker_is_a_notification(ws, tmp_path):
    server = _server()
    app = build_app(server, ws, sessions_dir=tmp_path, job_factory=_FakeJob)
    try:
        app.panel.plan_button.value = True
        assert app.wait_idle(10)
        assert "worker died" in app.notifications[-1][1] and app.notifications[-1][0] == "Error"
        assert not app.panel.plan_button.disabled
        app.panel.plan_button.value = True  # the server still takes new plans
        assert app.wait_idle(10) and app.runner.jobs_started == 2
    finally:
        app.close()
        server.stop()
