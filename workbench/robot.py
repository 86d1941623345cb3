"""BimanualPanda: one pinocchio model of both arms (fingers locked), its kinematics, mass matrix and limits.

Both Pandas come from the example-robot-data URDF, renamed with `left_`/`right_` prefixes and fixed to the world at
the scene's base poses, so one forward-kinematics call serves both arms and CRBA returns the block-diagonal mass
matrix of the pair. Joint vector q (14,): left arm 0-6, then right arm 7-13, radians. Hand frame: `panda_hand_tcp`.
The book is a frame (`book`, at its centre) carried by the left hand.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from workbench.scene import Scene, robots_dir

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
SIDES = ("left", "right")


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits for the 14 joints (left then right): position (rad), velocity (rad/s),
    acceleration (rad/s^2), jerk (rad/s^3) and torque (N m). Panda (FER) datasheet values."""

    q_lo: np.ndarray
    q_hi: np.ndarray
    dq_max: np.ndarray
    ddq_max: np.ndarray
    dddq_max: np.ndarray
    tau_max: np.ndarray


PANDA_LIMITS_7 = {
    "q_lo": [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973],
    "q_hi": [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973],
    "dq_max": [2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100],
    "ddq_max": [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0],
    "dddq_max": [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0],
    "tau_max": [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0],
}


def panda_limits() -> JointLimits:
    """Panda limits tiled for both arms."""
    return JointLimits(**{k: np.tile(np.array(v, dtype=float), 2) for k, v in PANDA_LIMITS_7.items()})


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
        self.limits = panda_limits()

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

    # ----------------------------------------------------------------------------------------------- dynamics
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space mass matrix M(q) (14x14, kg m^2), block diagonal over the two arms (CRBA)."""
        M = pin.crba(self.model, self.data, q)
        return np.triu(M) + np.triu(M, 1).T

    # ----------------------------------------------------------------------------------------------- limits
    def within_limits(self, q: np.ndarray, margin: float = 0.0) -> bool:
        """True when every joint lies within its position limits shrunk by `margin` (rad)."""
        return bool(np.all(q >= self.limits.q_lo + margin) and np.all(q <= self.limits.q_hi - margin))

    def within_limits_batch(self, Q: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N,) bool: per configuration of Q (N, 14), within the position limits shrunk by `margin`."""
        return np.all((self.limits.q_lo + margin <= Q) & (self.limits.q_hi - margin >= Q), axis=-1)
