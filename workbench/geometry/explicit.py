"""ExplicitManifold: the leader-follower parameterization q = phi(u) by analytic inverse kinematics.

u (8,) = (q_L (7,), s): the left arm's joints and the right arm's joint 7, radians. The right arm's joints 1-6 come
from `frankik`'s He-Liu analytic IK for the right TCP pose X_R = X_L(q_L) X_grasp at q7 = s, on one fixed branch
selected by its geometric label (sign q2, sign of the wrist factor x5.(O2 - O6) = cos(q5) (a4 (1 - cos q4) - d3 sin q4);
the elbow is He's branch). Every IK result is checked by forward kinematics (residual <= 1e-9); a failed check, a
follower joint outside its limits or a follower closer than `singularity_margin` to a branch boundary puts u outside
the chart. Dphi (14x8) is closed form by the inverse function theorem:

    Dphi = [[I_7, 0], [J6^-1 Ad(X_grasp^-1) J_L^b, -J6^-1 j7], [0, 1]],

with J^b the body (LOCAL) Jacobians of the TCPs and J6, j7 the follower's first six and seventh columns.

frankik's IK is called with is_fr3=False for either robot model (same kinematics): it then drops solutions outside
the Panda's joint ranges, and the model's own limits are applied after it. is_fr3=True would filter with much
narrower ranges (measured: q1 within +-2.29, q6 within [0.85, 4.21]; apparently the FR3's published ranges for
Cartesian motion generators), so for an FR3 the chart keeps the intersection of the Panda's and the FR3's ranges
(follower q6 <= 3.7525 rather than 4.5169).

phi, phi_batch and Dphi run on the compiled kernels of `workbench.kernels.chart` (the same He-Liu geometry written
from the kinematics notes, the same decisions as the frankik path to the last rule: limits, branch label,
singularity margin, FK check; tests/test_kernels_geometry.py checks them against frankik). frankik stays for
`follower_target`, `why_invalid` and the cross-checks.
"""

from __future__ import annotations

import math

import frankik
import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dgesv

from workbench.errors import ChartError
from workbench.kernels import chart as _chart
from workbench.robot import BimanualPanda

A4, D3, D5 = 0.0825, 0.316, 0.384
BETA = math.atan(D3 / A4) + math.atan(D5 / A4)  # He's elbow offset, 2.674586 rad
# panda_hand_tcp -> the frame frankik's IK expects: TCP @ inv(RotZ(-pi/4) TransZ(0.1034)); frankik.fk gives the TCP.
_C, _S = math.cos(-math.pi / 4), math.sin(-math.pi / 4)
_TCP_OFFSET = np.array([[_C, -_S, 0, 0], [_S, _C, 0, 0], [0, 0, 1, 0.1034], [0, 0, 0, 1.0]])
_TCP_TO_IK = np.linalg.inv(_TCP_OFFSET)
FK_RESIDUAL_MAX = 1e-9
# Modified DH rows (alpha, a, d) of the Panda, joints 1-7, then the flange offset d_F = 0.107 (franka-kinematics notes).
_DH = ((0.0, 0.0, 0.333), (-math.pi / 2, 0.0, 0.0), (math.pi / 2, 0.0, 0.316), (math.pi / 2, 0.0825, 0.0),
       (-math.pi / 2, -0.0825, 0.384), (math.pi / 2, 0.0, 0.0), (math.pi / 2, 0.088, 0.0))
L24, L46, A7 = math.hypot(D3, A4), math.hypot(D5, A4), 0.088
# The follower's O7 must lie in this shell around its shoulder O2 = (0, 0, 0.333): |O6 - O2| <= L24 + L46, and
# q4 >= -3.0718 (theta >= q4 - BETA + 2 pi = 0.5368) keeps |O6 - O2| >= 0.2013; O7 = O6 + a7 x6.
_REACH_MAX = L24 + L46 + A7
_REACH_MIN = math.sqrt(L24**2 + L46**2 - 2 * L24 * L46 * math.cos(-3.0718 - BETA + 2 * math.pi)) - A7


