import dataclasses
import json

import numpy as np
import pytest

from workbench import hardware
from workbench.errors import ExportError
from workbench.geometry.paths import dense_configurations
from workbench.session import load_session, save_session, session_from_motions
from workbench.timing import retime


@pytest.fixture(scope="module")
def saved(ws, planned, tmp_path_factory):
    """The plan saved as a session with its motion retimed at 1 kHz (json path), and as one without (json path)."""
    folder = tmp_path_factory.mktemp("sessions")
    timed = session_from_motions([planned], ws.scene, name="timed")
    traj = retime(dense_configurations(ws.explicit, planned.path), ws.robot.limits)
    timed.results[0] = dataclasses.replace(timed.results[0], trajectory_t=traj.t, trajectory_q=traj.q,
                                           trajectory_dq=traj.dq, trajectory_ddq=traj.ddq)
    untimed = session_from_motions([planned], ws.scene, name="untimed")
    return save_session(timed, folder), save_session(untimed, folder)


@pytest.fixture(scope="module")
def exported(saved, tmp_path_factory):
    return hardware.export_session(saved[0], tmp_path_factory.mktemp("export") / "out")


def rewrite_arm(folder, side, q=None, t=None):
    """Tamper with one arm of an export: replace its q (M, 7) and/or t (M,), keeping CSV and NPZ consistent."""
    with np.load(folder / f"{side}.npz") as npz:
        arm = {k: npz[k] for k in hardware.ARM_FIELDS}
    arm["q"] = arm["q"] if q is None else q
    arm["t"] = arm["t"] if t is None else t
    (folder / f"{side}.npz").write_bytes(hardware._arm_npz(arm))
    (folder / f"{side}.csv").write_bytes(hardware._arm_csv(arm))


def arm_q(folder, side):
    with np.load(folder / f"{side}.npz") as npz:
        return npz["q"].copy()


@pytest.fixture
def tampered(exported, tmp_path):
    """A fresh copy of the good export to tamper with."""
    copy = tmp_path / "copy"
    copy.mkdir()
    for name in hardware.EXPORT_FILES:
        (copy / name).write_bytes((exported / name).read_bytes())
    return copy


def test_save_load_export_validate_round_trip(ws, saved, exported):
    session = load_session(saved[0], scene=ws.scene)
    result = session.results[0]
    assert result.has_trajectory
    assert sorted(p.name for p in exported.iterdir()) == sorted(hardware.EXPORT_FILES)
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
        assert lines[0] == hardware.ARM_CSV_HEADER and len(lines) == meta["samples"] + 1
        row = np.array([float(v) for v in lines[-1].split(",")])
        np.testing.assert_array_equal(row[1:8], result.trajectory_q[-1, 7 * a:7 * a + 7])  # bit-exact text
    report = hardware.validate(exported)
    assert report.ok, report.violations
    assert json.loads((exported / "validation.json").read_text())["ok"] is True
    assert 0.5 < max(a.timing.vel_ratio for a in report.arms.values()) <= 0.9 + 1e-9
    assert report.grasp_mm < 0.5 and report.clearance >= 0.0 and report.clearance_evaluations >= report.samples / 10
    assert hardware.validate(saved[0]).to_dict()["arms"] == report.to_dict()["arms"]  # the session itself


def test_trajectories_start_and_end_at_rest(ws, exported):
    report = hardware.validate(exported)
    for side in ("left", "right"):
        q = arm_q(exported, side)
        assert report.arms[side].timing.starts_at_rest and report.arms[side].timing.ends_at_rest
        np.testing.assert_allclose(np.diff(q[:2], axis=0) / 1e-3, 0.0, atol=1e-3)  # rad/s
        np.testing.assert_allclose(np.diff(q[-2:], axis=0) / 1e-3, 0.0, atol=1e-3)
    np.testing.assert_allclose(np.hstack([arm_q(exported, s)[0] for s in ("left", "right")]),
                               ws.scene.compartments["M"].q, atol=1e-12)


