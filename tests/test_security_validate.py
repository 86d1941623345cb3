"""`validate` says OK only for what a robot may run: commanded dq/ddq agree with the positions, the motion joins the
problem's compartments, and it is checked in the real scene, not in the copy it brings along.

Each tampering re-signs the export (recomputes the sha256 list in metadata.json), as an attacker or a buggy tool
would, so that the file-integrity check cannot be what catches it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json

import numpy as np
import pytest
from limits import alarm

from workbench import hardware
from workbench.cli import main as cli
from workbench.errors import ExportError
from workbench.geometry.paths import dense_configurations
from workbench.scene import DEFAULT_SCENE
from workbench.session import load_session, save_session, session_from_motions
from workbench.timing import retime

CASE_SECONDS = 300


@pytest.fixture(autouse=True)
def time_limit():
    with alarm(CASE_SECONDS):
        yield


def _with_trajectory(ws, session, path_u):
    traj = retime(dense_configurations(ws.explicit, path_u), ws.robot.limits)
    session.results[0] = dataclasses.replace(session.results[0], trajectory_t=traj.t, trajectory_q=traj.q,
                                             trajectory_dq=traj.dq, trajectory_ddq=traj.ddq)
    return session


@pytest.fixture(scope="module")
def sessions(ws, planned, tmp_path_factory):
    folder = tmp_path_factory.mktemp("sessions")
    good = _with_trajectory(ws, session_from_motions([planned], ws.scene, name="good"), planned.path)
    good = save_session(good, folder)
    short = _with_trajectory(ws, session_from_motions([planned], ws.scene, name="short"),
                             planned.path[: max(2, int(0.6 * len(planned.path)))])  # stops on the way to T
    return {"good": good, "short": save_session(short, folder)}


@pytest.fixture(scope="module")
def exported(sessions, tmp_path_factory):
    return hardware.export_session(sessions["good"], tmp_path_factory.mktemp("export") / "out")


@pytest.fixture
def copy(exported, tmp_path):
    out = tmp_path / "copy"
    out.mkdir()
    for name in hardware.EXPORT_FILES:
        (out / name).write_bytes((exported / name).read_bytes())
    return out


def resign(folder):
    """Recompute metadata.json's sha256 list so that the files look untouched."""
    meta = json.loads((folder / "metadata.json").read_text())
    meta["files"] = {name: hashlib.sha256((folder / name).read_bytes()).hexdigest() for name in meta["files"]}
    meta["scene"]["sha256"] = meta["files"]["scene.toml"]
    (folder / "metadata.json").write_text(json.dumps(meta, indent=2))


def rewrite(folder, side, **arrays):
    with np.load(folder / f"{side}.npz") as npz:
        arm = {k: npz[k].copy() for k in hardware.ARM_FIELDS}
    arm.update(arrays)
    (folder / f"{side}.npz").write_bytes(hardware._arm_npz(arm))
    (folder / f"{side}.csv").write_bytes(hardware._arm_csv(arm))
    resign(folder)


def test_good_export_is_ok_and_reports_its_derivative_errors(exported, sessions):
    report = hardware.validate(exported)
    assert report.ok, report.violations
    assert report.dq_error < hardware.DQ_TOLERANCE and report.ddq_error < 3.0
    assert report.start_error <= hardware.ENDPOINT_TOLERANCE and report.goal_error <= hardware.ENDPOINT_TOLERANCE
    assert report.problem == "M->T" and report.scene == str(DEFAULT_SCENE)
    assert "dq vs differences of q" in report.table()
    assert hardware.validate(sessions["good"]).ok


@pytest.mark.parametrize("column", ["dq", "ddq"])
def test_commanded_derivatives_that_positions_do_not_follow_are_rejected(copy, column):
    with np.load(copy / "left.npz") as npz:
        values = npz[column].copy()
    values[1:-1] = 1e6
    rewrite(copy, "left", **{column: values})
    report = hardware.validate(copy)
    assert not report.ok
    assert any(v.startswith(f"{column} column of the left arm disagrees with the positions") for v in report.violations)
    assert not any("changed after the export" in v for v in report.violations)  # re-signed: caught by physics


