"""The compiled chart (workbench.kernels.chart) and projection (workbench.kernels.projection) against the references
they replace: frankik's IK and FK, the frankik chart (`ExplicitManifold.try_phi_frankik`), pinocchio's Jacobians,
log6 and Jlog6, and the numpy Newton projection (`ImplicitManifold.project_reference`); Jacobians also against
finite differences."""

import frankik
import numpy as np
import pinocchio as pin
import pytest

from workbench.geometry.explicit import _TCP_TO_IK
from workbench.kernels import chart as kc
from workbench.kernels import projection as kp

PANDA_LO, PANDA_HI = kc.PANDA_Q_LO, kc.PANDA_Q_HI


def _measure(q):
    """Singularity measure |sin q2 sin(q4 - beta) w| of one arm's joints (..., 7)."""
    w = np.cos(q[..., 4]) * (kc.A4 * (1 - np.cos(q[..., 3])) - kc.D3 * np.sin(q[..., 3]))
    return np.abs(np.sin(q[..., 1]) * np.sin(q[..., 3] - kc.BETA) * w)


@pytest.fixture(scope="module")
def test_u(ws):
    """20,000 seeded parameter points: uniform in the box (reachable ones) and scattered around chart points."""
    ex = ws.explicit
    rng = np.random.default_rng(20261216)
    box = rng.uniform(ex.lower, ex.upper, size=(60000, 8))
    box = box[ex.reachable(box)][:10000]
    centres = ex.sample(np.random.default_rng(5), 100)
    near = np.repeat(centres, 100, axis=0) + 0.3 * rng.standard_normal((10000, 8))
    return np.concatenate([box, near])


# ------------------------------------------------------------------------------------------ Panda FK and IK
def test_panda_fk_matches_frankik():
    rng = np.random.default_rng(0)
    T = np.empty((4, 4))
    for q in rng.uniform(PANDA_LO, PANDA_HI, size=(2000, 7)):
        kc.panda_tcp_into(q, T)
        assert np.max(np.abs(T - frankik.fk(q))) < 1e-13


def test_ik_matches_frankik_ik_full():
    """Same finite rows as frankik's ik_full (the same four branches, the same strict limits) and the same solutions
    to 1e-9 away from branch boundaries, FK residual < 1e-12 on every row, and the original q among the solutions
    whenever it lies on He's elbow branch (q4 < -0.467) with a margin. A wrist root whose q2 lies in frankik's snap
    zone (|cos q2| > 0.99999: frankik sets q2 = 0, q1 = q_actual[0]) is not compared there."""
    rng = np.random.default_rng(1)
    Q = rng.uniform(PANDA_LO, PANDA_HI, size=(20000, 7))
    F = np.stack([frankik.fk(q) @ _TCP_TO_IK for q in Q])
    sols = kc.panda_ik_batch(F, Q[:, 6].copy(), PANDA_LO, PANDA_HI)
    wide_lo, wide_hi = PANDA_LO.copy(), PANDA_HI.copy()
    wide_lo[[0, 1, 2, 4]], wide_hi[[0, 1, 2, 4]] = -4.0, 4.0  # every shoulder solution, to find the snap zone
    wide = kc.panda_ik_batch(F, Q[:, 6].copy(), wide_lo, wide_hi)
    T = np.empty((4, 4))
    compared = skipped = 0
    for q, f, mine, free in zip(Q, F, sols, wide, strict=True):
        ref = frankik.ik_full(f, frankik.kQDefault, q[6], False)
        tcp = f @ np.linalg.inv(_TCP_TO_IK)
        for root in range(2):
            rows = slice(2 * root, 2 * root + 2)
            if np.any(np.abs(np.cos(free[rows, 1])) > kc.SHOULDER_SNAP_COS):
                skipped += 1
                continue
            np.testing.assert_array_equal(np.isfinite(mine[rows, 0]), np.isfinite(ref[rows, 0]))
        for row_mine, row_ref in zip(mine, ref, strict=True):
            if not np.isfinite(row_mine[0]):
                continue
            kc.panda_tcp_into(row_mine, T)
            assert np.max(np.abs(T - tcp)) < 1e-12
            if abs(np.cos(row_mine[1])) < 0.9999 and _measure(row_mine) >= 0.01:
                assert np.max(np.abs(row_mine - row_ref)) < 1e-9
                compared += 1
        if q[3] < -0.47 and _measure(q) >= 0.01:
            finite = mine[np.isfinite(mine[:, 0])]
            assert np.min(np.max(np.abs(finite - q), axis=1)) < 1e-9
    assert compared > 20000 and skipped < 100


