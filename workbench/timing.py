"""Time parameterization of a joint path for the 1 kHz Franka interface, and an independent limit check.

`retime` turns a geometric joint path Q (N, 14), radians (left arm joints 0-6, right arm 7-13), into a trajectory
sampled at `rate_hz` that stays on the path, starts and ends at rest, and respects the velocity, acceleration and
jerk limits scaled by `safety` at every sample:

1. The path is the cubic spline through the distinct waypoints, parameterized by chord length s in [0, L] (rad).
   TOPP-RA gets an explicit uniform grid, so the [0, 1] advice (gridpoint proposal) does not apply, and arc length
   keeps it well scaled: with s in [0, 1] it failed on straight paths of 3e-7 to 1e-4 rad.
2. TOPP-RA (toppra, seidel solver) gives the time-optimal path-velocity profile under velocity and acceleration
   limits; read with constant path acceleration between gridpoints it is a C1 piecewise-quadratic s0(t).
3. TOPP-RA does not bound jerk, and s0 jumps in acceleration, also at t = 0 and at the end. Two moving averages of
   s0(t) (window tau_j, then tau_r), computed exactly on the piecewise polynomial, give a C3 profile: the first turns
   each acceleration jump into a ramp of length tau_j (jerk <= swing / tau_j), the second ramps the jerk in and out
   so that the motion leaves and reaches rest smoothly. Filtering s(t), not q(t), keeps the motion on the path.
4. The result is checked by `check` at every sample. Where a ratio still exceeds `safety` (TOPP-RA holds its limits
   only at the gridpoints, the filter averages over a moving window, a kinked path adds jerk at any timing), the
   TOPP-RA velocity or acceleration limit is lowered, or the whole motion slowed down uniformly (jerk, and a
   velocity or acceleration excess of at most STRETCH_BELOW: time scaling is exact, so TOPP-RA's profile is kept and
   not computed again), or the ramp lengthened (rest), and the loop repeats.

With a position-dependent velocity envelope in the limits (the FR3's, `JointLimits.velocity_envelope`), TOPP-RA gets
the envelope along the path as a varying velocity constraint, and `check` measures it at every sample too.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import factorial

import numpy as np
import toppra as ta
import toppra.algorithm as ta_alg
import toppra.constraint as tc
from scipy.interpolate import PPoly

from workbench.errors import TimingError
from workbench.robot import JointLimits, VelocityEnvelope

_MARGIN = 1.002  # aim this much below a target: TOPP-RA and the filter overshoot by up to ~0.2 % between samples
# A velocity or acceleration excess (ratio to its target) up to this is removed by slowing the whole motion down, as
# jerk is: lowering TOPP-RA's limit for it costs one more TOPP-RA run each time (~40 ms), and close to the target the
# filtered profile's peak follows that limit only weakly (on B->M kinetic 0.904, 0.903, 0.900 of the acceleration
# limit in three runs). Measured on ten pipeline paths (seed 0): 21 TOPP-RA runs instead of 28, durations within
# -0.18 % and +0.15 %.
STRETCH_BELOW = 1.02


@dataclass(frozen=True)
class Trajectory:
    """A joint trajectory sampled uniformly in time.

    `t` (M,) seconds, t[0] = 0, step 1/rate_hz, t[-1] = `duration`; `q` (M, 14) rad, `dq` (M, 14) rad/s,
    `ddq` (M, 14) rad/s^2 (analytic derivatives of the time-parameterized spline); joints left 0-6, right 7-13.
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    duration: float


