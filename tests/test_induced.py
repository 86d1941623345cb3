import itertools

import numpy as np
import pytest

from workbench.geometry.induced import InducedGeometry
from workbench.geometry.metrics import Euclidean, KineticEnergy

METRICS = ("euclidean", "kinetic")


@pytest.mark.parametrize("metric", METRICS)
def test_theorem_1(ws, chart_points, metric):
    """g = R^T G_Q R with R = B^T Dphi, to 1e-9 relative, at random chart points."""
    G_of = Euclidean() if metric == "euclidean" else KineticEnergy(ws.robot)
    for u in chart_points:
        q, D = ws.explicit.phi_dphi(u)
        B = ws.implicit.tangent_basis(q)
        G = G_of.matrix(q)
        g = D.T @ G @ D
        GQ = B.T @ G @ B
        R = B.T @ D
        assert np.linalg.norm(g - R.T @ GQ @ R) <= 1e-9 * np.linalg.norm(g)
        np.testing.assert_allclose(B @ R, D, atol=1e-9 * np.abs(D).max())
        assert abs(np.linalg.det(R)) > 0


def _explicit_pair(ws, rng, u, scale):
    d = rng.standard_normal(8)
    return u, u + scale * d / np.linalg.norm(d)


def _fine_length_explicit(geo, x, y, n=400):
    t = np.linspace(0, 1, n + 1)
    pts = x + t[:, None] * (y - x)
    total = 0.0
    for a, b in itertools.pairwise(pts):
        total += geo.distance(a, b)  # midpoint rule on tiny steps: converged to ~1e-10 relative
    return total


@pytest.mark.parametrize("metric", METRICS)
def test_explicit_midpoint_distance_is_third_order(ws, chart_points, metric, rng):
    geo = ws.geometry("explicit", metric)
    ratios = []
    for u in chart_points:
        _, y = _explicit_pair(ws, rng, u, 0.1)
        if not all(ws.explicit.is_valid(u + t * (y - u)) for t in np.linspace(0, 1, 21)):
            continue
        errs = []
        for h in (0.1, 0.05, 0.025):
            yy = u + (y - u) * h / 0.1
            errs.append(abs(geo.distance(u, yy) - _fine_length_explicit(geo, u, yy)))
        ratios += [errs[0] / errs[1], errs[1] / errs[2]]
        if len(ratios) >= 12:
            break
    assert len(ratios) >= 12
    assert 6.0 < np.median(ratios) < 10.5


@pytest.mark.parametrize("metric", METRICS)
def test_implicit_midpoint_distance_is_third_order(ws, chart_points, metric, rng):
    """Against the finely discretized length of the curve R_mid((1-t) R_mid^-1(x) + t R_mid^-1(y))."""
    geo = ws.geometry("implicit", metric)
    im = ws.implicit
    ratios = []
    for u in chart_points[:4]:
        x = ws.explicit.phi(u)
        B = im.tangent_basis(x)
        d = B @ rng.standard_normal(8)
        d /= np.linalg.norm(d)
        errs = []
        for h in (0.1, 0.05, 0.025):
            y = im.retract(x, h * d).q
            vx = im.inverse_retract(x, y)
            mid = im.retract(x, 0.5 * vx).q
            a, b = im.inverse_retract(mid, x), im.inverse_retract(mid, y)
            t = np.linspace(0, 1, 201)
            curve = np.array([im.retract(mid, (1 - s) * a + s * b).q for s in t])
            G = [geo.metric.matrix(0.5 * (p + r)) for p, r in itertools.pairwise(curve)]
            fine = sum(np.sqrt((r - p) @ g @ (r - p)) for p, r, g in zip(curve[:-1], curve[1:], G, strict=True))
            errs.append(abs(geo.distance(x, y) - fine))
        ratios += [errs[0] / errs[1], errs[1] / errs[2]]
    assert 6.0 < np.median(ratios) < 10.5


@pytest.mark.parametrize("metric", METRICS)
def test_representations_agree_on_distance_and_ellipsoid(ws, chart_points, metric, rng):
    ex_geo, im_geo = ws.geometry("explicit", metric), ws.geometry("implicit", metric)
    compared = 0
    for u in chart_points[:8]:
        _, v = _explicit_pair(ws, rng, u, 0.01)
        if not ws.explicit.is_valid(v):
            continue
        compared += 1
        de = ex_geo.distance(u, v)
        di = im_geo.distance(ws.explicit.phi(u), ws.explicit.phi(v))
        assert di == pytest.approx(de, rel=1e-3)  # both approximate the same induced distance to O(h^3)
        Ee, Ei = ex_geo.book_velocity_ellipsoid(u), im_geo.book_velocity_ellipsoid(ws.explicit.phi(u))
        np.testing.assert_allclose(Ee, Ei, rtol=1e-7, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(Ee) > 0)
    assert compared >= 5  # most 1 cm steps from a chart point stay on the chart


