"""The Plots tab's figures as plain data (no viser): a motion's retimed joint velocities against their limits, per
arm, with the bottleneck joint marked, and the trajectory CSV. The bottleneck is `workbench.timing.check`'s
(the joint and time of the largest |dq| / limit, from the positions), on each arm's seven joints.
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


def velocity_figures(motion, limits) -> list[Figure]:
    """Left and right arm: |dq_j| / dq_max_j against time for the seven joints (the retimed trajectory's commanded
    velocities), the limit line at 1, the bottleneck joint drawn thick and named in the legend."""
    t, q, dq = motion.trajectory.t, motion.trajectory.q, motion.trajectory.dq
    idx = np.unique(np.r_[np.linspace(0, len(t) - 1, min(MAX_PLOT_POINTS, len(t))).round().astype(int)])
    out = []
    for side, arm in (("Left", slice(0, 7)), ("Right", slice(7, 14))):
        lim = _arm_limits(limits, arm)
        report = check(Trajectory(t, q[:, arm], dq[:, arm], motion.trajectory.ddq[:, arm], float(t[-1])), lim)
        joint, at = report.vel_at
        ratios = np.abs(dq[:, arm]) / lim.dq_max
        series = [{"label": "t (s)"}]
        for j in range(7):
            mark = j == joint
            series.append({"label": f"J{j + 1}" + (" ◀ bottleneck" if mark else ""), "stroke": JOINT_COLORS[j],
                           "width": 3.0 if mark else 1.0})
        series.append({"label": "limit", "stroke": "#e03131", "width": 1.5, "dash": [6, 4]})
        data = (t[idx], *(ratios[idx, j] for j in range(7)), np.ones(len(idx)))
        summary = (f"{side.lower()} arm bottleneck J{joint + 1} at {report.vel_ratio:.0%} of its velocity limit "
                   f"(t = {at:.2f} s)")
        out.append(Figure(data, tuple(series), f"{side} arm: |dq| / limit (bottleneck J{joint + 1}, "
                                                f"{report.vel_ratio:.0%})", summary, int(joint),
                          float(report.vel_ratio)))
    return out


def trajectory_csv(motion) -> tuple[str, bytes]:
    """(file name, bytes) of the motion's retimed trajectory as the session's CSV (t, q, dq, ddq of 14 joints)."""
    return f"{motion.label}.trajectory.csv", _csv_bytes(result_of(motion))