@dataclass(frozen=True)
class TimingReport:
    """Limit compliance of a sampled trajectory, from finite differences of its positions.

    Ratios are max over joints and samples of |derivative| / limit (dimensionless); `position_violation` is the
    largest excursion beyond [q_lo, q_hi] in rad (0 if none). Each `*_at` is (joint index, time in s) of that worst
    value (for positions without violation: the closest approach to a limit). `starts_at_rest` / `ends_at_rest`:
    velocity and acceleration at the first / last sample within tolerance. `envelope_ratio`: max of velocity over
    the position-dependent velocity limit in the direction of motion, at the stricter of the step's two samples
    (0 when the limits have no envelope).
    """

    vel_ratio: float
    acc_ratio: float
    jerk_ratio: float
    position_violation: float
    starts_at_rest: bool
    ends_at_rest: bool
    vel_at: tuple[int, float]
    acc_at: tuple[int, float]
    jerk_at: tuple[int, float]
    position_at: tuple[int, float]
    envelope_ratio: float = 0.0
    envelope_at: tuple[int, float] = (0, 0.0)

    @property
    def ok(self) -> bool:
        """True when every ratio is <= 1, positions are within the limits, and it starts and ends at rest."""
        return not self.violations()

    def violations(self) -> list[str]:
        """One human-readable line per violated limit; empty when `ok`."""
        out = [
            f"{name} limit exceeded: max |{symbol}|/limit = {ratio:.3f} (joint {j}, t = {t:.3f} s)"
            for name, symbol, ratio, (j, t) in (
                ("velocity", "dq", self.vel_ratio, self.vel_at),
                ("acceleration", "ddq", self.acc_ratio, self.acc_at),
                ("jerk", "dddq", self.jerk_ratio, self.jerk_at),
            )
            if ratio > 1.0
        ]
        if self.envelope_ratio > 1.0:
            j, t = self.envelope_at
            out.append(f"position-dependent velocity limit exceeded: max |dq|/limit(q) = {self.envelope_ratio:.3f} "
                       f"(joint {j}, t = {t:.3f} s)")
        if self.position_violation > 0.0:
            j, t = self.position_at
            out.append(f"position limit exceeded by {self.position_violation:.3g} rad (joint {j}, t = {t:.3f} s)")
        out += [f"does not {what} at rest" for what, flag in (("start", self.starts_at_rest),
                                                                ("end", self.ends_at_rest)) if not flag]
        return out