def test_small_derivative_offset_beyond_tolerance_is_rejected(copy):
    with np.load(copy / "right.npz") as npz:
        dq = npz["dq"].copy()
    dq[len(dq) // 2, 3] += 2 * hardware.DQ_TOLERANCE
    rewrite(copy, "right", dq=dq)
    violations = hardware.validate(copy).violations
    assert any(v.startswith("dq column of the right arm") and "joint 4" in v for v in violations), violations


def test_commanded_motion_not_at_rest_at_the_ends_is_rejected(copy):
    with np.load(copy / "left.npz") as npz:
        dq = npz["dq"].copy()
    dq[0, 0] = 0.5
    rewrite(copy, "left", dq=dq)
    assert any("first sample commands dq" in v for v in hardware.validate(copy).violations)


def test_motion_that_stops_short_of_its_goal_is_rejected(sessions, tmp_path):
    report = hardware.validate(sessions["short"])
    assert any(v.startswith("the motion ends") and "compartment T" in v for v in report.violations), report.violations
    assert report.start_error <= hardware.ENDPOINT_TOLERANCE and report.goal_error > 0.01
    out = hardware.export_session(sessions["short"], tmp_path / "short")
    assert json.loads((out / "metadata.json").read_text())["validation"]["ok"] is False
    assert any("compartment T" in v for v in hardware.validate(out).violations)


def test_metadata_claiming_another_problem_is_rejected(copy):
    meta = json.loads((copy / "metadata.json").read_text())
    meta["problem"] = {"start": "T", "goal": "M"}
    (copy / "metadata.json").write_text(json.dumps(meta))
    violations = hardware.validate(copy).violations
    assert any(v.startswith("the motion starts") and "compartment T" in v for v in violations), violations
    meta["problem"] = {"start": "Z", "goal": "M"}
    (copy / "metadata.json").write_text(json.dumps(meta))
    assert any("is not two different compartments" in v for v in hardware.validate(copy).violations)


def _moved_boards(text: str) -> str:
    """The scene with the shelf boards moved 3 cm down (still a valid scene file)."""
    out = []
    in_box = False
    for line in text.splitlines():
        if line.strip() == "[[shelf.boxes]]":
            in_box = True
        elif line.strip().startswith("["):
            in_box = False
        if in_box and line.strip().startswith("xyz"):
            xyz = json.loads(line.split("=", 1)[1])
            line = f"xyz = [{xyz[0]}, {xyz[1]}, {xyz[2] - 0.03}]"
        out.append(line)
    return "\n".join(out) + "\n"


def test_edited_bundled_scene_is_reported_and_the_real_scene_is_used(copy):
    edited = _moved_boards((copy / "scene.toml").read_text())
    assert edited != (copy / "scene.toml").read_text()
    (copy / "scene.toml").write_text(edited)
    resign(copy)
    report = hardware.validate(copy)
    assert report.scene == str(DEFAULT_SCENE)  # the scene it was planned on, not the copy under check
    assert any(v.startswith("scene.toml (the export's copy") for v in report.violations), report.violations
    assert hardware.cmd_validate(copy) == 1
    # trusting the copy explicitly is the user's choice, and says so
    trusted = hardware.validate(copy, scene=copy / "scene.toml")
    assert trusted.scene == str(copy / "scene.toml")
    assert not any(v.startswith("scene.toml (the export's copy") for v in trusted.violations)


def test_named_scene_that_differs_is_reported(exported, sessions, tmp_path):
    other = tmp_path / "other.toml"
    other.write_text(_moved_boards(DEFAULT_SCENE.read_text()))
    report = hardware.validate(exported, scene=other)
    assert report.scene == str(other)
    assert any(v.startswith("scene.toml (the export's copy") for v in report.violations)
    session_report = hardware.validate(sessions["good"], scene=other)
    assert any(v.startswith("the session was planned on another scene") for v in session_report.violations)
    assert cli(["--scene", str(other), "validate", str(exported)]) == 1
    assert cli(["validate", str(exported)]) == 0


def test_missing_planned_on_scene_is_an_error_naming_the_fix(copy, capsys):
    meta = json.loads((copy / "metadata.json").read_text())
    meta["scene"]["source"] = str(copy / "gone.toml")
    (copy / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(ExportError, match="--scene FILE validate"):
        hardware.validate(copy)
    assert cli(["validate", str(copy)]) == 2
    assert "is not found" in capsys.readouterr().err


def test_session_derivatives_are_checked_too(ws, sessions, tmp_path):
    session = load_session(sessions["good"])
    r = session.results[0]
    session.results[0] = dataclasses.replace(r, trajectory_dq=r.trajectory_dq * 0 + 1e6)
    session.name = "fast"
    path = save_session(session, tmp_path)
    assert any(v.startswith("dq column") for v in hardware.validate(path).violations)
