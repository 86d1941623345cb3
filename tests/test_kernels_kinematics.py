"""The compiled forward kinematics against pinocchio's, for random configurations of both arms."""

import numpy as np
import pinocchio as pin

from workbench.kernels.kinematics import joint_transforms, joint_transforms_batch


def test_joint_transforms_match_pinocchio(ws):
    robot = ws.robot
    placements, parents = robot.kinematic_arrays()
    rng = np.random.default_rng(0)
    Q = rng.uniform(robot.limits.q_lo, robot.limits.q_hi, size=(50, 14))
    batch = joint_transforms_batch(Q, placements, parents)
    data = robot.model.createData()
    for q, T in zip(Q, batch, strict=True):
        pin.forwardKinematics(robot.model, data, q)
        expected = np.stack([data.oMi[j].homogeneous for j in range(1, robot.model.njoints)])
        assert np.max(np.abs(T - expected)) < 1e-12
        assert np.max(np.abs(joint_transforms(q, placements, parents) - expected)) < 1e-12
