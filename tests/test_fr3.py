import dataclasses

import numpy as np
import pytest

from workbench.robot import FR3_ENVELOPE_7, fr3_limits, limits_for, panda_limits
from workbench.scene import DEFAULT_SCENE, load_scene
from workbench.timing import check, retime
from workbench.workspace import Workspace

FR3_SCENE = DEFAULT_SCENE.with_name("bimanual_shelf_fr3.toml")


@pytest.fixture(scope="module")
def fr3_ws() -> Workspace:
    return Workspace.load(FR3_SCENE)


def test_fr3_limits_are_the_datasheet_values():
    lim = fr3_limits()
    np.testing.assert_array_equal(lim.q_lo[:7], [-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159])
    np.testing.assert_array_equal(lim.q_hi[7:], [2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159])
    np.testing.assert_array_equal(lim.dq_max, np.tile([2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26], 2))
    assert np.all(lim.ddq_max == 10.0) and np.all(lim.dddq_max == 5000.0)
    # franka_sim's envelope ranges (from the URDF it serves) enclose the datasheet ranges by 3.6-8.1 mrad
    margin = np.concatenate([lim.q_lo[:7] - FR3_ENVELOPE_7["q_lo"], FR3_ENVELOPE_7["q_hi"] - lim.q_hi[:7]])
    assert np.all((margin > 0.0035) & (margin < 0.0085))
    np.testing.assert_array_equal(limits_for("panda").dddq_max, panda_limits().dddq_max)
    with pytest.raises(ValueError, match="unknown robot model"):
        limits_for("ur5")


def test_envelope_is_libfrankas_position_based_limit():
    env = fr3_limits().velocity_envelope
    mid = (env.q_lo + env.q_hi) / 2
    lower, upper = env.bounds(mid)
    np.testing.assert_allclose(upper, env.v_max - 1e-3)  # far from both ends: the cap, less the tolerance
    np.testing.assert_allclose(lower, -(env.v_max - 1e-3))
    q = env.q_hi - 0.1  # 0.1 rad below the upper end: sqrt(2 d 0.1) - offset - tolerance, moving up
    lower, upper = env.bounds(q)
    np.testing.assert_allclose(upper, np.minimum(env.v_max, np.sqrt(0.2 * env.deceleration) - env.v_offset) - 1e-3)
    np.testing.assert_allclose(lower, -(env.v_max - 1e-3))  # moving away from it: not limited
    lower, upper = env.bounds(env.q_hi)
    np.testing.assert_array_equal(upper, 0.0)  # at the end: no motion towards it


def test_scene_model_picks_the_limits(ws, fr3_ws):
    assert load_scene(FR3_SCENE).robot_model == "fr3" and ws.scene.robot_model == "panda"
    np.testing.assert_array_equal(fr3_ws.robot.limits.q_lo, fr3_limits().q_lo)
    assert fr3_ws.robot.limits.velocity_envelope is not None and ws.robot.limits.velocity_envelope is None
    np.testing.assert_array_equal(ws.robot.limits.q_lo, panda_limits().q_lo)
    assert fr3_ws.explicit.lower[5] == 0.5445 and ws.explicit.lower[5] == -0.0175  # the chart's box follows it


def test_fr3_scene_compartments_hold_within_fr3_limits(fr3_ws):
    lim = fr3_ws.robot.limits
    panda = load_scene(DEFAULT_SCENE)
    for name, comp in fr3_ws.scene.compartments.items():
        q = comp.q
        np.testing.assert_array_equal(q, panda.compartments[name].q)  # the Panda scene's, unchanged
        assert np.min(np.minimum(q - lim.q_lo, lim.q_hi - q)) > 0.2
        assert fr3_ws.collision.valid(q)
        np.testing.assert_allclose(fr3_ws.explicit.phi(fr3_ws.explicit.chart(q)), q, rtol=0, atol=1e-10)  # IK precision
        assert np.max(np.abs(fr3_ws.implicit.constraint(q))) < 1e-10


def test_retime_keeps_the_fr3_velocity_envelope():
    lim = fr3_limits()
    env = lim.velocity_envelope
    start = (lim.q_lo + lim.q_hi) / 2
    goal = start.copy()
    goal[0] = lim.q_hi[0] - 0.02  # run joint 1 up to 2 cm short of its end: the envelope must slow it down
    Q = np.linspace(start, goal, 50)
    traj = retime(Q, lim)
    report = check(traj, lim)
    assert report.ok, report.violations()
    assert report.envelope_ratio <= 0.9 + 1e-9 and report.envelope_ratio > 0.8
    v = np.diff(traj.q[:, 0]) / 1e-3
    assert v[-100:].max() < env.bounds(traj.q[-100:-1])[1][:, 0].max()  # slow near the end, as the envelope says
    constant = check(retime(Q, dataclasses.replace(lim, velocity_envelope=None)), lim)
    assert constant.envelope_ratio > 1.0  # the same path timed for dq_max alone breaks the envelope
