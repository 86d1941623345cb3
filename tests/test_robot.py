import frankik
import numpy as np
import pinocchio as pin
import pytest

from workbench.geometry.explicit import _TCP_TO_IK
from workbench.robot import BimanualPanda


def test_frankik_round_trip_against_pinocchio_tcp(ws, rng):
    """frankik's FK is pinocchio's panda_hand_tcp; its IK (on TCP @ inv(offset)) recovers q on He's elbow branch."""
    robot = ws.robot
    lo, hi = robot.limits.q_lo[:7], robot.limits.q_hi[:7]
    data = robot.model.createData()
    recovered = tried = 0
    for _ in range(300):
        q7 = rng.uniform(lo, hi)
        q = np.concatenate([q7, q7])
        pin.framesForwardKinematics(robot.model, data, q)
        T = np.linalg.solve(ws.scene.base_left, data.oMf[robot.tcp_frame["left"]].homogeneous)
        np.testing.assert_allclose(frankik.fk(q7), T, atol=1e-12)
        sols = frankik.ik_full(T @ _TCP_TO_IK, q7, q7[6], False)
        for s in sols[np.isfinite(sols[:, 0])]:
            # frankik snaps a near-vertical shoulder to q2 = 0, which breaks FK: the chart's FK check exists for this
            assert np.max(np.abs(frankik.fk(s) - T)) < 1e-8 or s[1] == 0.0
        if q7[3] < -0.5 and abs(q7[1]) > 0.05:
            tried += 1
            recovered += bool(np.isfinite(sols[:, 0]).any() and np.nanmin(np.abs(sols - q7).max(axis=1)) < 1e-7)
    assert tried > 100 and recovered == tried


def test_mass_matrix_block_diagonal_spd(ws, chart_points):
    for u in chart_points[:10]:
        q = ws.explicit.phi(u)
        M = ws.robot.mass_matrix(q)
        np.testing.assert_array_equal(M, M.T)
        crba = pin.crba(ws.robot.model, ws.robot.model.createData(), q)  # pinocchio fills the upper triangle
        assert np.max(np.abs(np.triu(M) - np.triu(crba))) <= 1e-12 * np.max(np.abs(crba))
        assert np.all(M[:7, 7:] == 0)
        assert np.linalg.eigvalsh(M)[0] > 0


@pytest.mark.parametrize("book_inertia_on_leader", [False, True])
def test_compiled_mass_matrix_matches_pinocchio_crba(ws, book_inertia_on_leader):
    """The compiled CRBA (`workbench.kernels.dynamics`) against pinocchio's on 500 seeded configurations across the
    joint box (the book's inertia on the leader's last body too), to 1e-12 of M's largest entry; the batch equals
    the single calls."""
    robot = BimanualPanda(ws.scene, book_inertia_on_leader=True) if book_inertia_on_leader else ws.robot
    rng = np.random.default_rng(5)
    Q = rng.uniform(robot.limits.q_lo, robot.limits.q_hi, size=(500, 14))
    M = robot.mass_matrix_batch(Q)
    for q, Mk in zip(Q, M, strict=True):
        ref = robot.mass_matrix_pinocchio(q)
        assert np.max(np.abs(Mk - ref)) <= 1e-12 * np.max(np.abs(ref))
    np.testing.assert_array_equal(robot.mass_matrix(Q[3]), M[3])
    assert robot.mass_matrix_batch(np.empty((0, 14))).shape == (0, 14, 14)


def test_book_inertia_on_leader_adds_to_left_block(ws, chart_points):
    with_book = BimanualPanda(ws.scene, book_inertia_on_leader=True)
    q = ws.explicit.phi(chart_points[0])
    diff = with_book.mass_matrix(q) - ws.robot.mass_matrix(q)
    assert np.all(np.linalg.eigvalsh(diff[:7, :7]) > -1e-12) and np.max(diff[:7, :7]) > 1e-4
    np.testing.assert_array_equal(diff[7:, 7:], 0)


def test_limits_tile_the_panda_datasheet(ws):
    lim = ws.robot.limits
    np.testing.assert_array_equal(lim.q_lo[:7], ws.robot.model.lowerPositionLimit[:7])
    np.testing.assert_array_equal(lim.dq_max[:7], ws.robot.model.velocityLimit[:7])
    assert lim.ddq_max.shape == lim.dddq_max.shape == (14,)
    assert lim.dddq_max[1] == 3750.0


def test_book_jacobian_matches_finite_differences(ws, chart_points):
    q = ws.explicit.phi(chart_points[3])
    J = ws.robot.book_translation_jacobian(q)
    fd = np.empty((3, 14))
    for j in range(14):
        dq = np.zeros(14)
        dq[j] = 1e-6
        fd[:, j] = (ws.robot.book_pose(q + dq)[:3, 3] - ws.robot.book_pose(q - dq)[:3, 3]) / 2e-6
    np.testing.assert_allclose(J, fd, atol=1e-8)
