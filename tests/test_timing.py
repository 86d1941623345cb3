import dataclasses
import itertools

import numpy as np
import pytest
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree

from workbench.errors import TimingError, WorkbenchError
from workbench.robot import panda_limits
from workbench.timing import Trajectory, check, retime

LIMITS = panda_limits()
SAFETY = 0.9


def smooth_path(n: int = 300, seed: int = 0) -> np.ndarray:
    """A smooth 14-D curve (n, 14) inside the Panda limits: three seeded sinusoid harmonics about mid-range."""
    rng = np.random.default_rng(seed)
    mid, half = (LIMITS.q_lo + LIMITS.q_hi) / 2, (LIMITS.q_hi - LIMITS.q_lo) / 2
    s = np.linspace(0.0, 1.0, n)[:, None]
    return mid + sum(
        0.5 / k * half * rng.uniform(-1, 1, 14) * np.sin(np.pi * k * s + rng.uniform(0, 2 * np.pi, 14))
        for k in (1, 2, 3)
    )


def distance_to_polyline(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance of each point (P, D) to the polyline through poly (M, D), via the two segments at the nearest vertex."""
    k = cKDTree(poly).query(points)[1]
    out = np.full(len(points), np.inf)
    for lo in (np.clip(k - 1, 0, len(poly) - 2), np.clip(k, 0, len(poly) - 2)):
        a, b = poly[lo], poly[lo + 1]
        u = np.clip(np.sum((points - a) * (b - a), axis=1) / np.sum((b - a) ** 2, axis=1), 0.0, 1.0)
        out = np.minimum(out, np.linalg.norm(points - (a + u[:, None] * (b - a)), axis=1))
    return out


@pytest.fixture(scope="module")
def path() -> np.ndarray:
    return smooth_path()


@pytest.fixture(scope="module")
def traj(path) -> Trajectory:
    return retime(path, LIMITS, safety=SAFETY)


def test_retimed_smooth_path_meets_every_limit_at_1khz(path, traj):
    report = check(traj, LIMITS)
    assert report.ok, report.violations()
    assert report.violations() == []
    assert report.vel_ratio <= SAFETY and report.acc_ratio <= SAFETY and report.jerk_ratio <= SAFETY
    assert report.vel_ratio > 0.85 and report.acc_ratio > 0.85  # near time-optimal, not merely slow
    assert report.position_violation == 0.0
    assert report.starts_at_rest and report.ends_at_rest
    np.testing.assert_array_equal(traj.dq[[0, -1]], 0.0)
    np.testing.assert_allclose(traj.ddq[[0, -1]], 0.0, atol=1e-9)


def test_samples_are_uniform_1ms_from_0_to_duration(traj):
    M = traj.t.shape[0]
    assert traj.q.shape == traj.dq.shape == traj.ddq.shape == (M, 14)
    assert traj.t[0] == 0.0 and traj.t[-1] == traj.duration
    np.testing.assert_allclose(np.diff(traj.t), 1e-3, rtol=0, atol=1e-12)
    assert 1.0 < traj.duration < 10.0


def test_motion_follows_the_path_from_first_to_last_waypoint(path, traj):
    np.testing.assert_allclose(traj.q[[0, -1]], path[[0, -1]], atol=1e-12)
    # the path: cubic spline through the waypoints over chord length, drawn densely (chord sag ~1e-9 rad)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    dense = CubicSpline(arc, path)(np.linspace(0.0, arc[-1], 100_001))
    assert distance_to_polyline(traj.q, dense).max() < 1e-8
    # the analytic derivatives agree with the sampled motion
    np.testing.assert_allclose(np.diff(traj.q, axis=0) / 1e-3, (traj.dq[1:] + traj.dq[:-1]) / 2, atol=1e-3)


def test_check_uses_only_positions(traj):
    blank = dataclasses.replace(traj, dq=np.zeros_like(traj.dq), ddq=np.zeros_like(traj.ddq))
    assert check(blank, LIMITS) == check(traj, LIMITS)


def test_time_compressed_trajectory_fails_the_check(traj):
    q = traj.q[::2]
    fast = Trajectory(t=traj.t[: len(q)], q=q, dq=2 * traj.dq[::2], ddq=4 * traj.ddq[::2],
                      duration=float(traj.t[len(q) - 1]))
    report = check(fast, LIMITS)
    assert not report.ok
    assert report.vel_ratio > 1.7 and report.acc_ratio > 3.4
    text = " ".join(report.violations())
    assert "velocity limit exceeded" in text and "acceleration limit exceeded" in text


def test_step_and_position_excursion_are_reported(traj):
    q = traj.q.copy()
    q[1000:, 3] += 0.01  # a 10 mrad step on joint 3
    report = check(dataclasses.replace(traj, q=q), LIMITS)
    assert not report.ok and report.jerk_ratio > 1.0
    assert report.jerk_at[0] == 3 and abs(report.jerk_at[1] - 1.0) < 2e-3
    assert any(v.startswith("jerk limit exceeded") and "joint 3" in v for v in report.violations())

    q = traj.q + np.where(np.arange(14) == 12, LIMITS.q_hi[12] - traj.q[:, 12].min() + 0.05, 0.0)
    report = check(dataclasses.replace(traj, q=q), LIMITS)
    assert not report.ok and report.position_violation > 0.05 and report.position_at[0] == 12
    assert any("position limit exceeded" in v for v in report.violations())


def test_trajectory_cut_mid_motion_is_not_at_rest(traj):
    cut = slice(200, len(traj.t) - 200)
    report = check(Trajectory(t=traj.t[: len(traj.t) - 400], q=traj.q[cut], dq=traj.dq[cut], ddq=traj.ddq[cut],
                              duration=float(traj.t[len(traj.t) - 401])), LIMITS)
    assert not report.starts_at_rest and not report.ends_at_rest and not report.ok
    assert {"does not start at rest", "does not end at rest"} <= set(report.violations())


@pytest.mark.parametrize(
    ("Q", "message"),
    [
        (smooth_path()[:1], "at least 2 distinct waypoints"),
        (np.repeat(smooth_path()[:1], 5, axis=0), "all equal"),
        (np.where(np.arange(300)[:, None] == 7, np.nan, smooth_path()), "NaN"),
        (smooth_path()[:, :7], r"shape \(N, 14\)"),
        (smooth_path()[0], r"shape \(N, 14\)"),
        (1e-8 * np.linspace(0, 1, 2)[:, None] + smooth_path()[:1], "TOPP-RA found no time parameterization"),
    ],
    ids=["single-point", "identical-points", "nan", "wrong-width", "one-dimensional", "toppra-fails"],
)
def test_degenerate_input_raises_timing_error(Q, message):
    with pytest.raises(TimingError, match=message):
        retime(Q, LIMITS)
    assert issubclass(TimingError, WorkbenchError)


@pytest.mark.parametrize("kind", ["exact", "random-1e-9", "along-chord-1e-6", "random-1e-4"])
def test_near_duplicate_waypoint_keeps_the_bounds(path, traj, kind):
    k = 150
    offset = {
        "exact": np.zeros(14),
        "random-1e-9": 1e-9 * np.random.default_rng(1).standard_normal(14),
        "along-chord-1e-6": 1e-6 * (path[k + 1] - path[k]) / np.linalg.norm(path[k + 1] - path[k]),
        "random-1e-4": 1e-4 * np.random.default_rng(2).standard_normal(14) / np.sqrt(14),
    }[kind]
    Q = np.insert(path, k + 1, path[k] + offset, axis=0)
    dup = retime(Q, LIMITS, safety=SAFETY)
    report = check(dup, LIMITS)
    assert report.ok, report.violations()
    assert max(report.vel_ratio, report.acc_ratio, report.jerk_ratio) <= SAFETY
    assert abs(dup.duration - traj.duration) < 0.01 * traj.duration


def test_retime_is_deterministic(path, traj):
    again = retime(path, LIMITS, safety=SAFETY)
    np.testing.assert_array_equal(again.q, traj.q)
    assert again.duration == traj.duration


def kinked_path(seed: int, corners: int = 6, step: float = 0.05) -> np.ndarray:
    """A densified polyline (n, 14) through `corners` seeded waypoints about mid-range, no joint moving more than
    `step` rad between points: kinked, as the pipeline's paths are."""
    rng = np.random.default_rng(seed)
    mid, half = (LIMITS.q_lo + LIMITS.q_hi) / 2, (LIMITS.q_hi - LIMITS.q_lo) / 2
    W = mid + 0.4 * half * rng.uniform(-1, 1, (corners, 14))
    pieces = [W[:1]]
    for a, b in itertools.pairwise(W):
        k = max(1, int(np.ceil(np.max(np.abs(b - a)) / step)))
        pieces.append(a + (b - a) * (np.arange(1, k + 1) / k)[:, None])
    return np.concatenate(pieces)


def test_a_small_excess_slows_the_motion_without_running_toppra_again(monkeypatch):
    """On kinked paths TOPP-RA's filtered profile exceeds the acceleration target: a large excess lowers TOPP-RA's
    limit and runs it again, a small one (at most STRETCH_BELOW) is removed by slowing the whole motion down on the
    same profile. Every TOPP-RA run after the first follows a pass with a large excess, small excesses occur, and the
    trajectories meet every limit, near time-optimal."""
    import workbench.timing as timing

    runs, excess = [], []
    toppra = timing._toppra_profile
    monkeypatch.setattr(timing, "_toppra_profile", lambda *a, **k: runs.append(len(excess)) or toppra(*a, **k))

    def measured(traj, limits, *a, **k):
        report = check(traj, limits, *a, **k)
        excess.append(max(report.vel_ratio, report.envelope_ratio, report.acc_ratio) / SAFETY)
        return report

    monkeypatch.setattr(timing, "check", measured)
    stretched = 0
    for seed in range(6):
        runs.clear()
        excess.clear()
        report = check(timing.retime(kinked_path(seed), LIMITS, safety=SAFETY), LIMITS)
        assert report.ok, report.violations()
        assert max(report.vel_ratio, report.acc_ratio, report.jerk_ratio) <= SAFETY
        assert report.vel_ratio > 0.85 and report.acc_ratio > 0.85
        assert runs[0] == 0 and all(excess[k - 1] > timing.STRETCH_BELOW for k in runs[1:])
        stretched += sum(e <= timing.STRETCH_BELOW for e in excess[:-1])
    assert stretched >= 2