def test_flat_metric_needs_explicit(ws):
    from workbench.errors import WorkbenchError

    with pytest.raises(WorkbenchError, match="explicit"):
        ws.geometry("implicit", "flat")
    geo = ws.geometry("explicit", "flat")
    u = np.zeros(8)
    assert geo.distance(u, u + 0.3) == pytest.approx(0.3 * np.sqrt(8))


def test_length_energy_and_reparameterization(ws, chart_points):
    geo = ws.geometry("explicit", "kinetic")
    u0 = chart_points[0]
    path = [u0]
    for _ in range(6):
        step = 0.01 * np.ones(8)
        if ws.explicit.is_valid(path[-1] + step):
            path.append(path[-1] + step)
    path = np.array(path)
    assert len(path) == 7  # every step stayed on the chart: a real six-step path
    c = geo.step_lengths(path)
    assert geo.length(path) == pytest.approx(c.sum())
    assert geo.energy(path) == pytest.approx(0.5 * len(c) * np.sum(c**2))
    assert geo.energy(path) >= 0.5 * geo.length(path) ** 2 - 1e-12  # Cauchy-Schwarz
    even = geo.reparameterize(path, 11)
    steps = geo.step_lengths(even)
    np.testing.assert_allclose(steps, steps.mean(), rtol=2e-2)
    assert geo.length(even) == pytest.approx(geo.length(path), rel=1e-4)


# A long step of an implicit planner's path (B->M, seed 0, 8,000 iterations): the inverse retraction from its
# first point fails, the one from its second converges.
LONG_STEP = (
    [1.0991953748339498, -0.4897745429789378, 1.238553388415945, -2.4482455482272423, -0.35559697034251997,
     0.9580131078447565, -0.4414320652163419, 0.6730231126214491, 1.2813635179950535, 1.219018217210738,
     -1.0660704504385554, 0.5959192419092934, 2.1218207868246273, -0.491300643767493],
    [0.5265753210778082, -0.7300904335627758, 0.8913255066169187, -2.0706801619549826, -0.7806617009978756,
     0.8449932982785279, -0.14149186772357222, 0.3111936596192119, 1.1424325444559733, 1.7010383114841006,
     -1.5094296243239504, 0.6407152515692945, 2.9107647015742506, -1.4513684971878678],
)


def test_a_step_measured_one_way_only_has_its_other_way_length(ws):
    """A path's step whose implicit distance fails from its first point is measured from its second, so the
    length of a path the planner returned is finite (it printed "final inf" before)."""
    geo = ws.geometry("implicit", "euclidean")
    x, y = (np.array(p) for p in LONG_STEP)
    assert np.linalg.norm(geo.manifold.constraint(x)) < 1e-9 and np.linalg.norm(geo.manifold.constraint(y)) < 1e-9
    assert geo.distance(x, y) == np.inf
    back = geo.distance(y, x)
    assert 1.7 < back < 1.8
    path = np.array([x, y, x])  # the step both ways in one path
    np.testing.assert_allclose(geo.step_lengths(path), [back, back], rtol=1e-12)
    assert geo.length(path) == pytest.approx(2 * back, rel=1e-12)
    geo.reparameterize(path[:2], 5)  # no step without a finite length


@pytest.mark.parametrize(("representation", "metric"), [("explicit", "euclidean"), ("explicit", "kinetic"),
                                                         ("explicit", "flat"), ("implicit", "euclidean"),
                                                         ("implicit", "kinetic")])
