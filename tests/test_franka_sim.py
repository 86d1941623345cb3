"""Integration: exported FR3 trajectories, streamed to franka-sim 1.1.7 by stock pylibfranka 0.21.3.

Needs the franka-sim venv (its own numpy 1.26): `bash .ci/franka_sim_env.sh` (FRANKA_SIM_VENV moves it). Without it
these tests fail, they do not skip. One module fixture plans B->T on the FR3 scene once per metric (explicit chart,
fixed seeds and an iteration cap, so the paths repeat), retimes, saves and exports each, adds a deliberately broken
export, and runs `tests/franka_sim/stream.py` once on all of them: two simulated arms at once, each case on a fresh
connection after a smooth move to its first sample.

Retiming for the sim: SIM_SAFETY of the velocity limits and the envelope, SIM_RATE_SHARE x SIM_SAFETY of the
acceleration and jerk limits. At the workbench's default 0.9 the offline validator passes these motions, but in
franka-sim on this 2-core machine (measured): a cycle lost to the CPU is extrapolated at constant acceleration and the
resumed stream then differences to acceleration and jerk steps of the order of the motion's own acceleration
(`joint_motion_generator_velocity/acceleration_discontinuity`); and the simulated arm's measured velocity overshoots
the command by more than 10 % near the FR3 envelope (`joint_velocity_violation`, the safety controller). Euclidean
seed 0 is avoided: its right arm passes link2/link5 within franka-sim's 50 mm self-collision margin
(`self_collision_avoidance_violation`), which the workbench's collision model (margin 0) does not know.
"""

import dataclasses
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from workbench import hardware
from workbench.geometry.paths import dense_configurations
from workbench.motion import plan
from workbench.planning.request import PlanRequest
from workbench.session import save_session, session_from_motions
from workbench.timing import retime
from workbench.workspace import Workspace

REPO = Path(__file__).resolve().parent.parent
VENV = Path(os.environ.get("FRANKA_SIM_VENV", REPO / ".venv-franka-sim"))
RUNNER = REPO / "tests" / "franka_sim" / "stream.py"
FR3_SCENE = REPO / "scenes" / "bimanual_shelf_fr3.toml"
SEEDS = {"flat": 0, "euclidean": 0, "kinetic": 0}  # B->T explicit, max_iterations ITERATIONS: valid paths
ITERATIONS = 10000
SIM_SAFETY = 0.6
SIM_RATE_SHARE = 0.5
RUNNER_TIMEOUT = 240.0
LIBFRANKA_RATE_ERRORS = ("joint_motion_generator_velocity_discontinuity",
                         "joint_motion_generator_acceleration_discontinuity", "joint_velocity_violation",
                         "joint_motion_generator_velocity_limits_violation")


def venv_python() -> Path:
    """The franka-sim venv's interpreter; fails the test (no skip) when the venv is missing or broken."""
    python = VENV / "bin" / "python"
    detail = "missing"
    if python.exists():
        probe = subprocess.run([str(python), "-c", "import franka_sim, pylibfranka"], capture_output=True, text=True)
        detail = "" if probe.returncode == 0 else f"broken ({probe.stderr.strip()[-300:]})"
    if detail:
        pytest.fail(f"the franka-sim venv at {VENV} is {detail}: run `bash .ci/franka_sim_env.sh` first "
                    f"(it installs franka-sim==1.1.7 pylibfranka==0.21.3 there)")
    return python


def plan_bt(ws: Workspace, metric: str):
    """The B->T plan for `metric`: its listed seed first, then others, each capped at ITERATIONS iterations. The
    FR3 scene plans with a 60 mm margin between links of one arm, clear of franka-sim's 50 mm self-collision reflex."""
    for seed in dict.fromkeys([SEEDS[metric], *range(8)]):
        out = plan(PlanRequest("B", "T", "explicit", metric, budget=600, seed=seed, max_iterations=ITERATIONS,
                               scene_path=str(FR3_SCENE)), ws)
        if out.success:
            return out
    pytest.fail(f"no B->T {metric} plan on the FR3 scene in 8 seeds: {out.message}")


