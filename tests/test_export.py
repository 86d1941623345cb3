import dataclasses
import json

import numpy as np
import pytest

from workbench import export
from workbench.errors import ExportError
from workbench.motion import dense_configurations
from workbench.planning.pipeline import PlanRequest, plan
from workbench.session import load_session, save_session, session_from_plan
from workbench.timing import retime


@pytest.fixture(scope="module")
def planned(ws):
    """A Panda M->T plan (explicit, Euclidean), repeatable: fixed seeds, an iteration cap, no time budget in play."""
    for seed in range(6):
        out = plan(PlanRequest("M", "T", "explicit", "euclidean", budget=600, seed=seed, max_iterations=2000), ws)
        if out.success:
            return out
    pytest.fail(f"no M->T plan in 6 seeds: {out.message}")


@pytest.fixture(scope="module")
def saved(ws, planned, tmp_path_factory):
    """The plan saved as a session with its motion retimed at 1 kHz (json path), and as one without (json path)."""
    folder = tmp_path_factory.mktemp("sessions")
    timed = session_from_plan(planned, ws.scene, name="timed")
    traj = retime(dense_configurations(ws, "explicit", planned.path), ws.robot.limits)
    timed.results[0] = dataclasses.replace(timed.results[0], trajectory_t=traj.t, trajectory_q=traj.q,
                                           trajectory_dq=traj.dq, trajectory_ddq=traj.ddq)
    return save_session(timed, folder), save_session(session_from_plan(planned, ws.scene, name="untimed"), folder)


@pytest.fixture(scope="module")
def exported(saved, tmp_path_factory):
    return export.export_session(saved[0], tmp_path_factory.mktemp("export") / "out")


def rewrite_arm(folder, side, q=None, t=None):
    """Tamper with one arm of an export: replace its q (M, 7) and/or t (M,), keeping CSV and NPZ consistent."""
    with np.load(folder / f"{side}.npz") as npz:
        arm = {k: npz[k] for k in export.ARM_FIELDS}
    arm["q"] = arm["q"] if q is None else q
    arm["t"] = arm["t"] if t is None else t
    (folder / f"{side}.npz").write_bytes(export._arm_npz(arm))
    (folder / f"{side}.csv").write_bytes(export._arm_csv(arm))


def arm_q(folder, side):
    with np.load(folder / f"{side}.npz") as npz:
        return npz["q"].copy()


@pytest.fixture
def tampered(exported, tmp_path):
    """A fresh copy of the good export to tamper with."""
    copy = tmp_path / "copy"
    copy.mkdir()
    for name in export.EXPORT_FILES:
        (copy / name).write_bytes((exported / name).read_bytes())
    return copy


def test_save_load_export_validate_round_trip(ws, saved, exported):
    session = load_session(saved[0], scene=ws.scene)
    result = session.results[0]
    assert result.has_trajectory
    assert sorted(p.name for p in exported.iterdir()) == sorted(export.EXPORT_FILES)
    meta = json.loads((exported / "metadata.json").read_text())
    assert meta["robot_model"] == "panda" and meta["problem"] == {"start": "M", "goal": "T"}
    assert (meta["metric"], meta["representation"]) == ("euclidean", "explicit")
    assert meta["scene"]["sha256"] == ws.scene.content_hash() == session.scene_hash
    assert meta["samples"] == len(result.trajectory_t) and meta["session"]["retimed"] is False
    assert meta["duration"] == pytest.approx(result.trajectory_t[-1], abs=1e-12)
    assert meta["limits"]["dq_max"] == ws.robot.limits.dq_max[:7].tolist()
    assert meta["limits"]["velocity_envelope"] is None
    for a, side in enumerate(("left", "right")):
        with np.load(exported / f"{side}.npz") as npz:
            np.testing.assert_array_equal(npz["t"], result.trajectory_t)
            np.testing.assert_array_equal(npz["q"], result.trajectory_q[:, 7 * a:7 * a + 7])
            np.testing.assert_array_equal(npz["dq"], result.trajectory_dq[:, 7 * a:7 * a + 7])
        lines = (exported / f"{side}.csv").read_text().splitlines()
        assert lines[0] == export.ARM_CSV_HEADER and len(lines) == meta["samples"] + 1
        row = np.array([float(v) for v in lines[-1].split(",")])
        np.testing.assert_array_equal(row[1:8], result.trajectory_q[-1, 7 * a:7 * a + 7])  # bit-exact text
    report = export.validate(exported)
    assert report.ok, report.violations
    assert json.loads((exported / "validation.json").read_text())["ok"] is True
    assert 0.5 < max(a.timing.vel_ratio for a in report.arms.values()) <= 0.9 + 1e-9
    assert report.grasp_mm < 0.5 and report.clearance >= 0.0 and report.clearance_evaluations >= report.samples / 10
    assert export.validate(saved[0]).to_dict()["arms"] == report.to_dict()["arms"]  # the session itself


