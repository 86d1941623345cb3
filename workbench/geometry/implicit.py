"""ImplicitManifold: the grasp constraint h(q) = 0 and the operations that work with it by projection.

h(q) = log6(X_grasp^-1 X_L(q)^-1 X_R(q)) in R^6, (v; w) order, where X_L, X_R are the world poses of the two
`panda_hand_tcp` frames and X_grasp the right TCP's pose in the left TCP's frame. Its Jacobian H (6x14) is analytic:
H = Jlog6(E) [-Ad(X_R^-1 X_L) J_L^b, J_R^b], with E = X_grasp^-1 X_L^-1 X_R and J^b the body (LOCAL) Jacobians.

h, H and the Newton projection without a metric run on the compiled kernels of `workbench.kernels.projection`
(same kinematics arrays as pinocchio's model, log6/Jlog6 written in numba); the pinocchio versions stay as
`constraint_pinocchio`, `constraint_and_jacobian_pinocchio` and `project_reference`, the references of
tests/test_kernels_geometry.py. The metric-weighted projection stays in numpy.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dposv

from workbench.errors import ProjectionError
from workbench.geometry.metrics import Euclidean, KineticEnergy
from workbench.kernels import projection as _proj
from workbench.kernels.dynamics import NO_BODIES
from workbench.robot import BimanualPanda

INVERSE_RETRACTION_ITERATIONS = 20  # fixed-point steps of `inverse_retract` (and the compiled midpoint distances)


class ProjectionResult(NamedTuple):
    """Outcome of a Newton projection: the final q (14,), whether |h| reached the tolerance, the iterations
    used and the final residual max|h| (m and rad mixed, as h is). A named tuple: a projection costs a few
    microseconds, a frozen dataclass's construction almost one more."""

    q: np.ndarray
    converged: bool
    iterations: int
    residual: float


class _ProjectionSetting:
    """A setting of the Newton projection (`ImplicitManifold.project`), kept as `kind` (float or int: the types the
    compiled projection is compiled for). Setting it rebuilds the manifold's arguments of the compiled call, which
    `project` passes as they are instead of reading and converting five settings on every call (a single projection
    costs ~5 us; the call's Python work is a few tenths of a microsecond of it)."""

    def __init__(self, kind: type) -> None:
        self.kind = kind

    def __set_name__(self, owner: type, name: str) -> None:
        self.slot = "_" + name

    def __get__(self, manifold, owner: type | None = None):
        return self if manifold is None else getattr(manifold, self.slot)

    def __set__(self, manifold, value) -> None:
        setattr(manifold, self.slot, self.kind(value))
        manifold._settings_changed()


_new_tuple = tuple.__new__  # builds a ProjectionResult from a tuple without the named tuple's Python __new__


