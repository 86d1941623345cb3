"""SCP smoother: Jacobians by finite differences, validity of the smoothed paths (independent dense check), cost
never above the seed's spline, determinism, and the implicit variant's grasp constraint."""

import itertools

import numpy as np
import pinocchio as pin
import pytest

from workbench.clearance import SUPPORT, WITNESS, ClearanceModel
from workbench.geometry.metrics import Euclidean, KineticEnergy
from workbench.motion import plan
from workbench.planning.request import PlanRequest
from workbench.planning.verify import H_TOLERANCE, verify_path
from workbench.smoothing import SCPSettings, smooth_explicit, smooth_implicit
from workbench.smoothing.bspline import arclength_parameter, basis_matrix, clamped_knots
from workbench.smoothing.problems import ExplicitProblem, singularity_and_gradient


@pytest.fixture(scope="module")
def seeds(ws) -> dict[str, np.ndarray]:
    """Explicit planner paths (N, 8) for M->T and B->T, capped by iterations rather than time so the seeds are the
    same on any machine."""
    out = {}
    for start, goal in (("M", "T"), ("B", "T")):
        result = plan(PlanRequest(start, goal, "explicit", "euclidean", budget=600, seed=0, max_iterations=3000), ws)
        assert result.success, result.message
        out[start + goal] = result.path
    return out


def _seed(seeds: dict[str, np.ndarray], problem: str) -> np.ndarray:
    return seeds[problem]


def _independent_energy(ws, objective: str, P: np.ndarray) -> float:
    """The paper's lifted energy of control points P (n, 8), written out here from phi and the metrics."""
    if objective == "flat":
        return float(sum(np.sum((b - a) ** 2) for a, b in itertools.pairwise(P)))
    metric = Euclidean() if objective == "euclidean" else KineticEnergy(ws.robot)
    total = 0.0
    for a, b in itertools.pairwise(P):
        qa, qb = ws.explicit.phi(a), ws.explicit.phi(b)
        qm = ws.explicit.try_phi(0.5 * (a + b))
        qm = 0.5 * (qa + qb) if qm is None else qm
        total += float((qb - qa) @ metric.matrix(qm) @ (qb - qa))
    return total


def _seed_spline(seed: np.ndarray, n: int) -> np.ndarray:
    """The paper's initial control points P_i = gamma_0(i / (n - 1)) on the flat-arclength-parameterized seed."""
    s = arclength_parameter(seed)
    t = np.linspace(0.0, 1.0, n)
    return np.stack([np.interp(t, s, seed[:, k]) for k in range(seed.shape[1])], axis=1)


def _coarse_spline(seed: np.ndarray, n: int, samples: int = 200) -> np.ndarray:
    """The B-spline of the seed's n initial control points, sampled densely: what a smoother without its validity
    check would start from."""
    return basis_matrix(np.linspace(0.0, 1.0, samples), n) @ _seed_spline(seed, n)


# ------------------------------------------------------------------------------------------------ Jacobians
def _moved(model, q0: np.ndarray, q1: np.ndarray, joints: np.ndarray, points: np.ndarray) -> np.ndarray:
    """World points fixed to `joints` at q0, carried to configuration q1."""
    data = model.createData()
    pin.forwardKinematics(model, data, q0)
    M0 = [data.oMi[j].copy() for j in range(model.njoints)]
    pin.forwardKinematics(model, data, q1)
    return np.array([data.oMi[int(j)].act(M0[int(j)].actInv(p)) for j, p in zip(joints, points, strict=True)])


def test_collision_row_jacobian_matches_finite_differences(ws):
    """Every clearance row (witness and box-support) against a central difference of n^T (p_b - p_a) with the
    points carried by their bodies, and every witness row against the independent checker's signed distance."""
    cm = ClearanceModel(ws.collision, check_distance=0.2)  # wide enough to reach the book from its compartment
    rng = np.random.default_rng(3)
    eps = 1e-6
    checked = {WITNESS: 0, SUPPORT: 0}
    for name in ("B", "M", "T"):
        u0 = ws.explicit.chart(ws.scene.compartments[name].q)
        for _ in range(3):
            v = rng.normal(size=8)
            v /= np.linalg.norm(v)
            u = u0 + 0.01 * rng.normal(size=8)
            q = ws.explicit.try_phi(u)
            if q is None:
                continue
            c = cm.query(q)
            assert len(c.value), "the compartment configurations sit close to the shelf boards"
            D = ws.explicit.dphi_at(q)
            analytic = c.gradient @ D @ v
            qp, qm = ws.explicit.phi(u + eps * v), ws.explicit.phi(u - eps * v)
            rows = [np.einsum("ki,ki->k", c.normal, _moved(ws.robot.model, q, q1, c.joint_b, c.point_b)
                              - _moved(ws.robot.model, q, q1, c.joint_a, c.point_a)) for q1 in (qp, qm)]
            np.testing.assert_allclose((rows[0] - rows[1]) / (2 * eps), analytic, atol=1e-6)
            # the witness rows' gradient is the signed distance's derivative (one-sided where the features switch);
            # the checker's own GJK tolerance (1e-6 m) needs the longer step
            step = 1e-4
            ref = {(d.a, d.b): d.distance for d in ws.collision.distances(q)}
            refp = {(d.a, d.b): d.distance for d in ws.collision.distances(ws.explicit.phi(u + step * v))}
            refm = {(d.a, d.b): d.distance for d in ws.collision.distances(ws.explicit.phi(u - step * v))}
            for k in np.flatnonzero(c.kind == WITNESS):
                a, b = (ws.collision.names[int(i)] for i in cm.pair_geoms[c.pairs[k]])
                assert abs(c.value[k] - ref[(a, b)]) < 1e-5
                fwd, bwd = (refp[(a, b)] - ref[(a, b)]) / step, (ref[(a, b)] - refm[(a, b)]) / step
                assert min(abs(fwd - analytic[k]), abs(bwd - analytic[k]), abs(0.5 * (fwd + bwd) - analytic[k])) \
                    < 2e-3 * (1.0 + abs(analytic[k]))
            for kind in checked:
                checked[kind] += int(np.sum(c.kind == kind))
    assert checked[WITNESS] > 0 and checked[SUPPORT] > 0