def panda_tcp_batch(Q7: np.ndarray) -> np.ndarray:
    """panda_hand_tcp poses (N, 4, 4) in the arm's base frame for joint vectors Q7 (N, 7), vectorized modified DH."""
    n = len(Q7)
    T = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    for i, (alpha, a, d) in enumerate(_DH):
        ca, sa = math.cos(alpha), math.sin(alpha)
        c, s = np.cos(Q7[:, i]), np.sin(Q7[:, i])
        A = np.zeros((n, 4, 4))
        A[:, 0, 0], A[:, 0, 1], A[:, 0, 3] = c, -s, a
        A[:, 1, 0], A[:, 1, 1], A[:, 1, 2], A[:, 1, 3] = s * ca, c * ca, -sa, -sa * d
        A[:, 2, 0], A[:, 2, 1], A[:, 2, 2], A[:, 2, 3] = s * sa, c * sa, ca, ca * d
        A[:, 3, 3] = 1.0
        T = T @ A
    flange = np.eye(4)
    flange[2, 3] = 0.107
    return T @ (flange @ _TCP_OFFSET)


def branch_label(q_arm: np.ndarray) -> tuple[int, int]:
    """Geometric IK-branch label (sign q2, sign wrist factor) of one arm's configuration(s) (..., 7)."""
    q_arm = np.asarray(q_arm)
    return int(np.sign(q_arm[..., 1])), int(np.sign(wrist_factor(q_arm)))


def wrist_factor(q_arm: np.ndarray) -> np.ndarray:
    """x5 . (O2 - O6) (m) of configuration(s) (..., 7): the wrist factor of det J_{1:6}; its sign is the wrist label."""
    q4, q5 = q_arm[..., 3], q_arm[..., 4]
    return np.cos(q5) * (A4 * (1.0 - np.cos(q4)) - D3 * np.sin(q4))


def singularity_measure(q_arm: np.ndarray) -> np.ndarray:
    """|det J_{1:6}| / (L24 L46) = |sin q2 sin(theta) x5.(O2 - O6)| (m) of configuration(s) (..., 7); zero on the
    branch boundaries where J_{1:6} is singular (q2 = 0, full stretch, wrist factor 0)."""
    return np.abs(np.sin(q_arm[..., 1]) * np.sin(q_arm[..., 3] - BETA) * wrist_factor(q_arm))


PARAMETER_JOINTS = np.r_[0:7, 13]  # u = q[PARAMETER_JOINTS]: the leader's seven joints, the follower's seventh