def test_ik_of_one_shoulder_sign_is_those_rows_of_the_full_ik():
    """panda_ik_shoulder_into (phi's IK: the chart's shoulder sign alone) gives the full IK's rows of that sign
    bit for bit, NaN in the others, and counts them."""
    rng = np.random.default_rng(2)
    Q = rng.uniform(PANDA_LO, PANDA_HI, size=(5000, 7))
    F = np.stack([frankik.fk(q) @ _TCP_TO_IK for q in Q])
    full = kc.panda_ik_batch(F, Q[:, 6].copy(), PANDA_LO, PANDA_HI)
    one = np.empty((4, 7))
    found = 0
    for f, q7, rows in zip(F, Q[:, 6], full, strict=True):
        for shoulder, mine in ((1, [0, 2]), (-1, [1, 3])):
            count = kc.panda_ik_shoulder_into(f, q7, PANDA_LO, PANDA_HI, shoulder, one)
            np.testing.assert_array_equal(one[mine], rows[mine])
            assert np.all(np.isnan(np.delete(one, mine, axis=0)))
            assert count == np.isfinite(rows[mine, 0]).sum()
            found += count
    assert found > 5000


# ------------------------------------------------------------------------------------------ the chart
def _assert_same_configuration(ex, u, q, ref) -> bool:
    """q = ref to 1e-9 where the follower's singularity measure is >= 1e-3 (True); nearer a branch boundary
    (False) frankik's law-of-cosines angles drift by up to ~1e-8: there q = ref to 1e-6 and q's FK residual
    against the follower target < 1e-12."""
    if _measure(q[7:]) >= 1e-3:
        assert np.max(np.abs(q - ref)) <= 1e-9
        return True
    T = np.empty((4, 4))
    kc.panda_tcp_into(q[7:], T)
    assert np.max(np.abs(T - ex.follower_target(u[:7]))) <= 1e-12
    assert np.max(np.abs(q - ref)) <= 1e-6
    return False


@pytest.mark.parametrize("margin", [None, 0.0])
def test_chart_matches_frankik_chart(ws, test_u, margin):
    """phi_batch and try_phi decide exactly as the frankik chart and give its configurations to 1e-9 (with margin
    0: as `_assert_same_configuration`)."""
    ex = ws.explicit
    Q, ok = ex.phi_batch(test_u, margin)
    n_in = n_near = 0
    for u, q, inside in zip(test_u, Q, ok, strict=True):
        ref = ex.try_phi_frankik(u, margin)
        assert inside == (ref is not None)
        if not inside:
            assert np.all(np.isnan(q))
            continue
        n_in += 1
        n_near += not _assert_same_configuration(ex, u, q, ref)
    assert n_in > 3000
    assert n_near == 0 if margin is None else n_near > 0
    for u, q, inside in zip(test_u[::50], Q[::50], ok[::50], strict=True):
        single = ex.try_phi(u, margin)
        assert (single is not None) == inside
        if inside:
            np.testing.assert_array_equal(single, q)


