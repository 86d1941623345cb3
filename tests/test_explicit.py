import numpy as np
import pinocchio as pin
import pytest

from workbench.errors import ChartError
from workbench.geometry.explicit import branch_label, singularity_measure, wrist_factor


def test_phi_satisfies_constraint(ws, chart_points):
    for u in chart_points:
        q = ws.explicit.phi(u)
        assert np.max(np.abs(ws.implicit.constraint(q))) <= 1e-10


def test_dphi_matches_finite_differences(ws, chart_points):
    ex = ws.explicit
    eps = 1e-6
    for u in chart_points:
        _q, D = ex.phi_dphi(u)
        fd = np.empty((14, 8))
        for j in range(8):
            du = np.zeros(8)
            du[j] = eps
            qp, qm = ex.try_phi(u + du), ex.try_phi(u - du)
            assert qp is not None and qm is not None
            fd[:, j] = (qp - qm) / (2 * eps)
        assert np.linalg.norm(fd - D) <= 1e-6 * np.linalg.norm(D)


def test_dphi_spans_the_tangent_space(ws, chart_points):
    for u in chart_points[:20]:
        q, D = ws.explicit.phi_dphi(u)
        H = ws.implicit.constraint_jacobian(q)
        assert np.max(np.abs(H @ D)) <= 1e-9 * np.max(np.abs(D))
        assert np.linalg.matrix_rank(D) == 8


def test_branch_label_is_geometric(ws, chart_points):
    """The closed-form wrist factor equals x5.(O2 - O6) read off pinocchio's joint frames of the right arm."""
    robot = ws.robot
    data = robot.model.createData()
    j = {k: robot.model.getJointId(f"right_panda_joint{k}") for k in (2, 5, 6)}
    for u in chart_points[:30]:
        q = ws.explicit.phi(u)
        pin.forwardKinematics(robot.model, data, q)
        O2, O6 = data.oMi[j[2]].translation, data.oMi[j[6]].translation
        x5 = data.oMi[j[5]].rotation[:, 0]
        assert wrist_factor(q[7:]) == pytest.approx(x5 @ (O2 - O6), abs=1e-12)
        assert branch_label(q[7:]) == (ws.scene.branch_shoulder, ws.scene.branch_wrist)
        assert singularity_measure(q[7:]) >= ws.explicit.singularity_margin


def test_chart_inverts_phi(ws, chart_points):
    for u in chart_points[:20]:
        np.testing.assert_array_equal(ws.explicit.chart(ws.explicit.phi(u)), u)


def test_outside_the_chart_is_an_error(ws):
    ex = ws.explicit
    u = ex.chart(ws.scene.compartments["M"].q)
    bad = u.copy()
    bad[3] = 0.5  # beyond the leader's joint-4 limit
    assert ex.try_phi(bad) is None
    with pytest.raises(ChartError, match="outside its joint limits"):
        ex.phi(bad)
    far = u.copy()
    far[1] = -1.7  # within the leader's limits, but the grasp pose moves out of the follower's reach
    assert ex.try_phi(far) is None
    with pytest.raises(ChartError, match="right arm has no IK solution"):
        ex.phi(far)


def test_ik_results_are_checked_by_forward_kinematics(ws, chart_points):
    robot = ws.robot
    for u in chart_points[:20]:
        q = ws.explicit.phi(u)
        XL, XR = robot.tcp_poses(q)
        np.testing.assert_allclose(np.linalg.solve(XL, XR), ws.scene.grasp, atol=1e-9)