def test_singularity_and_metric_gradients(ws):
    rng = np.random.default_rng(4)
    q = ws.explicit.phi(ws.explicit.sample(rng, 1)[0])
    sigma, grad = singularity_and_gradient(q[None, 7:])
    assert sigma[0] >= ws.explicit.singularity_margin
    eps = 1e-6
    fd = [(singularity_and_gradient((q[7:] + eps * e)[None])[0][0]
           - singularity_and_gradient((q[7:] - eps * e)[None])[0][0]) / (2 * eps) for e in np.eye(7)]
    np.testing.assert_allclose(grad[0], fd, atol=1e-7)
    problem = ExplicitProblem(ws, "kinetic", SCPSettings())
    v = rng.normal(size=14)
    fd = [(v @ ws.robot.mass_matrix(q + eps * e) @ v - v @ ws.robot.mass_matrix(q - eps * e) @ v) / (2 * eps)
          for e in np.eye(14)]
    np.testing.assert_allclose(problem.metric_gradient(q, v), fd, atol=1e-6)


def test_basis_is_a_clamped_partition_of_unity():
    n = 12
    B = basis_matrix(np.linspace(0.0, 1.0, 57), n).toarray()
    np.testing.assert_allclose(B.sum(axis=1), 1.0, atol=1e-12)
    assert B[0, 0] == pytest.approx(1.0) and B[-1, -1] == pytest.approx(1.0)
    assert len(clamped_knots(n)) == n + 4


# ------------------------------------------------------------------------------------------------ explicit
@pytest.mark.parametrize(("problem", "objective"),
                         [("MT", "flat"), ("MT", "euclidean"), ("MT", "kinetic"), ("BT", "euclidean"),
                          ("BT", "kinetic")])
def test_smooth_explicit_is_valid_and_never_costs_more_than_its_seed(ws, seeds, problem, objective):
    """The returned dense samples pass verify_path; the cost is checked by an independent evaluation of the
    paper's lifted energy on the returned control points against the same evaluation on the seed's spline."""
    settings = SCPSettings(max_qps=25)
    U = _seed(seeds, problem)
    result = smooth_explicit(ws, U, objective, settings)
    assert result.status not in ("seed",), result.message
    assert result.path.shape == (settings.n_output, 8)
    np.testing.assert_array_equal(result.path[0], U[0])
    np.testing.assert_array_equal(result.path[-1], U[-1])
    check = verify_path(ws.explicit, ws.collision, result.path)
    assert check.valid, check.failure
    P0 = _seed_spline(U, settings.n_ctrl)
    E0 = _independent_energy(ws, objective, P0)
    E = _independent_energy(ws, objective, result.control_points)
    assert E0 == pytest.approx(result.seed_objective, rel=1e-9)
    assert E / E0 == pytest.approx(result.objective, rel=1e-9)
    assert E <= E0 * (1 + 1e-12)
    assert result.iterations <= settings.max_qps and result.solve_time > 0


def test_smooth_explicit_is_deterministic(ws, seeds):
    a = smooth_explicit(ws, seeds["MT"], "kinetic", SCPSettings(max_qps=10))
    b = smooth_explicit(ws, seeds["MT"], "kinetic", SCPSettings(max_qps=10))
    np.testing.assert_array_equal(a.path, b.path)
    np.testing.assert_array_equal(a.control_points, b.control_points)
    assert a.objective == b.objective and a.iterations == b.iterations and a.status == b.status


def test_dense_rounds_repair_sparse_sampling(ws, seeds):
    """With few sample points the dense check is what keeps the result valid."""
    result = smooth_explicit(ws, _seed(seeds, "BT"), "euclidean", SCPSettings(n_samples=20, max_qps=25))
    assert verify_path(ws.explicit, ws.collision, result.path).valid
    assert result.objective <= 1.0


def test_never_returns_an_invalid_path(ws, seeds):
    """Six control points cannot follow the B->T seed and no QP is allowed: the seed comes back untouched."""
    U = _seed(seeds, "BT")
    coarse = _coarse_spline(U, 6)  # what it would return without the check
    assert not verify_path(ws.explicit, ws.collision, coarse).valid
    result = smooth_explicit(ws, U, "euclidean", SCPSettings(n_ctrl=6, max_qps=0))
    assert result.status == "seed", result.message
    np.testing.assert_array_equal(result.path, U)
    assert result.control_points is None


# ------------------------------------------------------------------------------------------------ implicit
@pytest.mark.parametrize("objective", ["euclidean", "kinetic"])
def test_smooth_implicit_keeps_the_grasp_constraint(ws, seeds, objective):
    """Seeded with the M->T explicit path's configurations (valid states on the manifold)."""
    Q = np.array([ws.explicit.phi(u) for u in seeds["MT"]])
    result = smooth_implicit(ws, Q, objective, SCPSettings(max_qps=12))
    assert result.status != "seed", result.message
    assert result.path.shape[1] == 14
    h = np.array([np.max(np.abs(ws.implicit.constraint(q))) for q in result.path])
    assert h.max() <= H_TOLERANCE
    check = verify_path(ws.implicit, ws.collision, result.path)
    assert check.valid, check.failure
    assert result.objective <= 1.0