@pytest.mark.parametrize("scene", [None, "bimanual_shelf_fr3.toml"])
def test_reach_shell_rejects_only_draws_outside_the_chart(ws, test_u, scene):
    """`within_reach`, the samplers' test before phi, is a necessary condition of phi: `phi_draws` gives phi_batch's
    (Q, ok) bit for bit on 100,000 box draws and on the test points (scattered around chart points; the FR3 scene
    has other joint ranges). Its point is the numpy reference's O7 (`ExplicitManifold.reachable`, which also has the
    elbow's lower bound): every draw that reference admits it admits, and it rejects most of the box."""
    from workbench.scene import DEFAULT_SCENE
    from workbench.workspace import Workspace

    ex = (ws if scene is None else Workspace.load(DEFAULT_SCENE.with_name(scene))).explicit
    box = np.random.default_rng(20261225).uniform(ex.lower, ex.upper, size=(100000, 8))
    for U in (box, test_u):
        Q, ok = ex.phi_batch(U)
        Q_draws, ok_draws = ex.phi_draws(U)
        assert np.array_equal(ok_draws, ok) and np.array_equal(Q_draws, Q, equal_nan=True)
    frames = ex.kernel_args[0]
    U = box[:20000]
    reach = np.array([kc.within_reach(u, frames) for u in U])
    inside = ex.phi_batch(U)[1]
    assert not np.any(inside & ~reach) and inside.sum() > 300
    reference = ex.reachable(U)
    assert not np.any(reference & ~reach)
    assert np.sum(reach & ~reference) < 0.01 * len(U)  # the draws inside the elbow's lower bound only
    assert reach.mean() < 0.35


@pytest.mark.parametrize("scene", [None, "bimanual_shelf_fr3.toml"])
def test_phi_on_the_models_joint_frames_is_phi(ws, test_u, scene):
    """phi_frames_state (the edge kernels' phi, on the model's joint frames instead of the DH chains) decides as
    phi_state on every test point, gives its configurations to 1e-12, and the joint frames of the configuration it
    returns exactly (`joint_transforms`, which the sphere checker would compute); Dphi on those frames
    (`dphi_frames`) is `dphi_state`'s exactly."""
    from workbench.kernels.kinematics import joint_transforms
    from workbench.scene import DEFAULT_SCENE
    from workbench.workspace import Workspace

    w = ws if scene is None else Workspace.load(DEFAULT_SCENE.with_name(scene))
    frames, limits, shoulder, wrist, margin = w.explicit.kernel_args
    placements, parents = w.robot.kinematic_arrays()
    work, sols = np.empty((4, 4, 4)), np.empty((4, 7))
    q_ref, q, T = np.empty(14), np.empty(14), np.empty((14, 4, 4))
    _, _, tcp, ad = w.explicit.dphi_kernel_args
    D_ref = np.empty((14, 8))
    inside = 0
    for u in test_u if scene is None else test_u[::4]:
        ok_ref = kc.phi_state(u, frames, limits, shoulder, wrist, margin, work, sols, q_ref)
        ok = kc.phi_frames_state(u, frames, limits, shoulder, wrist, margin, placements, parents, work, sols, q, T)
        assert ok == ok_ref
        if ok:
            inside += 1
            assert np.max(np.abs(q - q_ref)) < 1e-12
            np.testing.assert_array_equal(T, joint_transforms(q, placements, parents))
            if inside % 10 == 0:
                D = np.empty((14, 8))
                ok_d = kc.dphi_frames(T, tcp, ad, *kc.dphi_scratch()[1:], D)
                assert ok_d == kc.dphi_one(q, *w.explicit.dphi_kernel_args, D_ref)
                np.testing.assert_array_equal(D, D_ref)
    assert inside > (3000 if scene is None else 200)


def _u_for_follower(ex, q_right, rng):
    """A parameter point u whose grasp puts the follower at q_right (7,): the leader from the kernel IK at a random
    q7, or None when the leader cannot reach."""
    target = np.linalg.inv(ex._pre) @ frankik.fk(q_right) @ np.linalg.inv(ex.grasp)
    sols = np.empty((4, 7))
    for q7 in rng.uniform(-2.8, 2.8, size=20):
        kc.panda_ik_into(target @ _TCP_TO_IK, q7, PANDA_LO, PANDA_HI, sols)
        rows = sols[np.isfinite(sols[:, 0])]
        if len(rows):
            return np.concatenate([rows[0], q_right[6:]])
    return None