def break_export(good: Path, broken: Path) -> None:
    """A copy of `good` with a 0.05 rad step on the left arm's joint 4 halfway through, and the right arm's motion
    played twice as fast (its samples, every other one)."""
    broken.mkdir()
    for name in hardware.EXPORT_FILES:
        (broken / name).write_bytes((good / name).read_bytes())
    for side in ("left", "right"):
        with np.load(broken / f"{side}.npz") as npz:
            arm = {k: npz[k].copy() for k in hardware.ARM_FIELDS}
        q = arm["q"]
        if side == "left":
            q[len(q) // 2:, 3] += 0.05
        else:
            fast = q[::2]
            arm["q"] = np.vstack([fast, np.repeat(fast[-1:], len(q) - len(fast), axis=0)])
        (broken / f"{side}.npz").write_bytes(hardware._arm_npz(arm))
        (broken / f"{side}.csv").write_bytes(hardware._arm_csv(arm))


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """Exports per case (the metrics and "broken"), the runner's verdicts {(case, arm): verdict} and the sim's own
    violation lines per arm."""
    python = venv_python()
    ws = Workspace.load(FR3_SCENE)
    folder = tmp_path_factory.mktemp("franka_sim")
    lim = ws.robot.limits
    sim_limits = dataclasses.replace(lim, ddq_max=SIM_RATE_SHARE * lim.ddq_max,
                                     dddq_max=SIM_RATE_SHARE * lim.dddq_max)
    exports = {}
    for metric in SEEDS:
        out = plan_bt(ws, metric)
        session = session_from_motions([out], ws.scene, name=f"bt_{metric}")
        traj = retime(dense_configurations(ws.explicit, out.path), sim_limits, safety=SIM_SAFETY)
        session.results[0] = dataclasses.replace(session.results[0], trajectory_t=traj.t, trajectory_q=traj.q,
                                                 trajectory_dq=traj.dq, trajectory_ddq=traj.ddq)
        exports[metric] = hardware.export_session(save_session(session, folder), folder / f"export_{metric}")
    exports["broken"] = folder / "export_broken"
    break_export(exports["euclidean"], exports["broken"])
    runner = subprocess.Popen([str(python), str(RUNNER), *(f"{name}={path}" for name, path in exports.items())],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        stdout, stderr = runner.communicate(timeout=RUNNER_TIMEOUT)
    except subprocess.TimeoutExpired:
        runner.terminate()  # the runner stops its servers and clients on SIGTERM
        stdout, stderr = runner.communicate(timeout=30)
        pytest.fail(f"the runner took over {RUNNER_TIMEOUT:g} s:\n{stdout}\n{stderr}")
    assert runner.returncode == 0, f"runner failed ({runner.returncode}):\n{stdout}\n{stderr}"
    lines = [json.loads(line) for line in stdout.splitlines() if line.strip()]
    verdicts = {(v["case"], v["arm"]): v for v in lines if "case" in v}
    server = {v["arm"]: v["server_violations"] for v in lines if "server_violations" in v}
    return {"exports": exports, "verdicts": verdicts, "server": server}


@pytest.mark.parametrize("metric", list(SEEDS))
def test_export_passes_the_offline_validator(sim, metric):
    report = json.loads((sim["exports"][metric] / "validation.json").read_text())
    assert report["ok"], report["violations"]
    assert report["robot_model"] == "fr3"
    for arm in report["arms"].values():
        assert arm["timing"]["envelope_ratio"] <= SIM_SAFETY + 1e-9
        assert arm["timing"]["acc_ratio"] <= SIM_SAFETY * SIM_RATE_SHARE + 1e-9


@pytest.mark.parametrize("metric", list(SEEDS))
def test_both_arms_run_the_export_to_the_end(sim, metric):
    for arm in ("left", "right"):
        v = sim["verdicts"][(metric, arm)]
        assert v["ok"] and v["reached_end"] and v["sent"] == v["samples"], (v, sim["server"][arm])
        assert v["error"] is None
        assert v["start_offset_rad"] < 0.01 and v["final_error_rad"] < 0.01  # the arm followed, and stopped there


def test_broken_export_is_rejected_offline_and_by_libfranka(sim):
    violations = hardware.validate(sim["exports"]["broken"]).violations
    assert any(v.startswith("left arm joint 4: acceleration reaches") for v in violations), violations
    # the right arm at twice the speed: 2x velocity, 4x acceleration, 8x jerk; which limit breaks first depends on
    # how close the retimed motion runs to each
    assert any(v.startswith("right arm joint") and any(f"{kind} reaches" in v for kind in ("velocity", "acceleration",
                                                                                             "jerk"))
               for v in violations), violations
    left, right = sim["verdicts"][("broken", "left")], sim["verdicts"][("broken", "right")]
    assert not left["ok"] and "joint_motion_generator_velocity_discontinuity" in left["error"], left
    assert "ControlException: libfranka: Move command aborted: motion aborted by reflex!" in left["error"]
    assert left["sent"] == pytest.approx(left["samples"] // 2 + 1, abs=2)  # aborted at the step, not before
    assert not right["ok"] and any(name in right["error"] for name in LIBFRANKA_RATE_ERRORS), right