def test_pair_distances_equal_the_single_pair_distance(ws, representation, metric):
    """The batched midpoint distances equal `distance` row by row (1e-12 relative), and the implicit `distance`
    equals its numpy reference (1e-9 relative: the inverse retractions stop at 1e-8 rad either way)."""
    rng = np.random.default_rng(17)
    U = ws.explicit.sample(rng, 24)
    V = U + 0.02 * rng.standard_normal(U.shape)
    (QU, oku), (QV, okv) = ws.explicit.phi_batch(U), ws.explicit.phi_batch(V)
    keep = oku & okv & ws.explicit.phi_batch(0.5 * (U + V))[1]
    assert keep.sum() >= 12
    X, Y = (U[keep], V[keep]) if representation == "explicit" else (QU[keep], QV[keep])
    geo = ws.geometry(representation, metric)
    batch = geo.pair_distances(X, Y)
    single = np.array([geo.distance(x, y) for x, y in zip(X, Y, strict=True)])
    assert np.all(np.isfinite(batch))
    np.testing.assert_allclose(single, batch, rtol=1e-12, atol=0)
    if representation == "implicit":
        ref = np.array([geo.distance_reference(x, y) for x, y in zip(X, Y, strict=True)])
        np.testing.assert_allclose(single, ref, rtol=1e-9, atol=0)


@pytest.mark.parametrize("metric", ["euclidean", "kinetic"])
def test_compiled_chart_distances_match_the_numpy_reference(ws, metric):
    """The explicit midpoint distance in one compiled call (`workbench.kernels.midpoint`) against phi, Dphi and
    the metric's matrix in numpy, pair by pair, to 1e-12 relative, on seeded pairs at planner-edge lengths and at
    lengths whose midpoints often leave the chart (inf exactly where the reference's is)."""
    geo = ws.geometry("explicit", metric)
    rng = np.random.default_rng(23)
    U = ws.explicit.sample(rng, 200)
    V = U + np.where(np.arange(200)[:, None] < 100, 0.05, 1.5) * rng.standard_normal(U.shape) / np.sqrt(8)
    got = geo.pair_distances(U, V)
    ref = np.array([geo.chart_distance_reference(u, v) for u, v in zip(U, V, strict=True)])
    np.testing.assert_array_equal(np.isfinite(got), np.isfinite(ref))
    fin = np.isfinite(ref)
    assert fin[:100].sum() >= 90 and 10 <= fin[100:].sum() <= 90  # both kinds of pair are exercised
    assert np.max(np.abs(got[fin] - ref[fin]) / ref[fin]) <= 1e-12


class _DoubledKinetic:
    """A user's AmbientMetric that the compiled kernels do not know: G(q) = 2 M(q)."""

    name = "doubled-kinetic"

    def __init__(self, robot) -> None:
        self.robot = robot

    def matrix(self, q: np.ndarray) -> np.ndarray:
        return 2.0 * self.robot.mass_matrix(q)

    def matrix_batch(self, Q: np.ndarray) -> np.ndarray:
        return 2.0 * self.robot.mass_matrix_batch(Q)


@pytest.mark.parametrize("representation", ["explicit", "implicit"])
def test_a_metric_the_kernels_do_not_know_is_not_taken_for_another(ws, representation):
    """An AmbientMetric other than Euclidean and KineticEnergy gets its own matrix in the midpoint distance, not
    the compiled Euclidean or kinetic one: G = 2 M gives sqrt(2) times the kinetic distances, pair by pair, and the
    numpy references agree."""
    kinetic = ws.geometry(representation, "kinetic")
    doubled = InducedGeometry(kinetic.manifold, _DoubledKinetic(ws.robot))
    rng = np.random.default_rng(5)
    U = ws.explicit.sample(rng, 16)
    V = U + 0.05 * rng.standard_normal(U.shape) / np.sqrt(8)
    (QU, oku), (QV, okv) = ws.explicit.phi_batch(U), ws.explicit.phi_batch(V)
    keep = oku & okv & ws.explicit.phi_batch(0.5 * (U + V))[1]
    assert keep.sum() >= 8
    X, Y = (U[keep], V[keep]) if representation == "explicit" else (QU[keep], QV[keep])
    got = doubled.pair_distances(X, Y)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, np.sqrt(2.0) * kinetic.pair_distances(X, Y), rtol=1e-9)
    reference = doubled.chart_distance_reference if representation == "explicit" else doubled.distance_reference
    np.testing.assert_allclose(got, [reference(x, y) for x, y in zip(X, Y, strict=True)], rtol=1e-9)


@pytest.mark.parametrize("metric", ["euclidean", "kinetic"])
def test_ambient_metric_batches_equal_the_single_matrices(ws, chart_points, metric):
    """matrix_batch (N, 14, 14) row by row equals matrix(q), and no rows give (0, 14, 14)."""
    G = ws.geometry("implicit", metric).metric
    Q = ws.explicit.configurations(chart_points[:5])
    np.testing.assert_array_equal(G.matrix_batch(Q), np.array([G.matrix(q) for q in Q]))
    assert G.matrix_batch(np.empty((0, 14))).shape == (0, 14, 14)