@pytest.mark.parametrize("margin", [None, 0.0])
def test_chart_matches_frankik_near_the_shoulder_snap(ws, margin):
    """Follower configurations with small |q2| (frankik snaps q2 to 0 where |cos q2| > 0.99999): the compiled
    chart decides as the frankik chart on both sides of the snap, and rejects inside it."""
    ex = ws.explicit
    rng = np.random.default_rng(21)
    decided = {"inside": 0, "snap": 0}
    for q2 in [1e-4, 2e-3, 4e-3, 4.4e-3, 4.5e-3, 5e-3, 1e-2, 3e-2]:
        for _ in range(25):
            qr = rng.uniform(PANDA_LO, PANDA_HI)
            qr[1] = q2 * ex.shoulder
            qr[3] = rng.uniform(-2.5, -0.6)  # He's elbow branch
            qr[4] = rng.uniform(-1.5, 1.5) if ex.wrist > 0 else rng.choice([-1, 1]) * rng.uniform(1.65, 2.85)
            u = _u_for_follower(ex, qr, rng)
            if u is None:
                continue
            rows = np.empty((4, 7))
            kc.panda_ik_into(ex.follower_target(u[:7]) @ _TCP_TO_IK, u[7], PANDA_LO, PANDA_HI, rows)
            on_branch = np.any(np.max(np.abs(rows - qr), axis=1) < 1e-9)  # qr is the chart's IK solution at u
            mine, ref = ex.try_phi(u, margin), ex.try_phi_frankik(u, margin)
            assert (mine is None) == (ref is None)
            if mine is not None:
                decided["inside"] += 1
                _assert_same_configuration(ex, u, mine, ref)
                assert abs(np.cos(mine[8])) <= kc.SHOULDER_SNAP_COS
            if on_branch and abs(np.cos(q2)) > kc.SHOULDER_SNAP_COS:
                assert mine is None
                decided["snap"] += 1
    assert decided["inside"] > 0 and decided["snap"] > 20, decided


def test_dphi_batch_matches_pinocchio(ws, chart_points):
    ex = ws.explicit
    Q = np.array([ex.phi(u) for u in chart_points])
    D = ex.dphi_batch(Q)
    for q, d in zip(Q, D, strict=True):
        ref = ex.dphi_at_pinocchio(q)
        assert np.max(np.abs(d - ref)) <= 1e-9
        np.testing.assert_array_equal(ex.dphi_at(q), d)


def test_dphi_batch_matches_finite_differences(ws, chart_points):
    ex = ws.explicit
    eps = 1e-6
    U = chart_points[:40]
    Q, ok = ex.phi_batch(U)
    assert ok.all()
    D = ex.dphi_batch(Q)
    for u, d in zip(U, D, strict=True):
        steps = eps * np.eye(8)
        Qp, okp = ex.phi_batch(u + steps)
        Qm, okm = ex.phi_batch(u - steps)
        assert okp.all() and okm.all()
        fd = ((Qp - Qm) / (2 * eps)).T
        assert np.linalg.norm(fd - d) <= 1e-6 * np.linalg.norm(d)


def test_body_jacobians_match_pinocchio(ws):
    robot = ws.robot
    ex = ws.explicit
    rng = np.random.default_rng(4)
    Q = rng.uniform(robot.limits.q_lo, robot.limits.q_hi, size=(200, 14))
    X, J = kc.tcp_poses_and_jacobians_batch(Q, *ex._kin)
    for q, x, j in zip(Q, X, J, strict=True):
        XL, XR, JL, JR = robot.tcp_poses_and_jacobians(q)
        assert np.max(np.abs(x[0] - XL.homogeneous)) < 1e-12
        assert np.max(np.abs(x[1] - XR.homogeneous)) < 1e-12
        assert np.max(np.abs(j[0] - JL)) < 1e-12
        assert np.max(np.abs(j[1] - JR)) < 1e-12