def retime(
    Q: np.ndarray,
    limits: JointLimits,
    safety: float = 0.9,
    rate_hz: float = 1000.0,
    n_grid: int = 1001,
    min_step: float = 1e-2,
    max_iter: int = 10,
) -> Trajectory:
    """Time-parameterize the joint path Q (N, 14), rad, into a rest-to-rest trajectory sampled at `rate_hz` (Hz).

    Velocity, acceleration and jerk stay within `safety` times `limits.dq_max`, `ddq_max`, `dddq_max` (and the
    velocity within `safety` times the velocity envelope, if the limits have one) at every sample, as measured by
    `check`, and the motion starts and ends at rest. It follows the cubic spline through Q's
    waypoints, from Q[0] to Q[-1]; positions are not altered, so position limits are the path's business.
    Waypoints closer than `min_step` x the median waypoint spacing (Euclidean in R^14) to the previous kept one
    are dropped: near-duplicates only kink the spline. `n_grid`: TOPP-RA gridpoints, uniform in arc length; `max_iter`
    bounds the tighten-and-retry loop. Raises TimingError on degenerate Q (wrong shape, NaN/inf, fewer than 2
    distinct waypoints), when TOPP-RA fails (also where the envelope allows no motion along the path: within a few
    mrad of an FR3 joint's end, moving towards it), or when the loop does not reach compliance.
    """
    if not 0.0 < safety <= 1.0 or not rate_hz > 0.0:
        raise TimingError(f"need 0 < safety <= 1 and rate_hz > 0, got safety {safety}, rate_hz {rate_hz}")
    if not all(np.all(x > 0.0) for x in (limits.dq_max, limits.ddq_max, limits.dddq_max)):
        raise TimingError("velocity, acceleration and jerk limits must all be positive")
    path = _path(Q, limits.dq_max.shape[0], min_step)
    scale_v = scale_a = safety / _MARGIN  # TOPP-RA holds its limits only at the gridpoints: aim slightly low
    tau_j = float(np.max(2.0 * limits.ddq_max / limits.dddq_max))  # a full -a..+a swing within the jerk limit
    tau_r = tau_j
    slow = 1.0
    profile, s = None, None
    for _ in range(max_iter):
        if profile is None:
            profile = _toppra_profile(path, _velocity_constraint(path, limits, scale_v), scale_a * limits.ddq_max,
                                      n_grid)
            s = None
        s0, T0 = profile
        if s is None:
            s = _moving_average(_moving_average(s0, tau_j), tau_r)
        traj = _sample(path, s, T0 + tau_j + tau_r, slow, rate_hz)
        report = check(traj, limits)
        r_v, r_a, r_j = (r / safety for r in (max(report.vel_ratio, report.envelope_ratio), report.acc_ratio,
                                              report.jerk_ratio))
        at_rest = report.starts_at_rest and report.ends_at_rest
        if max(r_v, r_a, r_j) <= 1.0 and at_rest:
            return traj
        # velocity, acceleration and jerk scale with slow^-1, slow^-2 and slow^-3, whatever their source
        if max(r_v, r_a) <= STRETCH_BELOW:
            slow *= max(r_v * _MARGIN, (r_a * _MARGIN) ** 0.5, (r_j * _MARGIN) ** (1.0 / 3.0), 1.0)
        else:
            scale_v /= max(r_v * _MARGIN, 1.0)
            scale_a /= max(r_a * _MARGIN, 1.0)
            slow *= max(r_j * _MARGIN, 1.0) ** (1.0 / 3.0)
            profile = None
        if not at_rest:
            tau_r *= 2.0
            s = None
    raise TimingError(
        f"no trajectory within {safety:g} x the limits after {max_iter} iterations; last ratios to the limits: "
        f"velocity {max(report.vel_ratio, report.envelope_ratio):.4f}, acceleration {report.acc_ratio:.4f}, "
        f"jerk {report.jerk_ratio:.4f}, at rest {at_rest}"
    )


def check(
    traj: Trajectory, limits: JointLimits, rest_vel_tol: float = 1e-3, rest_acc_tol: float = 1.0
) -> TimingReport:
    """Measure `traj` against `limits` at every sample, from finite differences of `traj.q` only.

    With dt the sample period: velocity (q[k+1] - q[k]) / dt, acceleration the second difference / dt^2, jerk the
    third difference / dt^3, each ratio to its limit over every joint and sample. At rest at an end: |velocity| <=
    `rest_vel_tol` (rad/s) and |acceleration| <= `rest_acc_tol` (rad/s^2) for the first (last) difference of each
    order; the default 1 rad/s^2 changes the velocity by 1e-3 rad/s within one 1 kHz sample. Raises TimingError
    when `traj.t` is not uniform, has fewer than 4 samples, or `traj.q` does not match it and the limits in shape.
    """
    t, q = traj.t, traj.q
    dts = np.diff(t)
    if t.ndim != 1 or t.shape[0] < 4 or np.ptp(dts) > 1e-9 * max(1.0, float(t[-1])):
        raise TimingError("check needs at least 4 samples, uniformly spaced in time")
    if q.shape != (t.shape[0], limits.dq_max.shape[0]):
        raise TimingError(f"traj.q must have shape ({t.shape[0]}, {limits.dq_max.shape[0]}), got {q.shape}")
    dt = float(np.mean(dts))
    v = np.diff(q, 1, axis=0) / dt
    a = np.diff(q, 2, axis=0) / dt**2
    j = np.diff(q, 3, axis=0) / dt**3
    excess = np.maximum(q - limits.q_hi, limits.q_lo - q)

    def worst(x: np.ndarray, offset: float) -> tuple[float, tuple[int, float]]:
        k, joint = np.unravel_index(np.argmax(x), x.shape)
        return float(x[k, joint]), (int(joint), float(t[0] + (k + offset) * dt))

    def rest(v0: np.ndarray, a0: np.ndarray) -> bool:
        return bool(np.all(np.abs(v0) <= rest_vel_tol) and np.all(np.abs(a0) <= rest_acc_tol))

    vel, vel_at = worst(np.abs(v) / limits.dq_max, 0.5)
    envelope, envelope_at = 0.0, (0, 0.0)
    if limits.velocity_envelope is not None:
        envelope, envelope_at = worst(envelope_ratios(q, v, limits.velocity_envelope), 0.5)
    acc, acc_at = worst(np.abs(a) / limits.ddq_max, 1.0)
    jerk, jerk_at = worst(np.abs(j) / limits.dddq_max, 1.5)
    pos, pos_at = worst(excess, 0.0)
    return TimingReport(
        vel_ratio=vel,
        acc_ratio=acc,
        jerk_ratio=jerk,
        position_violation=max(pos, 0.0),
        starts_at_rest=rest(v[0], a[0]),
        ends_at_rest=rest(v[-1], a[-1]),
        vel_at=vel_at,
        acc_at=acc_at,
        jerk_at=jerk_at,
        position_at=pos_at,
        envelope_ratio=envelope,
        envelope_at=envelope_at,
    )


