"""BimanualPanda: one pinocchio model of both arms (fingers locked), its kinematics, mass matrix and limits.

The scene's `robot.model` picks the limits: "panda" (Franka Emika Panda, FER) or "fr3" (Franka Research 3: the same
kinematics and meshes here, its own joint ranges and rate limits). Both arms come from the example-robot-data URDF,
renamed with `left_`/`right_` prefixes and fixed to the world at the scene's base poses, so one forward-kinematics
call serves both arms and CRBA returns the block-diagonal mass matrix of the pair (compiled,
`workbench.kernels.dynamics`, with pinocchio's CRBA as its reference). Joint vector q (14,): left arm
0-6, then right arm 7-13, radians. Hand frame: `panda_hand_tcp`. The book is a frame (`book`, at its centre) carried
by the left hand.
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from workbench.kernels.dynamics import mass_matrix_batch
from workbench.scene import Scene, robots_dir

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
SIDES = ("left", "right")
_LOWER_14 = np.tril_indices(14, -1)  # strictly lower triangle of a 14x14 matrix


@dataclass(frozen=True)
class VelocityEnvelope:
    """Position-dependent joint velocity limits, as libfranka >= 0.10 computes them for the FR3 (per joint, (n,)):
    `v_max` cap (rad/s), `v_offset` (rad/s), `deceleration` (rad/s^2), the position range `q_lo`, `q_hi` (rad) they
    are measured from, and the `tolerance` (rad/s) subtracted from the result."""

    v_max: np.ndarray
    v_offset: np.ndarray
    deceleration: np.ndarray
    q_lo: np.ndarray
    q_hi: np.ndarray
    tolerance: float

    def bounds(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) velocity limits (rad/s), each shaped like Q (..., n) rad, lower <= 0 <= upper: a velocity
        dq is allowed at Q when lower <= dq <= upper.

        upper = max(0, min(v_max, max(0, sqrt(2 deceleration (q_hi - q)) - v_offset)) - tolerance), lower its mirror
        image: libfranka's formula, clamped to 0 at the ends of the range as franka_sim does (limits/tables.py
        upper_joint_velocity_limits, lower_joint_velocity_limits).
        """
        Q = np.asarray(Q, dtype=float)
        up = np.sqrt(np.maximum(0.0, 2.0 * self.deceleration * (self.q_hi - Q)))
        down = np.sqrt(np.maximum(0.0, 2.0 * self.deceleration * (Q - self.q_lo)))
        upper = np.minimum(self.v_max, np.maximum(0.0, up - self.v_offset)) - self.tolerance
        lower = np.maximum(-self.v_max, np.minimum(0.0, self.v_offset - down)) + self.tolerance
        return np.minimum(lower, 0.0), np.maximum(upper, 0.0)


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits for the 14 joints (left then right) of one robot model (`panda_limits`, `fr3_limits`):
    position (rad), velocity (rad/s), acceleration (rad/s^2), jerk (rad/s^3), torque (N m), and for the FR3 the
    position-dependent velocity envelope (None: `dq_max` holds everywhere)."""

    q_lo: np.ndarray
    q_hi: np.ndarray
    dq_max: np.ndarray
    ddq_max: np.ndarray
    dddq_max: np.ndarray
    tau_max: np.ndarray
    velocity_envelope: VelocityEnvelope | None = None


PANDA_LIMITS_7 = {
    "q_lo": [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973],
    "q_hi": [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973],
    "dq_max": [2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100],
    "ddq_max": [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0],
    "dddq_max": [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0],
    "tau_max": [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0],
}


# FR3. Positions: Franka's FR3 datasheet, the same numbers as the `range` of MuJoCo Menagerie's franka_fr3/fr3.xml
# (bundled in the franky-sim 1.0.4 wheel). franka_sim 1.1.7's limits/tables.py (JOINT_POSITION_LIMITS, read from the
# fr3.urdf it serves over GetRobotModel) has slightly wider ranges, by 3.6-8.1 mrad: +-2.7501, +-1.7918, +-2.9065,
# [-3.0481, -0.1458], +-2.8101, [0.54092, 4.5205], +-3.0196; the tighter datasheet values are kept here.
# Velocity, acceleration, jerk and torque agree with tables.py (POSITION_BASED_VELOCITY_LIMITS max_velocity,
# MAX_JOINT_ACCELERATION, MAX_JOINT_JERK = libfranka >= 0.10 kMaxJointAcceleration / kMaxJointJerk, MAX_TORQUE).
FR3_LIMITS_7 = {
    "q_lo": [-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159],
    "q_hi": [2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159],
    "dq_max": [2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26],
    "ddq_max": [10.0] * 7,
    "dddq_max": [5000.0] * 7,
    "tau_max": [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0],
}

# The FR3's position-based velocity envelope (libfranka >= 0.10: JointVelocityLimitsConfig,
# src/joint_velocity_limits.cpp getUpper/LowerJointVelocityLimits), ported from franka_sim 1.1.7 limits/tables.py:
# per joint (max_velocity rad/s, velocity_offset rad/s, deceleration_limit rad/s^2) = POSITION_BASED_VELOCITY_LIMITS
# (the served fr3.urdf's <position_based_velocity_limits>), the position limits it is measured from =
# JOINT_POSITION_LIMITS (that URDF's <limit>), tolerance kJointVelocityLimitsTolerance = kLimitEps = 1e-3 rad/s (an
# FR3 has no packet-loss term).
FR3_ENVELOPE_7 = {
    "v_max": [2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26],
    "v_offset": [0.30, 0.20, 0.20, 0.30, 0.35, 0.35, 0.35],
    "deceleration": [6.0, 2.585, 3.5, 4.0, 17.0, 5.5, 17.0],
    "q_lo": [-2.7501, -1.7918, -2.9065, -3.0481, -2.8101, 0.54092, -3.0196],
    "q_hi": [2.7501, 1.7918, 2.9065, -0.1458, 2.8101, 4.5205, 3.0196],
}
FR3_ENVELOPE_TOLERANCE = 1e-3
ROBOT_MODELS = ("panda", "fr3")


def panda_limits() -> JointLimits:
    """Panda (FER) limits tiled for both arms (libfranka 0.9 rate_limiting.h, franka_ros joint_limits.yaml)."""
    return JointLimits(**{k: np.tile(np.array(v, dtype=float), 2) for k, v in PANDA_LIMITS_7.items()})


def fr3_limits() -> JointLimits:
    """FR3 limits tiled for both arms, with the FR3's position-dependent velocity envelope (sources: FR3_LIMITS_7,
    FR3_ENVELOPE_7)."""
    envelope = VelocityEnvelope(**{k: np.tile(np.array(v, dtype=float), 2) for k, v in FR3_ENVELOPE_7.items()},
                                tolerance=FR3_ENVELOPE_TOLERANCE)
    return JointLimits(**{k: np.tile(np.array(v, dtype=float), 2) for k, v in FR3_LIMITS_7.items()},
                       velocity_envelope=envelope)


def limits_for(model: str) -> JointLimits:
    """The JointLimits of robot model `model` ("panda" or "fr3"); ValueError for anything else."""
    if model == "panda":
        return panda_limits()
    if model == "fr3":
        return fr3_limits()
    raise ValueError(f"unknown robot model {model!r}; expected one of {', '.join(ROBOT_MODELS)}")


def bimanual_urdf(scene: Scene) -> str:
    """URDF text of both arms: every link and joint prefixed `left_`/`right_`, each `panda_link0` fixed to `world`."""
    source = ET.parse(scene.urdf_path).getroot()
    root = ET.Element("robot", name="bimanual_panda")
    ET.SubElement(root, "link", name="world")
    for side, base in zip(SIDES, (scene.base_left, scene.base_right), strict=True):
        for elem in source:
            if elem.tag not in ("link", "joint"):
                continue
            e = _copy(elem)
            e.set("name", f"{side}_{e.get('name')}")
            for tag in ("parent", "child"):
                for sub in e.iter(tag):
                    sub.set("link", f"{side}_{sub.get('link')}")
            for sub in e.iter("mimic"):
                sub.set("joint", f"{side}_{sub.get('joint')}")
            root.append(e)
        joint = ET.SubElement(root, "joint", name=f"{side}_base_joint", type="fixed")
        rpy = _matrix_rpy(base[:3, :3])
        ET.SubElement(joint, "origin", xyz=" ".join(f"{v:.17g}" for v in base[:3, 3]),
                      rpy=" ".join(f"{v:.17g}" for v in rpy))
        ET.SubElement(joint, "parent", link="world")
        ET.SubElement(joint, "child", link=f"{side}_panda_link0")
    return ET.tostring(root, encoding="unicode")


def _copy(elem: ET.Element) -> ET.Element:
    return ET.fromstring(ET.tostring(elem))


def _matrix_rpy(R: np.ndarray) -> np.ndarray:
    return pin.rpy.matrixToRpy(R)


class BimanualPanda:
    """Kinematic and inertial model of the two arms. Stateless between calls apart from pinocchio's scratch data.

    Attributes: `model`/`data` (pinocchio, nq = nv = 14), `collision_model` (pinocchio GeometryModel with the
    arms' collision meshes, before the collision module adds the shelf and the book), `limits` (JointLimits).
    """

    nq = 14

    def __init__(self, scene: Scene, book_inertia_on_leader: bool = False) -> None:
        self.scene = scene
        xml = bimanual_urdf(scene)
        full = pin.buildModelFromXML(xml)
        package_dirs = [str(robots_dir().parent.parent)]
        geom = pin.buildGeomFromUrdfString(full, xml, pin.GeometryType.COLLISION, package_dirs=package_dirs)
        self.visual_urdf = xml
        lock = [full.getJointId(f"{s}_panda_finger_joint{k}") for s in SIDES for k in (1, 2)]
        q_ref = pin.neutral(full)
        for jid in lock:
            q_ref[full.joints[jid].idx_q] = scene.finger_opening
        self.model, self.collision_model = pin.buildReducedModel(full, geom, lock, q_ref)
        names = [self.model.names[j] for j in range(1, self.model.njoints)]
        expected = [f"{s}_{j}" for s in SIDES for j in ARM_JOINTS]
        if names != expected:
            raise RuntimeError(f"unexpected joint order in the bimanual model: {names}")
        self.tcp_frame = {s: self.model.getFrameId(f"{s}_panda_hand_tcp") for s in SIDES}
        self.joint7 = {s: self.model.getJointId(f"{s}_panda_joint7") for s in SIDES}
        left_tcp = self.model.frames[self.tcp_frame["left"]]
        book_in_joint = left_tcp.placement * pin.SE3(np.linalg.inv(scene.tcp_left_in_book))
        self.book_frame = self.model.addFrame(
            pin.Frame("book", self.joint7["left"], self.tcp_frame["left"], book_in_joint, pin.FrameType.OP_FRAME)
        )
        self.book_in_joint7 = book_in_joint
        if book_inertia_on_leader:
            inertia = pin.Inertia(scene.book_mass, np.zeros(3), np.diag(scene.book_inertia))
            self.model.appendBodyToJoint(self.joint7["left"], inertia, book_in_joint)
        self.data = self.model.createData()
        self.limits = limits_for(scene.robot_model)

    # ----------------------------------------------------------------------------------------------- kinematics
    def tcp_poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World poses (4x4) of the left and right `panda_hand_tcp` frames."""
        pin.forwardKinematics(self.model, self.data, q)
        return (
            pin.updateFramePlacement(self.model, self.data, self.tcp_frame["left"]).homogeneous,
            pin.updateFramePlacement(self.model, self.data, self.tcp_frame["right"]).homogeneous,
        )

    def tcp_placements(self, q: np.ndarray) -> tuple[pin.SE3, pin.SE3]:
        """World poses (pin.SE3) of the left and right `panda_hand_tcp` frames."""
        pin.forwardKinematics(self.model, self.data, q)
        return (pin.updateFramePlacement(self.model, self.data, self.tcp_frame["left"]),
                pin.updateFramePlacement(self.model, self.data, self.tcp_frame["right"]))

    def tcp_poses_and_jacobians(self, q: np.ndarray) -> tuple[pin.SE3, pin.SE3, np.ndarray, np.ndarray]:
        """World TCP poses (pin.SE3) and body (LOCAL) Jacobians (6x7 each, (v; w) order) of both hands."""
        pin.computeJointJacobians(self.model, self.data, q)
        XL = pin.updateFramePlacement(self.model, self.data, self.tcp_frame["left"])
        XR = pin.updateFramePlacement(self.model, self.data, self.tcp_frame["right"])
        JL = pin.getFrameJacobian(self.model, self.data, self.tcp_frame["left"], pin.ReferenceFrame.LOCAL)
        JR = pin.getFrameJacobian(self.model, self.data, self.tcp_frame["right"], pin.ReferenceFrame.LOCAL)
        return XL, XR, JL[:, :7], JR[:, 7:]

    def tcp_poses_and_full_jacobians(self, q: np.ndarray) -> tuple[pin.SE3, pin.SE3, np.ndarray, np.ndarray]:
        """As `tcp_poses_and_jacobians`, with each hand's body Jacobian over all 14 joints (6x14, zero columns for
        the other arm)."""
        pin.computeJointJacobians(self.model, self.data, q)
        left, right = self.tcp_frame["left"], self.tcp_frame["right"]
        return (
            pin.updateFramePlacement(self.model, self.data, left),
            pin.updateFramePlacement(self.model, self.data, right),
            pin.getFrameJacobian(self.model, self.data, left, pin.ReferenceFrame.LOCAL),
            pin.getFrameJacobian(self.model, self.data, right, pin.ReferenceFrame.LOCAL),
        )

    def book_pose(self, q: np.ndarray) -> np.ndarray:
        """World pose (4x4) of the book's centre frame, carried by the left hand."""
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, self.book_frame).homogeneous

    def book_poses(self, Q: np.ndarray) -> np.ndarray:
        """World poses (N, 4, 4) of the book for configurations Q (N, 14)."""
        return np.stack([self.book_pose(q) for q in Q])

    def book_translation_jacobian(self, q: np.ndarray) -> np.ndarray:
        """Jacobian (3x14) of the book centre's world position: its linear velocity in world axes, m/s per rad/s."""
        J = pin.computeFrameJacobian(self.model, self.data, q, self.book_frame,
                                     pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        return J[:3]

    def kinematic_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The model as arrays for `workbench.kernels.kinematics`: joint placements (14, 4, 4) in the parent joint's
        frame (world for each arm's first joint) and parent indices (14,), -1 for the world. Array index j is joint
        j + 1 of the pinocchio model and q[j]."""
        placements = np.stack([self.model.jointPlacements[j].homogeneous for j in range(1, self.model.njoints)])
        parents = np.array([self.model.parents[j] - 1 for j in range(1, self.model.njoints)], dtype=np.int64)
        for j in range(1, self.model.njoints):
            if self.model.joints[j].shortname() != "JointModelRZ" or self.model.joints[j].idx_q != j - 1:
                raise RuntimeError(f"joint {self.model.names[j]} is not a revolute-z joint at q[{j - 1}]")
        return np.ascontiguousarray(placements), parents

    # ----------------------------------------------------------------------------------------------- dynamics
    @functools.cached_property
    def inertia_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The bodies of the model as arrays for `workbench.kernels.dynamics` (array index j is joint j + 1, as in
        `kinematic_arrays`): mass (14,) kg, centre of mass (14, 3) m and inertia about it (14, 3, 3) kg m^2 in the
        joint's frame, armature (14,) kg m^2. Read once."""
        inertias = [self.model.inertias[j] for j in range(1, self.model.njoints)]
        return (np.array([i.mass for i in inertias]), np.array([i.lever for i in inertias]),
                np.array([i.inertia for i in inertias]), np.array(self.model.armature, dtype=float))

    @functools.cached_property
    def _mass_matrix_args(self) -> tuple[np.ndarray, ...]:
        return (*self.kinematic_arrays(), *self.inertia_arrays)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space mass matrix M(q) (14x14, kg m^2), block diagonal over the two arms (the compiled CRBA of
        `workbench.kernels.dynamics`; `mass_matrix_pinocchio` is its reference)."""
        return self.mass_matrix_batch(np.asarray(q, dtype=np.float64).reshape(1, 14))[0]

    def mass_matrix_batch(self, Q: np.ndarray) -> np.ndarray:
        """M(q) (N, 14, 14) for configurations Q (N, 14) rad, in one compiled call."""
        return mass_matrix_batch(np.ascontiguousarray(Q, dtype=np.float64).reshape(-1, 14), *self._mass_matrix_args)

    def mass_matrix_pinocchio(self, q: np.ndarray) -> np.ndarray:
        """`mass_matrix` from pinocchio's CRBA (the reference of the compiled one)."""
        M = np.array(pin.crba(self.model, self.data, q))  # CRBA fills the upper triangle
        M[_LOWER_14] = M.T[_LOWER_14]
        return M

    # ----------------------------------------------------------------------------------------------- limits
    def within_limits(self, q: np.ndarray, margin: float = 0.0) -> bool:
        """True when every joint lies within its position limits shrunk by `margin` (rad)."""
        return bool(np.all(q >= self.limits.q_lo + margin) and np.all(q <= self.limits.q_hi - margin))

    def within_limits_batch(self, Q: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N,) bool: per configuration of Q (N, 14), within the position limits shrunk by `margin`."""
        return np.all((self.limits.q_lo + margin <= Q) & (self.limits.q_hi - margin >= Q), axis=-1)