def test_session_without_trajectory_is_retimed_at_export(saved, tmp_path):
    out = hardware.export_session(saved[1], tmp_path / "out")
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["session"]["retimed"] is True and meta["validation"]["ok"] is True
    np.testing.assert_allclose(np.diff(np.load(out / "left.npz")["t"]), 1e-3, atol=1e-12)


def test_time_scaled_export_is_rejected(tampered, capsys):
    q = arm_q(tampered, "left")
    fast = q[::2]  # the same samples played twice as fast
    rewrite_arm(tampered, "left", q=np.vstack([fast, np.repeat(fast[-1:], len(q) - len(fast), axis=0)]))
    report = hardware.validate(tampered)
    assert not report.ok
    assert any(v.startswith("left arm joint") and "velocity reaches" in v for v in report.violations)
    assert any("acceleration reaches" in v for v in report.violations)
    assert "left.npz was changed after the export" in " ".join(report.violations)
    assert hardware.cmd_validate(tampered) == 1
    assert "violation: left arm joint" in capsys.readouterr().out


def test_stretched_time_column_is_rejected(tampered):
    rewrite_arm(tampered, "right", t=np.load(tampered / "right.npz")["t"] * 0.5)
    violations = hardware.validate(tampered).violations
    assert any(v.startswith("right arm: sample times are not the 1 kHz grid") for v in violations), violations
    assert "left.npz and right.npz have different time columns" in violations


def test_joint_beyond_its_limit_is_rejected(ws, tampered):
    q = arm_q(tampered, "right")
    hi = ws.robot.limits.q_hi[7]
    q[:, 0] += hi + 0.01 - q[:, 0].max()  # right arm joint 1, 1 cm beyond its upper limit at its peak
    rewrite_arm(tampered, "right", q=q)
    violations = hardware.validate(tampered).violations
    assert any(v.startswith("right arm joint 1: position 0.01 rad beyond its range") for v in violations), violations


def test_injected_grasp_drift_is_rejected(tampered):
    q = arm_q(tampered, "left")
    s = np.linspace(0.0, 1.0, len(q))
    q[:, 6] += 0.02 * np.sin(np.pi * s) ** 4  # turn the left hand 1.1 degrees mid-motion, smoothly
    rewrite_arm(tampered, "left", q=q)
    report = hardware.validate(tampered)
    assert report.grasp_deg > 1.0
    drift = [v for v in report.violations if v.startswith("grasp drift")]
    assert any("degrees" in v for v in drift)
    assert not any("arm joint" in v for v in report.violations)  # smooth and slow: no rate limit is touched


def test_refuses_to_overwrite_another_sessions_export(saved, tmp_path, capsys):
    out = hardware.export_session(saved[0], tmp_path / "out")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert hardware.export_session(saved[0], out) == out  # the same session again: fine
    with pytest.raises(ExportError, match="holds the export of another session: 'timed'"):
        hardware.export_session(saved[1], out)
    assert hardware.cmd_export(saved[1], out) == 2
    assert "--force" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # untouched
    assert hardware.cmd_export(saved[1], out, force=True) == 0
    assert json.loads((out / "metadata.json").read_text())["session"]["name"] == "untimed"


def test_refuses_files_it_cannot_identify(saved, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "left.csv").write_text("someone else's data\n")
    (out / "notes.txt").write_text("keep me\n")
    with pytest.raises(ExportError, match="from no export this workbench can identify"):
        hardware.export_session(saved[0], out)
    hardware.export_session(saved[0], out, force=True)
    assert (out / "notes.txt").read_text() == "keep me\n"
    assert hardware.validate(out).ok


def test_unreadable_inputs_are_clear_errors(saved, tmp_path, capsys):
    assert hardware.cmd_validate(tmp_path) == 2
    assert "metadata file not found" in capsys.readouterr().err
    (tmp_path / "metadata.json").write_text('{"kind": "something else"}')
    with pytest.raises(ExportError, match="not a workbench export"):
        hardware.validate(tmp_path)