# ------------------------------------------------------------------------------------------ log6, Jlog6
ANGLES = [0.0, 1e-12, 1e-8, 1e-6, 1e-4, 1e-3, 0.01, 0.049, 0.051, 0.3, 1.0, 2.0, 3.0, np.pi - 0.05, np.pi - 1e-2,
          np.pi - 1e-4, np.pi - 1e-6, np.pi - 1e-9]


def _transforms(rng, theta, n=50):
    out = []
    for _ in range(n):
        axis = rng.standard_normal(3)
        axis /= np.linalg.norm(axis)
        out.append(pin.exp6(np.concatenate([rng.standard_normal(3), theta * axis])).homogeneous)
    return np.stack(out)


@pytest.mark.parametrize("theta", ANGLES)
def test_log6_matches_pinocchio(theta):
    rng = np.random.default_rng(int(1e6 * theta) % 2**32)
    M = _transforms(rng, theta)
    L = kp.log6_batch(M)
    for m, x in zip(M, L, strict=True):
        assert np.max(np.abs(x - pin.log6(pin.SE3(m)).vector)) <= 1e-9
        assert np.max(np.abs(pin.exp6(x).homogeneous - m)) <= 1e-12
        assert np.linalg.norm(x[3:]) <= np.pi + 1e-15


def test_log6_at_pi_is_a_logarithm():
    """At theta = pi the axis sign is arbitrary (both are logarithms): exp6(log6(M)) = M."""
    rng = np.random.default_rng(9)
    for m, x in zip(M := _transforms(rng, np.pi), kp.log6_batch(M), strict=True):
        assert np.max(np.abs(pin.exp6(x).homogeneous - m)) <= 1e-12
        assert abs(np.linalg.norm(x[3:]) - np.pi) <= 1e-12


