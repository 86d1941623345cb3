"""The Plots tab's figures as plain data (no viser): a motion's retimed joint positions, velocities and
accelerations against their limits, per arm, with the bottleneck joint marked; the book's height and tilt over time;
and the trajectory CSV. The velocity and acceleration bottlenecks are `workbench.timing.check`'s (the joint and time
of the largest ratio to its limit, from the positions), on each arm's seven joints.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from workbench.session import _csv_bytes, result_of
from workbench.timing import Trajectory, check

MAX_PLOT_POINTS = 400  # samples per series sent to the browser (the 1 kHz trajectory is subsampled)
JOINT_COLORS = ("#1c7ed6", "#f76707", "#37b24d", "#ae3ec9", "#f59f00", "#0ca678", "#e64980")


@dataclass
class Figure:
    """One uPlot chart: `data` (x, y1, ...), `series` configurations, title, and a one-line summary."""

    data: tuple[np.ndarray, ...]
    series: tuple[dict, ...]
    title: str
    summary: str
    bottleneck: int  # joint index within the arm (0-6)
    peak_ratio: float


def _arm_limits(limits, arm: slice):
    return replace(limits, q_lo=limits.q_lo[arm], q_hi=limits.q_hi[arm], dq_max=limits.dq_max[arm],
                   ddq_max=limits.ddq_max[arm], dddq_max=limits.dddq_max[arm], tau_max=limits.tau_max[arm],
                   velocity_envelope=None)


KINDS = ("position", "velocity", "acceleration")
_KIND_TEXT = {"position": ("position", "(q - mid) / half range"), "velocity": ("velocity", "|dq| / limit"),
              "acceleration": ("acceleration", "|ddq| / limit")}


def limit_figures(motion, limits, kind: str) -> list[Figure]:
    """Left and right arm: the seven joints' `kind` ('position', 'velocity' or 'acceleration') of the retimed
    trajectory against its limit, against time (s), the limit lines dashed, the bottleneck joint drawn thick and
    named in the legend. Positions are (q - mid) / half range of [q_lo, q_hi] (signed, limits at -1 and +1;
    bottleneck: the closest approach to a limit); velocities |dq| / dq_max and accelerations |ddq| / ddq_max
    (the commanded values; limit 1; bottleneck: `workbench.timing.check`'s worst joint)."""
    traj = motion.trajectory
    t, q, dq, ddq = traj.t, traj.q, traj.dq, traj.ddq
    idx = np.unique(np.r_[np.linspace(0, len(t) - 1, min(MAX_PLOT_POINTS, len(t))).round().astype(int)])
    name, axis = _KIND_TEXT[kind]
    out = []
    for side, arm in (("Left", slice(0, 7)), ("Right", slice(7, 14))):
        lim = _arm_limits(limits, arm)
        if kind == "position":
            mid, half = 0.5 * (lim.q_hi + lim.q_lo), 0.5 * (lim.q_hi - lim.q_lo)
            ratios = (q[:, arm] - mid) / half
            joint = int(np.argmax(np.max(np.abs(ratios), axis=0)))
            at = float(t[int(np.argmax(np.abs(ratios[:, joint])))])
            peak = float(np.max(np.abs(ratios[:, joint])))
            limit_lines = (np.ones(len(idx)), -np.ones(len(idx)))
        else:
            report = check(Trajectory(t, q[:, arm], dq[:, arm], ddq[:, arm], float(t[-1])), lim)
            ratios = np.abs(dq[:, arm]) / lim.dq_max if kind == "velocity" else np.abs(ddq[:, arm]) / lim.ddq_max
            joint, at = report.vel_at if kind == "velocity" else report.acc_at
            joint = int(joint)
            peak = float(report.vel_ratio if kind == "velocity" else report.acc_ratio)
            limit_lines = (np.ones(len(idx)),)
        series = [{"label": "t (s)"}]
        for j in range(7):
            mark = j == joint
            series.append({"label": f"J{j + 1}" + (" ◀ bottleneck" if mark else ""), "stroke": JOINT_COLORS[j],
                           "width": 3.0 if mark else 1.0})
        for k in range(len(limit_lines)):
            series.append({"label": "limit" if k == 0 else "lower limit", "stroke": "#e03131", "width": 1.5,
                           "dash": [6, 4]})
        data = (t[idx], *(ratios[idx, j] for j in range(7)), *limit_lines)
        closest = "closest to its limit" if kind == "position" else f"at {peak:.0%} of its {name} limit"
        summary = f"{side.lower()} arm {name} bottleneck J{joint + 1} {closest} (t = {float(at):.2f} s" + (
            f", {peak:.0%} of its half range)" if kind == "position" else ")")
        out.append(Figure(data, tuple(series), f"{side} arm {name}: {axis} (bottleneck J{joint + 1}, {peak:.0%})",
                          summary, joint, peak))
    return out


def empty_limit_data(kind: str) -> tuple[np.ndarray, ...]:
    """A blank chart's data for `limit_figures` of `kind` (time, seven joints, its limit lines)."""
    return (np.array([0.0, 1.0]), *(np.array([np.nan, np.nan]) for _ in range(9 if kind == "position" else 8)))


def empty_limit_series(kind: str) -> tuple[dict, ...]:
    """The series of a blank chart for `limit_figures` of `kind` (matching `empty_limit_data`)."""
    lines = ({"label": "limit"}, {"label": "lower limit"}) if kind == "position" else ({"label": "limit"},)
    return ({"label": "t (s)"}, *({"label": f"J{j + 1}"} for j in range(7)), *lines)


def book_figures(timeline) -> list[Figure]:
    """The book over the playback timeline (t (M,) s, book poses (M, 4, 4) world): its centre's height z (m) and its
    tilt (deg, the angle of its own z axis from the world's +z; 0 lying flat)."""
    from .goals import tilt_degrees

    t, book = timeline.t, timeline.book
    idx = np.unique(np.r_[np.linspace(0, len(t) - 1, min(MAX_PLOT_POINTS, len(t))).round().astype(int)])
    z, tilt = book[:, 2, 3], tilt_degrees(book)
    zi, ti = int(np.argmax(z)), int(np.argmax(tilt))
    height = Figure((t[idx], z[idx]), ({"label": "t (s)"}, {"label": "height (m)", "stroke": "#1c7ed6", "width": 2}),
                    f"Book height (m): {z.min():.3f} to {z.max():.3f}",
                    f"book height {z[0]:.3f} → {z[-1]:.3f} m (highest {z[zi]:.3f} m at t = {t[zi]:.2f} s)", 0,
                    float(z.max()))
    tilted = Figure((t[idx], tilt[idx]), ({"label": "t (s)"}, {"label": "tilt (deg)", "stroke": "#f76707",
                                                                "width": 2}),
                    f"Book tilt (deg): at most {tilt.max():.1f}",
                    f"book tilt at most {tilt[ti]:.1f}° (t = {t[ti]:.2f} s)", 0, float(tilt.max()))
    return [height, tilted]


def trajectory_csv(motion) -> tuple[str, bytes]:
    """(file name, bytes) of the motion's retimed trajectory as the session's CSV (t, q, dq, ddq of 14 joints)."""
    return f"{motion.label}.trajectory.csv", _csv_bytes(result_of(motion))