def envelope_ratios(q: np.ndarray, v: np.ndarray, envelope: VelocityEnvelope) -> np.ndarray:
    """(M-1, n) ratios of the step velocities v (M-1, n) rad/s between samples q (M, n) rad to the envelope's limit in
    their direction, the stricter of the limits at the step's two ends (0 for no motion, inf where the limit is 0)."""
    ratio = np.zeros_like(v)
    for Q in (q[:-1], q[1:]):
        lower, upper = envelope.bounds(Q)
        limit = np.where(v > 0.0, upper, -lower)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(v != 0.0, np.abs(v) / limit, 0.0)
        ratio = np.maximum(ratio, r)
    return ratio


def _velocity_constraint(path: ta.SplineInterpolator, limits: JointLimits, scale: float) -> tc.LinearConstraint:
    """TOPP-RA velocity constraint: `scale` times dq_max, and times the velocity envelope at q(s) if there is one."""
    if limits.velocity_envelope is None:
        return tc.JointVelocityConstraint(scale * limits.dq_max)
    envelope, cap = limits.velocity_envelope, scale * limits.dq_max

    def vlim(s: float) -> np.ndarray:
        lower, upper = envelope.bounds(path(s))
        return np.column_stack([np.maximum(scale * lower, -cap), np.minimum(scale * upper, cap)])

    return tc.JointVelocityConstraintVarying(vlim)


def _path(Q: np.ndarray, n_joints: int, min_step: float) -> ta.SplineInterpolator:
    """Cubic spline through the distinct waypoints of Q, over chord length s in [0, L] (rad).

    A waypoint closer than `min_step` x the median waypoint spacing to the previously kept one is dropped (the last
    waypoint is kept in place of its predecessor), so the path still ends exactly at Q[0] and Q[-1].
    """
    Q = np.asarray(Q, dtype=float)
    if Q.ndim != 2 or Q.shape[1] != n_joints:
        raise TimingError(f"Q must have shape (N, {n_joints}), got {Q.shape}")
    if not np.all(np.isfinite(Q)):
        raise TimingError("Q contains NaN or infinite values")
    if Q.shape[0] < 2:
        raise TimingError(f"Q needs at least 2 distinct waypoints, got {Q.shape[0]}")
    steps = np.linalg.norm(np.diff(Q, axis=0), axis=1)
    tol = min_step * float(np.median(steps[steps > 0.0])) if np.any(steps > 0.0) else 0.0
    keep = [0]
    for i in range(1, Q.shape[0] - 1):
        if np.linalg.norm(Q[i] - Q[keep[-1]]) >= tol:
            keep.append(i)
    if len(keep) > 1 and np.linalg.norm(Q[-1] - Q[keep[-1]]) < tol:
        keep.pop()
    keep.append(Q.shape[0] - 1)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Q[keep], axis=0), axis=1))])
    if not arc[-1] > 0.0:
        raise TimingError(f"Q needs at least 2 distinct waypoints; its {Q.shape[0]} waypoints are all equal")
    return ta.SplineInterpolator(arc, Q[keep])