class ExplicitManifold:
    """The chart phi: U subset R^8 -> Q (14,) of the bimanual grasp manifold."""

    dim = 8
    ambient_dim = 14
    representation = "explicit"

    def __init__(self, robot: BimanualPanda, singularity_margin: float | None = None) -> None:
        scene = robot.scene
        self.robot = robot
        self.shoulder, self.wrist = scene.branch_shoulder, scene.branch_wrist
        self.singularity_margin = scene.singularity_margin if singularity_margin is None else singularity_margin
        self.grasp = scene.grasp
        # follower IK target in the follower's base frame: B_R^-1 B_L fk(q_L) X_grasp, as frankik's IK frame
        self._pre = np.linalg.solve(scene.base_right, scene.base_left)
        self._post = scene.grasp @ _TCP_TO_IK
        self._ad_grasp_inv = pin.SE3(scene.grasp).inverse().action
        lim = robot.limits
        self.lower, self.upper = lim.q_lo[PARAMETER_JOINTS], lim.q_hi[PARAMETER_JOINTS]
        self._q_lo_f, self._q_hi_f = lim.q_lo[7:], lim.q_hi[7:]
        self._ref = frankik.kQDefault.copy()
        self._lower_list, self._upper_list = self.lower.tolist(), self.upper.tolist()
        self._q_lo_f_list, self._q_hi_f_list = self._q_lo_f.tolist(), self._q_hi_f.tolist()
        self._shoulder_positive, self._wrist_positive = self.shoulder > 0, self.wrist > 0
        placements, parents = robot.kinematic_arrays()
        tcp = np.stack([robot.model.frames[robot.tcp_frame[s]].placement.homogeneous for s in ("left", "right")])
        # arrays of the compiled chart (workbench.kernels.chart.phi_state, phi_frames_state, dphi_state)
        self._frames = np.ascontiguousarray(np.stack([self._pre, self.grasp, _TCP_TO_IK,
                                                      np.linalg.inv(scene.base_right), tcp[0] @ self.grasp, tcp[1]]),
                                            dtype=float)
        limits = np.zeros((6, 8))
        limits[0], limits[1] = self.lower, self.upper
        limits[2, :7], limits[3, :7] = self._q_lo_f, self._q_hi_f
        limits[4, :7], limits[5, :7] = frankik.q_min_panda, frankik.q_max_panda  # frankik's strict filter
        self._limits = limits
        self._shoulder_int, self._wrist_int = int(self.shoulder), int(self.wrist)
        for s in ("left", "right"):
            if robot.model.frames[robot.tcp_frame[s]].parentJoint != robot.joint7[s]:
                raise RuntimeError(f"the {s} TCP frame is not attached to joint 7")
        self._kin = (placements, parents, np.ascontiguousarray(tcp))
        self._ad_grasp_inv = np.ascontiguousarray(self._ad_grasp_inv)

    # ------------------------------------------------------------------------------------------ the chart
    def follower_target(self, q_leader: np.ndarray) -> np.ndarray:
        """Right TCP pose (4x4) that the grasp requires, in the right arm's base frame."""
        return self._pre @ frankik.fk(q_leader) @ self.grasp

    def try_phi(self, u: np.ndarray, margin: float | None = None) -> np.ndarray | None:
        """phi(u) (14,), or None when u lies outside the chart (limits, no IK on the branch, FK check, singularity).
        `margin` overrides `singularity_margin` (0: the branch itself, for measuring curves that planning checked
        only at discrete states).

        The hot path of the explicit planner: one call of the compiled chart (`workbench.kernels.chart.phi_state`).
        """
        q = np.empty(14)
        m = self.singularity_margin if margin is None else margin
        if _chart.phi_one(np.ascontiguousarray(u, dtype=np.float64), self._frames, self._limits, self._shoulder_int,
                          self._wrist_int, float(m), q):
            return q
        return None

    def try_phi_frankik(self, u: np.ndarray, margin: float | None = None) -> np.ndarray | None:
        """`try_phi` on frankik's He-Liu IK, in Python: the reference the compiled chart is tested against.

        The follower target X_R = pre fk(q_L) X_grasp, frankik's ik_full at q7 = u[7] (rows filtered strictly by the
        Panda's ranges), then the first row on the chart's branch label; rejected within `margin` of a branch
        boundary, outside the model's limits, or when its FK residual exceeds FK_RESIDUAL_MAX.
        """
        ul = u.tolist()
        for x, lo, hi in zip(ul, self._lower_list, self._upper_list, strict=True):
            if not lo <= x <= hi:
                return None
        goal = self._pre @ frankik.fk(u[:7]) @ self.grasp
        sols = frankik.ik_full(goal @ _TCP_TO_IK, self._ref, ul[7], False)
        for row in sols.tolist():
            q2, q4, q5 = row[1], row[3], row[4]
            if q2 != q2 or (q2 > 0) != self._shoulder_positive:
                continue
            w = math.cos(q5) * (A4 * (1.0 - math.cos(q4)) - D3 * math.sin(q4))
            if (w > 0) != self._wrist_positive:
                continue
            if abs(math.sin(q2) * math.sin(q4 - BETA) * w) < (self.singularity_margin if margin is None else margin):
                return None
            for x, lo, hi in zip(row, self._q_lo_f_list, self._q_hi_f_list, strict=True):
                if not lo <= x <= hi:
                    return None
            qf = np.array(row)
            if np.abs(frankik.fk(qf) - goal).max() > FK_RESIDUAL_MAX:
                return None
            return np.concatenate((u[:7], qf))
        return None

    def phi(self, u: np.ndarray, margin: float | None = None) -> np.ndarray:
        """phi(u) (14,); ChartError when u is outside the chart (`margin` as in `try_phi`)."""
        q = self.try_phi(u, margin)
        if q is None:
            raise ChartError(f"u = {np.round(u, 4).tolist()} lies outside the explicit chart ({self.why_invalid(u)})")
        return q

    def reachable(self, U: np.ndarray) -> np.ndarray:
        """(N,) bool necessary condition for u in the chart, vectorized: the follower's joint-7 origin for the grasp
        pose lies in the shell its arm can reach. False rows are certainly outside the chart; True rows may be. The
        numpy reference of the samplers' compiled test (`kernels.chart.within_reach`, which has no lower bound)."""
        goal = self._pre @ panda_tcp_batch(U[:, :7]) @ self.grasp
        flange = goal @ _TCP_TO_IK  # the frame frankik's IK takes; O7 = flange origin - 0.107 z
        o7 = flange[:, :3, 3] - 0.107 * flange[:, :3, 2]
        o7[:, 2] -= 0.333
        r = np.linalg.norm(o7, axis=1)
        inside = np.all((U >= self.lower) & (U <= self.upper), axis=1)
        return inside & (r <= _REACH_MAX + 1e-9) & (r >= _REACH_MIN - 1e-9)

    @property
    def kernel_args(self) -> tuple:
        """The chart's arguments for the compiled kernels after u: (frames, limits, shoulder, wrist, margin)."""
        return self._frames, self._limits, self._shoulder_int, self._wrist_int, float(self.singularity_margin)

    @property
    def dphi_kernel_args(self) -> tuple:
        """Dphi's arguments for the compiled kernels after q: (placements, parents, tcp, ad_grasp_inv)."""
        return (*self._kin, self._ad_grasp_inv)

    def phi_batch(self, U: np.ndarray, margin: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """phi of each row of U (N, 8): configurations (N, 14) (NaN rows outside the chart) and a (N,) bool mask
        (`margin` as in `try_phi`). One call of the compiled chart for the whole batch."""
        U = np.ascontiguousarray(U, dtype=np.float64).reshape(-1, 8)
        m = self.singularity_margin if margin is None else margin
        return _chart.phi_batch(U, self._frames, self._limits, self._shoulder_int, self._wrist_int, float(m))

    def phi_draws(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`phi_batch` (at the chart's margin) for a sampler's draws U (N, 8), the same (Q, ok): each row first
        tested by the compiled reach shell (`kernels.chart.within_reach`), which rejects most of a box's draws at a
        third of phi's cost."""
        U = np.ascontiguousarray(U, dtype=np.float64).reshape(-1, 8)
        return _chart.phi_draws(U, *self.kernel_args)

    def why_invalid(self, u: np.ndarray) -> str:
        """A sentence saying why u is outside the chart (for error messages)."""
        if np.any(u < self.lower) or np.any(u > self.upper):
            bad = int(np.argmax((u < self.lower) | (u > self.upper)))
            return f"parameter {bad} = {u[bad]:.4f} is outside its joint limits [{self.lower[bad]}, {self.upper[bad]}]"
        sols = frankik.ik_full(self.follower_target(u[:7]) @ _TCP_TO_IK, self._ref, float(u[7]), False)
        sols = sols[np.isfinite(sols[:, 0])]
        if len(sols) == 0:
            return "the right arm has no IK solution within its limits for this grasp pose and q7"
        labels = {(int(np.sign(s[1])), int(np.sign(wrist_factor(s)))) for s in sols}
        if (self.shoulder, self.wrist) not in labels:
            return f"no IK solution on branch {(self.shoulder, self.wrist)} (found {sorted(labels)})"
        return "the right arm is within the singularity margin of a branch boundary, or fails the FK check"

    def is_valid(self, u: np.ndarray) -> bool:
        """True when u lies in the chart's domain."""
        return self.try_phi(u) is not None

    def chart(self, q: np.ndarray) -> np.ndarray:
        """phi^-1(q) = (q_L, q_R7) (8,) for a configuration q (14,) on the manifold and on the chart's branch."""
        if branch_label(q[7:]) != (self.shoulder, self.wrist):
            raise ChartError(f"the right arm's IK branch {branch_label(q[7:])} is not the chart's "
                             f"{(self.shoulder, self.wrist)}")
        return np.asarray(q, dtype=float)[PARAMETER_JOINTS]

    # ------------------------------------------------------------------------------------------ points and curves
    # What callers ask the manifold instead of branching on its representation (the implicit manifold answers the
    # same questions). A planning point x is u (8,); its local curve to y is the chord in u, mapped through phi.
    point_dim = 8

    def configuration(self, x: np.ndarray) -> np.ndarray:
        """q (14,) of the planning point x = u; ChartError outside the chart."""
        return self.phi(np.asarray(x, dtype=float))

    def configurations(self, X: np.ndarray) -> np.ndarray:
        """q (N, 14) of planning points X (N, 8); ChartError naming the first one outside the chart."""
        X = np.asarray(X, dtype=float)
        Q, ok = self.phi_batch(X)
        if not ok.all():
            k = int(np.argmin(ok))
            raise ChartError(f"waypoint {k} of {len(ok)} lies outside the explicit chart (u = "
                             f"{np.round(X[k], 4).tolist()}): {self.why_invalid(X[k])}")
        return Q

    def point_of(self, q: np.ndarray) -> np.ndarray:
        """The planning point u (8,) of a configuration on the chart's branch (`chart`)."""
        return self.chart(np.asarray(q, dtype=float))

    def stored_parameters(self, path: np.ndarray) -> np.ndarray | None:
        """What a session stores beside a path's configurations to restore its planning points: u itself."""
        return np.ascontiguousarray(path, dtype=np.float64)

    def path_from_stored(self, q: np.ndarray, u: np.ndarray | None) -> np.ndarray:
        """A path's planning points from what a session stored (`stored_parameters`); the chart of q without u."""
        return np.asarray(u, dtype=float) if u is not None else np.array([self.chart(x) for x in q])

    def curve_points(self, a: np.ndarray, b: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Planning points (K, 8) of the local curve from a to b at parameters t (K,) in [0, 1], and (K,) bool
        whether each lies in the manifold's domain (the chord always does; phi may still fail there)."""
        t = np.asarray(t, dtype=float)[:, None]
        return a + t * (b - a), np.ones(len(t), dtype=bool)

    def curve_configurations(self, a: np.ndarray, b: np.ndarray, t: np.ndarray,
                             margin: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """q (K, 14) along the local curve at t (K,) and (K,) bool whether phi exists there (`margin` as in
        `try_phi`); one compiled call."""
        return self.phi_batch(self.curve_points(a, b, t)[0], margin)

    def curve_configuration_reference(self, a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray | None:
        """q (14,) on the local curve at t from the reference implementation (frankik's IK), or None."""
        return self.try_phi_frankik(a + t * (b - a))

    def step_velocities(self, P0: np.ndarray, P1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For short steps P0 -> P1 (K, 8): the configurations (K, 14) at their chord midpoints and the joint
        displacements (K, 14) Dphi(mid) (P1 - P0), whose G-norms sum to the steps' induced length. The midpoints
        are taken on the chart's branch without its singularity margin (they lie between checked states). ChartError
        when one is outside the branch."""
        Q, ok = self.phi_batch(0.5 * (P0 + P1), margin=0.0)
        if not ok.all():
            raise ChartError("a sub-step midpoint of the path lies outside the explicit chart's branch")
        return Q, np.einsum("kij,kj->ki", self.dphi_batch(Q), P1 - P0)

    # ------------------------------------------------------------------------------------------ differential
    def dphi_at(self, q: np.ndarray) -> np.ndarray:
        """Dphi (14x8) at the configuration q = phi(u), by the inverse function theorem (compiled kernel)."""
        D = np.empty((14, 8))
        if _chart.dphi_one(np.ascontiguousarray(q, dtype=np.float64), *self._kin, self._ad_grasp_inv, D):
            return D
        return self.dphi_at_pinocchio(q)  # J6 exactly singular: LAPACK's answer, as before

    def dphi_at_pinocchio(self, q: np.ndarray) -> np.ndarray:
        """`dphi_at` from pinocchio's Jacobians and LAPACK: the reference the compiled Dphi is tested against."""
        _, _, JL, JR = self.robot.tcp_poses_and_jacobians(q)
        rhs = np.empty((6, 8))
        rhs[:, :7] = self._ad_grasp_inv @ JL
        rhs[:, 7] = -JR[:, 6]
        D = np.zeros((14, 8))
        D[:7, :7] = np.eye(7)
        D[7:13] = dgesv(JR[:, :6], rhs)[2]
        D[13, 7] = 1.0
        return D

    def dphi_batch(self, Q: np.ndarray) -> np.ndarray:
        """Dphi (N, 14, 8) at configurations Q (N, 14) on the chart (NaN where the follower's J6 is exactly
        singular)."""
        Q = np.ascontiguousarray(Q, dtype=np.float64).reshape(-1, 14)
        return _chart.dphi_batch(Q, *self._kin, self._ad_grasp_inv)[0]

    def phi_dphi(self, u: np.ndarray, margin: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(phi(u) (14,), Dphi(u) (14x8)); ChartError outside the chart (`margin` as in `try_phi`)."""
        q = self.phi(u, margin)
        return q, self.dphi_at(q)

    def dphi(self, u: np.ndarray) -> np.ndarray:
        """Dphi(u) (14x8)."""
        return self.phi_dphi(u)[1]

    # ------------------------------------------------------------------------------------------ retraction
    @staticmethod
    def retract(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The chart's retraction: u + v."""
        return u + v

    @staticmethod
    def inverse_retract(u: np.ndarray, u_target: np.ndarray) -> np.ndarray:
        """The chart's inverse retraction: u' - u."""
        return u_target - u

    def sample(self, rng: np.random.Generator, n: int, max_tries: int | None = None) -> np.ndarray:
        """n chart points (n, 8) drawn uniformly from the parameter box and kept when inside the chart (`phi_draws`:
        the compiled reach test, then phi)."""
        out: list[np.ndarray] = []
        tries = 0
        limit = max_tries if max_tries is not None else 200 * n + 1000
        while len(out) < n and tries < limit:
            U = rng.uniform(self.lower, self.upper, size=(256, 8))
            tries += len(U)
            for u in U[self.phi_draws(U)[1]]:
                out.append(u)
                if len(out) == n:
                    break
        if len(out) < n:
            raise ChartError(f"found only {len(out)} of {n} chart points in {tries} uniform samples")
        return np.array(out)
