import math

import numpy as np

from workbench.geometry.metrics import KineticEnergy
from workbench.kernels.projection import INVERSE_RETRACTION_SLACK, inverse_retraction_hopeless


def test_dh_matches_finite_differences(ws, chart_points, rng):
    im = ws.implicit
    for u in chart_points[:30]:
        q = ws.explicit.phi(u) + 0.05 * rng.standard_normal(14)  # also off the manifold
        H = im.constraint_jacobian(q)
        fd = np.empty((6, 14))
        for j in range(14):
            dq = np.zeros(14)
            dq[j] = 1e-6
            fd[:, j] = (im.constraint(q + dq) - im.constraint(q - dq)) / 2e-6
        assert np.linalg.norm(fd - H) <= 1e-6 * np.linalg.norm(H)


def test_projection_converges_from_small_perturbations(ws, chart_points, rng):
    im = ws.implicit
    for u in chart_points[:50]:
        q = ws.explicit.phi(u) + 1e-2 * rng.standard_normal(14)
        res = im.project(q)
        assert res.converged and res.iterations <= 10
        assert np.max(np.abs(im.constraint(res.q))) <= 1e-10
        assert (type(res.converged), type(res.iterations), type(res.residual)) == (bool, int, float)


def test_projection_reports_failure_far_off(ws, rng):
    im = ws.implicit
    stretched = [0.0, 1.5, 0.0, -0.1, 0.0, 1.6, 0.0]
    q = np.array([np.pi / 2, *stretched[1:], -np.pi / 2, *stretched[1:]])  # arms reach outwards, hands 2.5 m apart
    res = im.project(q, max_iterations=10)
    assert not res.converged and res.residual > 1e-3


def test_projection_settings_reach_the_compiled_projection(ws, chart_points, rng):
    """A setting assigned after construction (as the planning space's sampling does with max_displacement) is the one
    the compiled projection uses, coerced to the type it is compiled for; restoring it restores the results bit for
    bit, and a per-call tolerance or iteration cap equals a manifold built with it."""
    im = ws.implicit
    q = ws.explicit.phi(chart_points[0]) + 1e-2 * rng.standard_normal(14)
    before = im.project(q)
    assert before.converged
    moved = float(np.max(np.abs(before.q - q)))
    saved = im.max_displacement, im.max_step, im.max_iterations
    try:
        im.max_displacement = 0.5 * moved  # a projection that must move a joint further than this fails
        assert isinstance(im.max_displacement, float)
        assert im.projection_kernel_args[2][4] == im.max_displacement  # the compiled edge kernels' settings too
        im.max_step = 0.25 * moved  # so that the summed steps pass max_displacement before convergence
        assert not im.project(q).converged
        assert not im.project_batch(q[None])[1][0]
        im.max_iterations = 1.0  # coerced to int
        assert type(im.max_iterations) is int and im.project(q).iterations <= 1
    finally:
        im.max_displacement, im.max_step, im.max_iterations = saved
    again = im.project(q)
    assert np.array_equal(again.q, before.q) and again[1:] == before[1:]
    built = type(im)(ws.robot, tolerance=1e-6, max_iterations=2)
    for res in (built.project(q), im.project(q, tolerance=1e-6, max_iterations=2)):
        assert res.iterations <= 2
    assert np.array_equal(built.project(q).q, im.project(q, tolerance=1e-6, max_iterations=2).q)
    assert np.array_equal(built.project_batch(q[None])[0][0], im.project(q, tolerance=1e-6, max_iterations=2).q)


def test_metric_weighted_projection(ws, chart_points, rng):
    """The metric-weighted step lands on Q with a correction G-orthogonal to the tangent space (first order)."""
    im = ws.implicit
    metric = KineticEnergy(ws.robot)
    q0 = ws.explicit.phi(chart_points[5])
    B = im.tangent_basis(q0)
    n = 1e-4 * rng.standard_normal(14)
    n -= B @ (B.T @ n)  # a normal offset, so the projection should come back near q0
    res = im.project(q0 + n, metric=metric)
    assert res.converged
    G = metric.matrix(q0)

    def tangential_share(corr):
        return np.linalg.norm(B.T @ G @ corr) / np.linalg.norm(G @ corr)

    weighted = tangential_share(res.q - (q0 + n))
    euclidean = tangential_share(im.project(q0 + n).q - (q0 + n))
    assert weighted < 1e-3 and weighted < 0.01 * euclidean