def _jlog6_fd(M, eps=1e-6):
    J = np.empty((6, 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        lp = kp.log6_batch((M @ pin.exp6(d).homogeneous)[None])[0]
        lm = kp.log6_batch((M @ pin.exp6(-d).homogeneous)[None])[0]
        J[:, k] = (lp - lm) / (2 * eps)
    return J


@pytest.mark.parametrize("theta", ANGLES)
def test_jlog6_matches_finite_differences_and_pinocchio(theta):
    """Jlog6 against central differences of log6 under right perturbations (except within 1e-3 of pi, where the
    differences would straddle log's cut at pi), and against pin.Jlog6 to 1e-9 except for 1e-4 <= theta <= 3e-3,
    where pinocchio's own Jlog6 is measured to be off by up to 3e-5 (against a 40-digit mpmath reference; the
    kernel was within 2e-16 there)."""
    rng = np.random.default_rng(int(1e6 * theta) % 2**32 + 1)
    M = _transforms(rng, theta, 20)
    JL = kp.jlog6_batch(M)
    for m, j in zip(M, JL, strict=True):
        if theta < np.pi - 1e-3:
            assert np.max(np.abs(j - _jlog6_fd(m))) <= 1e-8
        if not 1e-4 <= theta <= 3e-3:
            assert np.max(np.abs(j - pin.Jlog6(pin.SE3(m)))) <= 1e-9


@pytest.mark.parametrize("theta", ANGLES)
def test_jlog6_maps_the_logarithm_to_itself(theta):
    """Jlog6(M) log6(M) = log6(M) (exp(x + t x) = exp(x) exp(t x)): the identity that lets the projection's Newton
    step skip Jlog6 (`project_state`)."""
    rng = np.random.default_rng(int(1e6 * theta) % 2**32 + 2)
    M = _transforms(rng, theta, 20)
    for j, x in zip(kp.jlog6_batch(M), kp.log6_batch(M), strict=True):
        assert np.max(np.abs(j @ x - x)) <= 1e-12 * max(1.0, np.max(np.abs(x)))


# ------------------------------------------------------------------------------------------ h, H, projection
@pytest.fixture(scope="module")
def manifold_points(ws):
    """300 configurations on the manifold, from seeded chart points."""
    ex = ws.explicit
    U = ex.sample(np.random.default_rng(11), 300)
    Q, ok = ex.phi_batch(U)
    assert ok.all()
    return Q


def test_constraint_matches_pinocchio(ws, manifold_points):
    im = ws.implicit
    rng = np.random.default_rng(12)
    X = manifold_points + 0.1 * rng.standard_normal(manifold_points.shape)
    h, H = im.constraint_batch(X, jacobian=True)
    for x, hk, Hk in zip(X, h, H, strict=True):
        h_ref, H_ref = im.constraint_and_jacobian_pinocchio(x)
        assert np.max(np.abs(hk - h_ref)) <= 1e-12
        assert np.max(np.abs(Hk - H_ref)) <= 1e-12
        np.testing.assert_array_equal(im.constraint(x), hk)
        h1, H1 = im.constraint_and_jacobian(x)
        np.testing.assert_array_equal(h1, hk)
        np.testing.assert_array_equal(H1, Hk)


def test_constraint_jacobian_matches_finite_differences(ws, manifold_points):
    im = ws.implicit
    rng = np.random.default_rng(13)
    eps = 1e-6
    for x in manifold_points[:30] + 0.05 * rng.standard_normal((30, 14)):
        H = im.constraint_jacobian(x)
        steps = eps * np.eye(14)
        hp, _ = im.constraint_batch(x + steps)
        hm, _ = im.constraint_batch(x - steps)
        fd = ((hp - hm) / (2 * eps)).T
        assert np.max(np.abs(fd - H)) <= 1e-7 * max(1.0, np.max(np.abs(H)))


def test_newton_step_on_the_body_jacobian_equals_the_step_on_h(ws, manifold_points):
    """H^T (H H^T)^-1 h = K^T (K K^T)^-1 h with H = Jlog6(E) K and E's body Jacobian K = [-Ad(rel^-1) J_L, J_R],
    on pinocchio's h, Jlog6 and Jacobians: the step `project_state` takes without forming Jlog6."""
    im = ws.implicit
    rng = np.random.default_rng(14)
    for x in manifold_points[:40] + 0.05 * rng.standard_normal((40, 14)):
        XL, XR, JL, JR = im.robot.tcp_poses_and_full_jacobians(x)
        rel = XL.actInv(XR)
        E = im.grasp_inv * rel
        h = pin.log6(E).vector
        K = JR - rel.inverse().action @ JL
        H = pin.Jlog6(E) @ K
        step_h = H.T @ np.linalg.solve(H @ H.T, h)
        step_k = K.T @ np.linalg.solve(K @ K.T, h)
        assert np.max(np.abs(step_k - step_h)) <= 1e-10 * max(1e-3, np.max(np.abs(step_h)))


@pytest.mark.parametrize(("sigma", "tolerance", "max_iterations"),
                         [(1e-4, None, None), (1e-2, None, None), (0.1, None, None), (0.5, None, None),
                          (1.5, None, None), (0.1, 1e-6, 2), (0.3, 1e-10, 4)])
def test_projection_matches_reference(ws, manifold_points, sigma, tolerance, max_iterations):
    """project_batch and project (no metric) against the numpy projection on pinocchio: the same converged flags
    and iteration counts, configurations to 1e-9 and residuals to 1e-12 (1e-9 unconverged), on seeded perturbations
    of manifold points (sigma 1.5 exercises the failure paths)."""
    im = ws.implicit
    rng = np.random.default_rng(int(100 * sigma) + (max_iterations or 0))
    X = manifold_points + sigma * rng.standard_normal(manifold_points.shape)
    Q, converged, residual = im.project_batch(X, tolerance, max_iterations)
    for k, x in enumerate(X):
        ref = im.project_reference(x, tolerance=tolerance, max_iterations=max_iterations)
        assert converged[k] == ref.converged
        if np.isfinite(ref.residual) and ref.residual < 10.0:
            assert np.max(np.abs(Q[k] - ref.q)) <= 1e-9
            assert abs(residual[k] - ref.residual) <= (1e-12 if ref.converged else 1e-9)
        single = im.project(x, tolerance=tolerance, max_iterations=max_iterations)
        assert single.converged == ref.converged and single.iterations == ref.iterations
        np.testing.assert_array_equal(single.q, Q[k])
        assert single.residual == residual[k]
    if sigma <= 0.1 and tolerance is None:
        assert converged.all()
    if sigma >= 1.5:
        assert not converged.all()


def test_tangent_projector_matches_svd_basis(ws, manifold_points):
    im = ws.implicit
    S, M, P = np.empty((6, 6)), np.empty((6, 14)), np.empty((14, 14))
    for q in manifold_points[:50]:
        H = im.constraint_jacobian(q)
        assert kp.tangent_projector_into(H, S, M, P)
        B = im.tangent_basis_of(H)
        assert np.max(np.abs(P - B @ B.T)) <= 1e-12


@pytest.mark.parametrize("metric", ["euclidean", "kinetic"])
@pytest.mark.parametrize("step", [0.05, 0.6])
def test_midpoint_distance_batch_matches_induced_geometry(ws, metric, step):
    """The compiled implicit midpoint distance equals its numpy reference (paper eq. 12) to 1e-9 relative, and
    is inf exactly where it is (steps of 0.6 in u make some inverse retractions fail)."""
    ex, im = ws.explicit, ws.implicit
    geo = ws.geometry("implicit", metric)
    rng = np.random.default_rng(31 + int(10 * step))
    U = ex.sample(rng, 60)
    V = U + step * rng.standard_normal(U.shape) / np.sqrt(8)
    Qa, oka = ex.phi_batch(U)
    Qb, okb = ex.phi_batch(V)
    keep = oka & okb
    Qa, Qb = Qa[keep], Qb[keep]
    assert len(Qa) >= 20
    got = im.midpoint_distance_batch(Qa, Qb, None if metric == "euclidean" else geo.metric,
                                     geo.inverse_retraction_tolerance)
    ref = np.array([geo.distance_reference(a, b) for a, b in zip(Qa, Qb, strict=True)])
    np.testing.assert_array_equal(np.isfinite(got), np.isfinite(ref))
    fin = np.isfinite(ref)
    assert fin.sum() >= 10
    assert np.max(np.abs(got[fin] - ref[fin]) / ref[fin]) <= 1e-9
    if step < 0.1:
        assert fin.all()
    else:
        assert not fin.all()


def test_chart_matches_frankik_chart_for_the_fr3_scene():
    """With the FR3's joint ranges (the model's limits intersected with frankik's strict Panda filter) the compiled
    chart still decides as the frankik chart."""
    from workbench.scene import DEFAULT_SCENE
    from workbench.workspace import Workspace

    ex = Workspace.load(DEFAULT_SCENE.with_name("bimanual_shelf_fr3.toml")).explicit
    rng = np.random.default_rng(41)
    centres = ex.sample(rng, 40)
    U = np.concatenate([np.repeat(centres, 100, axis=0) + 0.4 * rng.standard_normal((4000, 8)),
                        rng.uniform(ex.lower, ex.upper, size=(4000, 8))])
    Q, ok = ex.phi_batch(U)
    for u, q, inside in zip(U, Q, ok, strict=True):
        ref = ex.try_phi_frankik(u)
        assert inside == (ref is not None)
        if inside:
            assert np.max(np.abs(q - ref)) <= 1e-9
    assert 300 < ok.sum() < len(U)