class ImplicitManifold:
    """Q = {q : h(q) = 0} of dimension 8 in joint space R^14."""

    dim = 8
    ambient_dim = 14
    representation = "implicit"
    tolerance = _ProjectionSetting(float)  # max |h| of a converged projection (m and rad mixed, as h is)
    max_iterations = _ProjectionSetting(int)  # Newton steps before a projection fails
    damping = _ProjectionSetting(float)  # lambda of the damped normal matrix
    max_step = _ProjectionSetting(float)  # rad: a longer Newton step is scaled down to it
    max_displacement = _ProjectionSetting(float)  # rad: a projection that moves a joint further fails

    def __init__(self, robot: BimanualPanda, tolerance: float = 1e-12, max_iterations: int = 30,
                 damping: float = 1e-12, max_step: float = 0.5, max_displacement: float = 1.5) -> None:
        self.robot = robot
        self.grasp_inv = pin.SE3(robot.scene.grasp).inverse()
        placements, parents = robot.kinematic_arrays()
        tcp = np.stack([robot.model.frames[robot.tcp_frame[s]].placement.homogeneous for s in ("left", "right")])
        for s in ("left", "right"):
            if robot.model.frames[robot.tcp_frame[s]].parentJoint != robot.joint7[s]:
                raise RuntimeError(f"the {s} TCP frame is not attached to joint 7")
        # arrays of the compiled constraint (workbench.kernels.projection): model, TCP offsets, X_grasp^-1
        self._kin = (placements, parents, np.ascontiguousarray(tcp), np.ascontiguousarray(self.grasp_inv.homogeneous))
        self._tolerance, self._max_iterations, self._damping = float(tolerance), int(max_iterations), float(damping)
        self._max_step, self._max_displacement = float(max_step), float(max_displacement)
        self._settings_changed()

    def _settings_changed(self) -> None:
        """Rebuild what depends on the projection's settings: the compiled projection's arguments after q,
        (placements, parents, tcp, grasp_inv, tolerance, max_iterations, damping, max_step, max_displacement), those of
        the compiled edge kernels (`projection_kernel_args`) and the damping matrix of the metric-weighted
        projection."""
        settings = (self._tolerance, self._max_iterations, self._damping, self._max_step, self._max_displacement)
        self._project_args = (*self._kin, *settings)
        self._projection_kernel_args = (self._kin[2], self._kin[3], np.array(settings, dtype=float))
        self._damping6 = self._damping * np.eye(6)

    # ------------------------------------------------------------------------------------------ constraint
    def constraint(self, q: np.ndarray) -> np.ndarray:
        """h(q) (6,): grasp error, translation (m) then rotation (rad), in the right TCP's frame."""
        h, _ = _proj.constraint_batch(np.ascontiguousarray(q, dtype=np.float64).reshape(1, 14), *self._kin, False)
        return h[0]

    def constraint_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """h(q) (6,) and H = Dh(q) (6x14), from one kinematics pass."""
        h, H = _proj.constraint_batch(np.ascontiguousarray(q, dtype=np.float64).reshape(1, 14), *self._kin, True)
        return h[0], H[0]

    def constraint_batch(self, Q: np.ndarray, jacobian: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """h (N, 6) of configurations Q (N, 14) and, with `jacobian`, H (N, 6, 14) (else None)."""
        h, H = _proj.constraint_batch(np.ascontiguousarray(Q, dtype=np.float64).reshape(-1, 14), *self._kin,
                                      bool(jacobian))
        return h, (H if jacobian else None)

    def constraint_pinocchio(self, q: np.ndarray) -> np.ndarray:
        """`constraint` from pinocchio's kinematics and log6 (the reference of the compiled one)."""
        XL, XR = self.robot.tcp_placements(q)
        return pin.log6(self.grasp_inv * XL.actInv(XR)).vector

    def constraint_and_jacobian_pinocchio(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`constraint_and_jacobian` from pinocchio's Jacobians, log6 and Jlog6 (the reference)."""
        XL, XR, JL, JR = self.robot.tcp_poses_and_full_jacobians(q)
        rel = XL.actInv(XR)
        E = self.grasp_inv * rel
        return pin.log6(E).vector, pin.Jlog6(E) @ (JR - rel.inverse().action @ JL)

    def constraint_jacobian(self, q: np.ndarray) -> np.ndarray:
        """H = Dh(q) (6x14)."""
        return self.constraint_and_jacobian(q)[1]

    # ------------------------------------------------------------------------------------------ projection
    def project(self, q: np.ndarray, metric=None, tolerance: float | None = None,
                max_iterations: int | None = None) -> ProjectionResult:
        """Newton projection onto Q: q <- q - H^+ h with the pseudoinverse H^+ = H^T (H H^T)^-1, damped by
        lambda = `damping` (the compiled kernel damps K K^T for E's body Jacobian K, H = Jlog6(E) K, which gives
        the same step up to the damping: `workbench.kernels.projection.project_state`).

        With `metric` (an AmbientMetric), the metric-weighted step q <- q - G^-1 H^T (H G^-1 H^T)^-1 h is used
        instead, whose correction is G-orthogonal to the tangent space. Steps longer than `max_step` (rad) are
        scaled down. A projection that moves any joint further than `max_displacement` (rad) from the input has left
        the input's neighbourhood and fails. Never raises: a failure is a result with `converged=False`.
        Without a metric this is one call of the compiled `workbench.kernels.projection.project_state`.
        """
        if metric is not None:
            return self.project_reference(q, metric, tolerance, max_iterations)
        args = self._project_args if tolerance is None and max_iterations is None else \
            self._projection_args(tolerance, max_iterations)
        out = np.empty(14)
        converged, k, residual = _proj.project_one(np.ascontiguousarray(q, dtype=np.float64), *args, out)
        return _new_tuple(ProjectionResult, (out, converged, k, residual))  # numba gives bool, int and float

    def _projection_args(self, tolerance: float | None, max_iterations: int | None) -> tuple:
        """The compiled projection's arguments after q (`_project_args`), with `tolerance` and `max_iterations` in
        place of the manifold's settings where they are given."""
        if tolerance is None and max_iterations is None:
            return self._project_args
        return (*self._kin, self._tolerance if tolerance is None else float(tolerance),
                self._max_iterations if max_iterations is None else int(max_iterations), *self._project_args[-3:])

    @property
    def constraint_kernel_args(self) -> tuple:
        """The constraint's arguments for the compiled kernels after q: (placements (14, 4, 4), parents (14,), tcp
        (2, 4, 4), grasp_inv (4, 4)) (`kernels.projection.constraint_state`, `project_state`)."""
        return self._kin

    @property
    def projection_kernel_args(self) -> tuple:
        """The projection's arguments for the compiled edge kernel: (tcp (2, 4, 4), grasp_inv (4, 4), settings
        (tolerance, max_iterations, damping, max_step, max_displacement)); the model arrays come separately. The
        arrays are the manifold's own, rebuilt when a setting changes: copy before modifying them."""
        return self._projection_kernel_args

    def project_batch(self, X: np.ndarray, tolerance: float | None = None,
                      max_iterations: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`project` (no metric) of each row of X (N, 14): projected configurations (N, 14), converged (N,) bool and
        the final residuals max |h| (N,). One compiled call for the whole batch."""
        Q, converged, _, residual = _proj.project_batch(np.ascontiguousarray(X, dtype=np.float64).reshape(-1, 14),
                                                        *self._projection_args(tolerance, max_iterations))
        return Q, converged, residual

    def midpoint_kernel_args(self, tolerance: float, max_iterations: int = INVERSE_RETRACTION_ITERATIONS) -> tuple:
        """The compiled midpoint distance's arguments after the pair and before the metric
        (`kernels.projection.midpoint_distance_pair`): (placements, parents, tcp, grasp_inv, projection settings,
        tolerance, max_iterations)."""
        return (*self._kin, self.projection_kernel_args[2], float(tolerance), int(max_iterations))

    def _midpoint_args(self, X: np.ndarray, Y: np.ndarray, tolerance: float,
                       max_iterations: int = INVERSE_RETRACTION_ITERATIONS) -> tuple:
        """The arguments of the compiled midpoint kernels for pairs X, Y (N, 14)."""
        return (np.ascontiguousarray(X, dtype=np.float64).reshape(-1, 14),
                np.ascontiguousarray(Y, dtype=np.float64).reshape(-1, 14),
                *self.midpoint_kernel_args(tolerance, max_iterations))

    def midpoint_tangents_batch(self, X: np.ndarray, Y: np.ndarray, tolerance: float = 1e-8,
                                max_iterations: int = INVERSE_RETRACTION_ITERATIONS
                                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The implicit midpoint distance's ingredients (paper eq. 12) for pairs of rows of X, Y (N, 14) on Q, in one
        compiled call: mid = R_x(R_x^-1(y) / 2) (N, 14), d = R_mid^-1(y) - R_mid^-1(x) (N, 14) and ok (N,) bool
        (False where a retraction or inverse retraction fails: NaN rows). `tolerance` (rad, max-abs) and
        `max_iterations` are those of `inverse_retract`; the tangent projector is I - H^T (H H^T)^-1 H (= B B^T)."""
        return _proj.midpoint_tangents_batch(*self._midpoint_args(X, Y, tolerance, max_iterations))

    def midpoint_distance_batch(self, X: np.ndarray, Y: np.ndarray, metric=None,
                                tolerance: float = 1e-8) -> np.ndarray:
        """Midpoint distances (N,) between rows of X and Y (N, 14) on Q: sqrt(d^T G(mid) d) with `midpoint_tangents_
        batch`, G from `metric` (an AmbientMetric; None: Euclidean); inf where a retraction fails. Equals
        InducedGeometry.distance_reference of the implicit representation. Euclidean and kinetic-energy: one
        compiled call that returns the distances (`midpoint_distances_batch`, the mass matrix at each midpoint in
        it); any other metric: the tangents' batch and the metric's `matrix_batch`."""
        if metric is None or isinstance(metric, Euclidean):
            return _proj.midpoint_distances_batch(*self._midpoint_args(X, Y, tolerance), False, *NO_BODIES)
        if isinstance(metric, KineticEnergy):
            return _proj.midpoint_distances_batch(*self._midpoint_args(X, Y, tolerance), True,
                                                  *metric.robot.inertia_arrays)
        mid, d, ok = self.midpoint_tangents_batch(X, Y, tolerance)
        if ok.all():  # the usual case, without masked copies
            return np.sqrt(np.einsum("ij,ijk,ik->i", d, metric.matrix_batch(mid), d))
        out = np.full(len(ok), np.inf)
        if ok.any():
            G = metric.matrix_batch(mid[ok])
            out[ok] = np.sqrt(np.einsum("ij,ijk,ik->i", d[ok], G, d[ok]))
        return out

    def project_reference(self, q: np.ndarray, metric=None, tolerance: float | None = None,
                          max_iterations: int | None = None) -> ProjectionResult:
        """`project` in numpy on pinocchio's h and H: the metric-weighted projection, and the reference the
        compiled projection is tested against (metric None)."""
        tol = self.tolerance if tolerance is None else tolerance
        iters = self.max_iterations if max_iterations is None else max_iterations
        q0 = np.asarray(q, dtype=float)
        q = q0.copy()
        residual = np.inf
        travelled = 0.0  # sum of step sizes: an upper bound of the displacement, checked exactly only when large
        for k in range(iters + 1):
            if k:  # after a step, test convergence on h alone: the Jacobian is only needed for another step
                h = self.constraint_pinocchio(q)
                residual = max(map(abs, h.tolist()))
                if residual <= tol:
                    return ProjectionResult(q, True, k, residual)
            h, H = self.constraint_and_jacobian_pinocchio(q)
            residual = max(map(abs, h.tolist()))  # scalar math: cheaper than numpy reductions on 6 entries
            if residual <= tol:
                return ProjectionResult(q, True, k, residual)
            if k == iters or not residual < 10.0:  # also catches NaN
                break
            if metric is None:
                step = H.T @ dposv(H @ H.T + self._damping6, h)[1]
            else:
                GinvHt = np.linalg.solve(metric.matrix(q), H.T)
                step = GinvHt @ dposv(H @ GinvHt + self._damping6, h)[1]
            norm = max(map(abs, step.tolist()))
            if norm > self.max_step:
                step *= self.max_step / norm
                norm = self.max_step
            q -= step
            travelled += norm
            if travelled > self.max_displacement and np.max(np.abs(q - q0)) > self.max_displacement:
                break
        return ProjectionResult(q, False, k, residual)

    def project_or_raise(self, q: np.ndarray, metric=None) -> np.ndarray:
        """Projected q (14,), or ProjectionError with the residual reached."""
        res = self.project(q, metric)
        if not res.converged:
            raise ProjectionError(
                f"projection onto the grasp constraint failed after {res.iterations} iterations "
                f"(residual {res.residual:.3g}); the configuration is too far from the manifold"
            )
        return res.q

    # ------------------------------------------------------------------------------------------ points and curves
    # The questions the explicit manifold answers too. A planning point x is a configuration q (14,); its local curve
    # to y is the chord in joint space, projected onto Q.
    point_dim = 14

    def configuration(self, x: np.ndarray) -> np.ndarray:
        """q (14,) of the planning point x: x itself."""
        return np.asarray(x, dtype=float)

    def configurations(self, X: np.ndarray) -> np.ndarray:
        """q (N, 14) of planning points X (N, 14): X itself."""
        return np.asarray(X, dtype=float)

    def point_of(self, q: np.ndarray) -> np.ndarray:
        """The planning point of a configuration: q itself."""
        return np.asarray(q, dtype=float)

    def stored_parameters(self, path: np.ndarray) -> np.ndarray | None:
        """What a session stores beside a path's configurations: nothing (the planning points are q)."""
        return None

    def path_from_stored(self, q: np.ndarray, u: np.ndarray | None) -> np.ndarray:
        """A path's planning points from what a session stored: its configurations."""
        return np.asarray(q, dtype=float)

    def curve_points(self, a: np.ndarray, b: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Planning points (K, 14) of the local curve from a to b at t (K,) in [0, 1] (the chord, projected; a and b
        themselves at t = 0 and 1) and (K,) bool whether each projection converged; one compiled call."""
        t = np.asarray(t, dtype=float)
        X = a + t[:, None] * (b - a)
        inner = (t > 0.0) & (t < 1.0)
        ok = np.ones(len(t), dtype=bool)
        if inner.any():
            X[inner], ok[inner], _ = self.project_batch(X[inner])
        X[t == 0.0], X[t == 1.0] = a, b
        return X, ok

    def curve_configurations(self, a: np.ndarray, b: np.ndarray, t: np.ndarray,
                             margin: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """q (K, 14) along the local curve at t (K,) and whether each projection converged (`margin` is the
        explicit chart's and does not apply here)."""
        return self.curve_points(a, b, t)

    def curve_configuration_reference(self, a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray | None:
        """q (14,) on the local curve at t from the reference projection (numpy, pinocchio's Jacobians), or None."""
        res = self.project_reference((1 - t) * a + t * b)
        return res.q if res.converged else None

    def step_velocities(self, P0: np.ndarray, P1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For short steps P0 -> P1 (K, 14) on Q: the projected chord midpoints (K, 14) and the steps' tangent
        components there (K, 14), P (P1 - P0) with P = I - H^T (H H^T)^-1 H = B B^T, whose G-norms sum to the
        steps' induced length (the tangent part of G_Q). ProjectionError when a midpoint does not project."""
        Q, ok, _ = self.project_batch(0.5 * (P0 + P1))
        if not ok.all():
            raise ProjectionError("a sub-step midpoint of the path does not project onto the manifold")
        _, H = self.constraint_batch(Q, jacobian=True)
        D = P1 - P0
        HD = np.einsum("kij,kj->ki", H, D)[..., None]
        return Q, D - np.einsum("kji,kj->ki", H, np.linalg.solve(np.einsum("kij,klj->kil", H, H), HD)[..., 0])

    # ------------------------------------------------------------------------------------------ tangent space
    def tangent_basis(self, q: np.ndarray) -> np.ndarray:
        """B (14x8): orthonormal basis of ker H(q) from the SVD of H (sign and rotation within ker H arbitrary)."""
        H = self.constraint_and_jacobian(q)[1]
        return self.tangent_basis_of(H)

    @staticmethod
    def tangent_basis_of(H: np.ndarray) -> np.ndarray:
        """B (14x8) for a given H (6x14)."""
        _, _, Vt = np.linalg.svd(H, full_matrices=True)
        return Vt[6:].T

    def retract(self, q: np.ndarray, v: np.ndarray) -> ProjectionResult:
        """R_q(v) = Pi(q + v) for a tangent vector v (14,) at q."""
        return self.project(q + v)

    def inverse_retract(self, q: np.ndarray, q_target: np.ndarray, tolerance: float = 1e-10,
                        max_iterations: int = INVERSE_RETRACTION_ITERATIONS,
                        basis: np.ndarray | None = None) -> np.ndarray | None:
        """R_q^-1(q'): the tangent vector v (14,) at q with R_q(v) = q', by the paper's iteration
        v <- P (q' - q), then v <- v + P (q' - R_q(v)), with P = B B^T the tangent projector at q.
        Returns None when a retraction fails or the iteration does not reach `tolerance` (max-abs, rad) in
        `max_iterations`, or cannot at its last step's contraction (`kernels.projection.inverse_retraction_hopeless`).
        """
        B = self.tangent_basis(q) if basis is None else basis
        P = B @ B.T
        v = P @ (q_target - q)
        inner = min(self.tolerance, 0.1 * tolerance)  # each retraction only needs to be finer than the target
        previous = math.inf
        for k in range(max_iterations):
            res = self.project(q + v, tolerance=inner)
            if not res.converged:
                return None
            err = q_target - res.q
            error = max(map(abs, err.tolist()))
            if error <= tolerance:
                return v
            if _proj.inverse_retraction_hopeless(error, previous, max_iterations - 1 - k, tolerance):
                return None
            previous = error
            v += P @ err
        return None