def test_retraction_identities(ws, chart_points, rng):
    im = ws.implicit
    for u in chart_points[:15]:
        q = ws.explicit.phi(u)
        B = im.tangent_basis(q)
        np.testing.assert_allclose(B.T @ B, np.eye(8), atol=1e-12)
        assert np.max(np.abs(im.constraint_jacobian(q) @ B)) < 1e-12
        np.testing.assert_allclose(im.retract(q, np.zeros(14)).q, q, atol=1e-12)  # R_q(0) = q
        v = B @ rng.standard_normal(8)
        t = 1e-5
        d = (im.retract(q, t * v).q - im.retract(q, -t * v).q) / (2 * t)  # D R_q(0)[v] = v
        np.testing.assert_allclose(d, v, atol=1e-6 * np.linalg.norm(v))
        q2 = im.retract(q, 0.1 * B @ rng.standard_normal(8)).q  # R_q(R_q^-1(q')) = q'
        w = im.inverse_retract(q, q2)
        assert w is not None
        np.testing.assert_allclose(im.retract(q, w).q, q2, atol=1e-10)
        np.testing.assert_allclose(B @ (B.T @ w), w, atol=1e-12)  # w is tangent at q


def test_inverse_retraction_hopeless_extrapolates_the_last_contraction():
    """error (e_k / e_(k-1))^(left + slack) > tolerance, and never after the first step."""
    slack = INVERSE_RETRACTION_SLACK
    assert not inverse_retraction_hopeless(1e-3, math.inf, 0, 1e-8)
    assert inverse_retraction_hopeless(1e-3, 2e-3, 3, 1e-8)  # 1e-3 / 2^(3 + slack) > 1e-8
    assert not inverse_retraction_hopeless(1e-3, 2e-3, 30, 1e-8)
    left = 10  # exactly at the boundary: 1e-3 (1/2)^(left + slack) against tolerances just above and below it
    bound = 1e-3 * 0.5 ** (left + slack)
    assert inverse_retraction_hopeless(1e-3, 2e-3, left, 0.99 * bound)
    assert not inverse_retraction_hopeless(1e-3, 2e-3, left, 1.01 * bound)
    assert inverse_retraction_hopeless(1e-3, 0.9e-3, 40, 1e-8)  # a growing error


def test_inverse_retraction_stops_a_hopeless_pair_before_its_iterations_run_out(ws, chart_points, monkeypatch):
    """Far pairs whose fixed-point iteration contracts too slowly return None after fewer than max_iterations
    retractions (each converged), and the plain iteration from the same start is still above the tolerance after
    all of them; near pairs give the same v as the plain iteration."""
    im = ws.implicit
    tolerance, cap = 1e-8, 20
    Q = ws.explicit.configurations(chart_points[:40])
    calls: list[bool] = []
    project = im.project

    def counting_project(q, *args, **kwargs):
        res = project(q, *args, **kwargs)
        calls.append(res.converged)
        return res

    def plain(q, target):
        B = im.tangent_basis(q)
        P = B @ B.T
        v = P @ (target - q)
        for _ in range(cap):
            err = target - project(q + v, tolerance=0.1 * tolerance).q
            if np.max(np.abs(err)) <= tolerance:
                return v
            v = v + P @ err
        return None

    monkeypatch.setattr(im, "project", counting_project)
    stopped = 0
    for a, b in zip(Q[:20], Q[20:], strict=True):
        calls.clear()
        v = im.inverse_retract(a, b, tolerance=tolerance, max_iterations=cap)
        if v is None and len(calls) < cap and all(calls):
            stopped += 1
            assert plain(a, b) is None
    for q in Q[:10]:
        target = project(q + 0.05 * im.tangent_basis(q) @ np.linspace(-1, 1, 8)).q
        v = im.inverse_retract(q, target, tolerance=tolerance, max_iterations=cap)
        assert v is not None
        np.testing.assert_array_equal(v, plain(q, target))
    assert stopped >= 3