def _toppra_profile(
    path: ta.SplineInterpolator, velocity: tc.LinearConstraint, amax: np.ndarray, n_grid: int
) -> tuple[PPoly, float]:
    """TOPP-RA rest-to-rest profile s0(t), s(0) = 0 to s(T0) = L, and T0 (s), under the `velocity` constraint and
    the acceleration limits `amax` (rad/s^2). Piecewise quadratic (constant path acceleration between gridpoints),
    C1, held constant before 0 and after T0."""
    grid = np.linspace(*path.path_interval, n_grid)
    inst = ta_alg.TOPPRA([velocity, tc.JointAccelerationConstraint(amax)], path, gridpoints=grid)
    inst.compute_parameterization(0.0, 0.0)
    data = inst.problem_data
    sd = data.sd_vec
    if data.return_code != ta_alg.ParameterizationReturnCode.Ok or not np.all(sd[:-1] + sd[1:] > 0.0):
        length = float(np.sum(np.linalg.norm(np.diff(path(grid), axis=0), axis=1)))
        raise TimingError(f"TOPP-RA found no time parameterization ({data.return_code.value}); path length "
                          f"{length:.3g} rad: it may be too short, or stall where no joint may move")
    ds = np.diff(grid)
    dt = 2.0 * ds / (sd[:-1] + sd[1:])
    sdd = (sd[1:] ** 2 - sd[:-1] ** 2) / (2.0 * ds)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    c = np.vstack([sdd / 2.0, sd[:-1], grid[:-1]])
    c = np.hstack([np.zeros((3, 1)), c, np.array([[0.0], [0.0], [grid[-1]]])])
    return PPoly(c, np.concatenate([[-1.0], t, [t[-1] + 1.0]])), float(t[-1])


def _moving_average(p: PPoly, tau: float) -> PPoly:
    """Exactly t -> (1/tau) * integral of p over [t - tau, t], as a piecewise polynomial one degree higher.

    Assumes p is C^(deg - 1) (true of s0 and of its averages) and constant beyond its ends. Its Taylor
    coefficients at each breakpoint are differences of derivatives of the antiderivative; the top one, constant per
    piece, is evaluated mid-piece, where it is unambiguous.
    """
    P = p.antiderivative()
    x = np.union1d(p.x, p.x + tau)
    order = P.c.shape[0]
    c = np.empty((order, x.shape[0] - 1))
    for m in range(order):
        at = 0.5 * (x[:-1] + x[1:]) if m == order - 1 else x[:-1]
        d = P.derivative(m) if m else P
        c[order - 1 - m] = (d(at) - d(at - tau)) / (tau * factorial(m))
    return PPoly(c, x)


def _sample(path: ta.SplineInterpolator, s: PPoly, T: float, slow: float, rate_hz: float) -> Trajectory:
    """Sample q(t) = path(s(t / stretch)) at rate_hz for a profile s over [0, T] (s); stretch >= slow is the least
    that puts the end T * stretch on a sample."""
    t = np.arange(int(np.ceil(T * slow * rate_hz)) + 1) / rate_hz
    stretch = t[-1] / T
    ts = t / stretch
    sv = np.clip(s(ts), *path.path_interval)
    sd = s.derivative()(ts)[:, None] / stretch
    sdd = s.derivative(2)(ts)[:, None] / stretch**2
    dq_ds, d2q_ds2 = path(sv, 1), path(sv, 2)
    return Trajectory(t=t, q=path(sv), dq=dq_ds * sd, ddq=d2q_ds2 * sd**2 + dq_ds * sdd, duration=float(t[-1]))
