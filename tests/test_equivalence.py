"""Theorem 1 measured without Dphi (`workbench.bench.equivalence`): the lifted joint path measured densely in joint
space and the implicit representation's own eq. 12 length agree with the chart measure (Dphi, g = Dphi^T G Dphi) on
chart paths, converge to it as O(step^2), and expose a Dphi that is wrong by 1 %."""

import itertools

import numpy as np
import pytest

from workbench.bench import equivalence

STEP, LEVELS = 4e-3, 3  # joint steps (rad) 4e-3, 2e-3, 1e-3
# Measured at 1e-3 rad (M->T chord | the seeded walk below): joint-space 1.6e-8 | 8.3e-8 relative, eq. 12
# 1.6e-8 | 1.3e-7, both falling 4.0x per halving of the step; Richardson extrapolations agree to 1.1e-13 | 1.3e-11.
# The bounds keep ~8x and ~80x margin and lie far below the 1e-2 of a 1 % error in Dphi.
FINEST_BOUND = 1e-6  # relative, at 1e-3 rad joint steps (also the CLI's pass mark)
EXTRAPOLATED_BOUND = 1e-9  # relative, Richardson extrapolations of the two finest levels
MIN_RATIO = 3.0  # an O(h^2) error falls 4x per halving of the step


@pytest.fixture(scope="module")
def paths(ws):
    """Two chart paths (N, 8): the M->T chord and a 6-step seeded random walk from B."""
    u = {c: ws.explicit.chart(ws.scene.compartments[c].q) for c in "BMT"}
    walk = equivalence.random_walk(ws, u["B"], np.random.default_rng(20261216), steps=6)
    assert len(walk) == 7
    return {"chord M->T": np.stack([u["M"], u["T"]]), "walk B": walk}


@pytest.fixture(scope="module")
def measured(ws, paths):
    return {name: equivalence.measure_levels(ws, U, STEP, LEVELS)[0] for name, U in paths.items()}


def test_subdivide_and_densify_joint(ws, paths):
    U = paths["walk B"]
    S = equivalence.subdivide(U, np.array([1, 2, 3, 1, 1, 4]))
    assert len(S) == 1 + 12
    np.testing.assert_array_equal(S[[0, 1, 3, 6, 7, 8, 12]], U)
    np.testing.assert_allclose(S[4] - S[3], (U[3] - U[2]) / 3, rtol=0, atol=1e-15)
    Ud, Q = equivalence.densify_joint(ws, U, STEP)
    assert np.abs(np.diff(Q, axis=0)).max() <= STEP
    np.testing.assert_array_equal(Q, ws.explicit.phi_batch(Ud)[0])
    # every point lies on a chord of U: the lift of the same parameter path, only sampled more densely
    A, B = U[:-1], U[1:]  # chords (K, 8)
    t = np.clip(np.einsum("mkj,kj->mk", Ud[:, None] - A, B - A) / np.sum((B - A) ** 2, axis=1), 0.0, 1.0)
    gap = np.linalg.norm(Ud[:, None] - (A + t[..., None] * (B - A)), axis=2).min(axis=1)  # (M,)
    assert gap.max() <= 1e-14


def test_dphi_free_measures_agree_with_the_chart_measure(measured):
    for name, levels in measured.items():
        diffs = [equivalence.relative_differences(lv["lengths"]) for lv in levels]
        for kind in ("joint", "implicit"):
            seq = [d[kind] for d in diffs]
            assert seq[-1] <= FINEST_BOUND, (name, kind, seq)
            assert all(a >= MIN_RATIO * b for a, b in itertools.pairwise(seq)), (name, kind, seq)
            extrapolated = equivalence.relative_differences(equivalence.extrapolate(levels))[kind]
            assert extrapolated <= EXTRAPOLATED_BOUND, (name, kind, extrapolated)
        for m in ("euclidean", "kinetic"):
            assert levels[-1]["lengths"][m]["explicit"] > 0.1


def test_a_wrong_dphi_is_detected_by_both_measures(ws, paths, measured, monkeypatch):
    """Dphi scaled by 1.01: the explicit length moves by 1 %, the Dphi-free ones not at all, so both disagree with
    it by ~1e-2 at every step size (the discrepancy does not converge away)."""
    original = ws.explicit.dphi_at
    monkeypatch.setattr(ws.explicit, "dphi_at", lambda q: 1.01 * original(q))
    U = paths["chord M->T"]
    wrong, _ = equivalence.measure_levels(ws, U, STEP, 2)
    right = measured["chord M->T"]
    for lw, lr in zip(wrong, right, strict=False):
        for m in ("euclidean", "kinetic"):
            assert lw["lengths"][m]["joint"] == lr["lengths"][m]["joint"]
            assert lw["lengths"][m]["implicit"] == lr["lengths"][m]["implicit"]
            assert lw["lengths"][m]["explicit"] == pytest.approx(1.01 * lr["lengths"][m]["explicit"], rel=1e-12)
        d = equivalence.relative_differences(lw["lengths"])
        assert d["joint"] > 100 * FINEST_BOUND and d["implicit"] > 100 * FINEST_BOUND, d
    extrapolated = equivalence.relative_differences(equivalence.extrapolate(wrong))
    assert min(extrapolated.values()) > 100 * FINEST_BOUND
    # the compatible entry point (Table I of `bench paper`) sees it too
    lengths, _ = equivalence.measure(ws, U, step=STEP)
    e, i = lengths["euclidean"]
    assert abs(e - i) / i > 100 * FINEST_BOUND