def test_trajectories_start_and_end_at_rest(ws, exported):
    report = export.validate(exported)
    for side in ("left", "right"):
        q = arm_q(exported, side)
        assert report.arms[side].timing.starts_at_rest and report.arms[side].timing.ends_at_rest
        np.testing.assert_allclose(np.diff(q[:2], axis=0) / 1e-3, 0.0, atol=1e-3)  # rad/s
        np.testing.assert_allclose(np.diff(q[-2:], axis=0) / 1e-3, 0.0, atol=1e-3)
    np.testing.assert_allclose(np.hstack([arm_q(exported, s)[0] for s in ("left", "right")]),
                               ws.scene.compartments["M"].q, atol=1e-12)


def test_session_without_trajectory_is_retimed_at_export(saved, tmp_path):
    out = export.export_session(saved[1], tmp_path / "out")
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["session"]["retimed"] is True and meta["validation"]["ok"] is True
    np.testing.assert_allclose(np.diff(np.load(out / "left.npz")["t"]), 1e-3, atol=1e-12)


def test_time_scaled_export_is_rejected(tampered, capsys):
    q = arm_q(tampered, "left")
    fast = q[::2]  # the same samples played twice as fast
    rewrite_arm(tampered, "left", q=np.vstack([fast, np.repeat(fast[-1:], len(q) - len(fast), axis=0)]))
    report = export.validate(tampered)
    assert not report.ok
    assert any(v.startswith("left arm joint") and "velocity reaches" in v for v in report.violations)
    assert any("acceleration reaches" in v for v in report.violations)
    assert "left.npz was changed after the export" in " ".join(report.violations)
    assert export.cmd_validate(tampered) == 1
    assert "violation: left arm joint" in capsys.readouterr().out


def test_stretched_time_column_is_rejected(tampered):
    rewrite_arm(tampered, "right", t=np.load(tampered / "right.npz")["t"] * 0.5)
    violations = export.validate(tampered).violations
    assert any(v.startswith("right arm: sample times are not the 1 kHz grid") for v in violations), violations
    assert "left.npz and right.npz have different time columns" in violations


def test_joint_beyond_its_limit_is_rejected(ws, tampered):
    q = arm_q(tampered, "right")
    hi = ws.robot.limits.q_hi[7]
    q[:, 0] += hi + 0.01 - q[:, 0].max()  # right arm joint 1, 1 cm beyond its upper limit at its peak
    rewrite_arm(tampered, "right", q=q)
    violations = export.validate(tampered).violations
    assert any(v.startswith("right arm joint 1: position 0.01 rad beyond its range") for v in violations), violations


def test_injected_grasp_drift_is_rejected(tampered):
    q = arm_q(tampered, "left")
    s = np.linspace(0.0, 1.0, len(q))
    q[:, 6] += 0.02 * np.sin(np.pi * s) ** 4  # turn the left hand 1.1 degrees mid-motion, smoothly
    rewrite_arm(tampered, "left", q=q)
    report = export.validate(tampered)
    assert report.grasp_deg > 1.0
    drift = [v for v in report.violations if v.startswith("grasp drift")]
    assert any("degrees" in v for v in drift)
    assert not any("arm joint" in v for v in report.violations)  # smooth and slow: no rate limit is touched


def test_refuses_to_overwrite_another_sessions_export(saved, tmp_path, capsys):
    out = export.export_session(saved[0], tmp_path / "out")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert export.export_session(saved[0], out) == out  # the same session again: fine
    with pytest.raises(ExportError, match="holds the export of another session: 'timed'"):
        export.export_session(saved[1], out)
    assert export.cmd_export(saved[1], out) == 2
    assert "--force" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # untouched
    assert export.cmd_export(saved[1], out, force=True) == 0
    assert json.loads((out / "metadata.json").read_text())["session"]["name"] == "untimed"


def test_refuses_files_it_cannot_identify(saved, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "left.csv").write_text("someone else's data\n")
    (out / "notes.txt").write_text("keep me\n")
    with pytest.raises(ExportError, match="from no export this workbench can identify"):
        export.export_session(saved[0], out)
    export.export_session(saved[0], out, force=True)
    assert (out / "notes.txt").read_text() == "keep me\n"
    assert export.validate(out).ok


def test_unreadable_inputs_are_clear_errors(saved, tmp_path, capsys):
    assert export.cmd_validate(tmp_path) == 2
    assert "metadata file not found" in capsys.readouterr().err
    (tmp_path / "metadata.json").write_text('{"kind": "something else"}')
    with pytest.raises(ExportError, match="not a workbench export"):
        export.validate(tmp_path)