def _window(n: int, centre: int, half: int) -> np.ndarray:
    """A smooth bump (n,): sin^4 over [centre - half, centre + half], zero elsewhere (and zero at rest ends)."""
    k = np.arange(n)
    s = np.clip((k - (centre - half)) / (2 * half), 0.0, 1.0)
    return np.sin(np.pi * s) ** 4


def test_a_motion_through_the_shelf_is_rejected(ws, tampered):
    """One joint swings out and back, smoothly, mid-motion, just far enough for contact: a collision, reported as
    one (the joint found by the reference checker at the bump's peak: the smallest swing of any joint into contact)."""
    before = hardware.validate(tampered)
    assert before.ok and before.clearance > 0.0
    q = np.hstack([arm_q(tampered, "left"), arm_q(tampered, "right")])
    k = min(max(round(before.clearance_at * 1000), 300), len(q) - 300)  # near where the motion passes closest
    swings = [(a, j) for j in range(14) for a in (*np.arange(0.02, 0.8, 0.02), *-np.arange(0.02, 0.8, 0.02))]
    swings.sort(key=lambda s: abs(s[0]))
    amplitude, joint = next((a, j) for a, j in swings if ws.collision.min_distance(q[k] + a * np.eye(14)[j]) < 0.0)
    q[:, joint] += amplitude * _window(len(q), k, 250)
    rewrite_arm(tampered, "left", q=q[:, :7])
    rewrite_arm(tampered, "right", q=q[:, 7:])
    report = hardware.validate(tampered)
    assert not report.ok and report.clearance < 0.0
    assert any(v.startswith("collision: signed clearance") and "(contact)" in v for v in report.violations), \
        report.violations


def test_a_jerk_beyond_the_limit_is_rejected(ws, tampered):
    """An acceleration pulse train on the left arm's joint 7: +A, -A, -A, +A for 10 ms each (A = 10 rad/s^2), so the
    joint leaves its path and comes back to it at rest. Where the pulse switches from +A to -A within one 1 ms cycle
    the jerk is 2A / 1 ms = 2 x 10^4 rad/s^3, beyond the joint's 10^4, while its velocity (at most 0.1 rad/s extra)
    and acceleration (10 rad/s^2 extra) stay inside their limits."""
    q = arm_q(tampered, "left")
    lim = ws.robot.limits
    A, tau, start = 10.0, 10, len(q) // 2
    acc = np.zeros(len(q))
    acc[start:start + tau] = A
    acc[start + tau:start + 3 * tau] = -A
    acc[start + 3 * tau:start + 4 * tau] = A
    dt = 1e-3
    v = np.cumsum(acc) * dt
    offset = np.concatenate([[0.0], np.cumsum(v[:-1]) * dt])  # exact double integral of the pulse train
    assert abs(offset[-1]) < 1e-9 and np.max(np.abs(v)) <= A * tau * dt + 1e-12  # back on the path, slowly
    q[:, 6] += offset
    rewrite_arm(tampered, "left", q=q)
    report = hardware.validate(tampered)
    timing = report.arms["left"].timing
    assert timing.jerk_ratio > 1.0 and timing.jerk_at[0] == 6
    assert any(v.startswith("left arm joint 7: jerk reaches") for v in report.violations), report.violations
    assert not any("velocity reaches" in v or "acceleration reaches" in v for v in report.violations)
    assert 2 * A / dt > lim.dddq_max[6]


def test_a_motion_that_does_not_end_at_rest_is_rejected(tampered):
    """The right arm's joint 4 creeps on at 2e-3 rad/s over the last 50 samples: it does not end at rest (the
    ramp's kink is far inside the acceleration and jerk limits)."""
    q = arm_q(tampered, "right")
    ramp = np.zeros(len(q))
    ramp[-50:] = 2e-6 * np.arange(1, 51)  # rad per 1 ms sample
    q[:, 3] += ramp
    rewrite_arm(tampered, "right", q=q)
    report = hardware.validate(tampered)
    assert report.arms["right"].timing.starts_at_rest and not report.arms["right"].timing.ends_at_rest
    assert "right arm does not end at rest" in " ".join(report.violations), report.violations
    assert not any("jerk reaches" in v or "acceleration reaches" in v for v in report.violations)
