"""What the app keeps beside the pipeline's motions (`workbench.motion.Motion`): their view state (`View`: shown
or hidden, which shade of the metric's colour), playback `Timeline`s and the results table. No viser here.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from workbench.motion import Motion
from workbench.session import check_name

METRIC_COLORS = {"flat": (240, 135, 20), "euclidean": (35, 105, 225), "kinetic": (35, 160, 65)}
METRIC_NAMES = {"flat": "flat", "euclidean": "Euclidean", "kinetic": "kinetic energy"}
PLAYBACK_RATE = 100.0  # Hz: samples of a timeline (the 1 kHz trajectory is subsampled)
FALLBACK_SPEED = 0.5  # rad/s of joint-space arc length when a motion has no retimed trajectory


@dataclass
class View:
    """How the app shows one motion: `visible` in the scene, `shade` 0 (the metric's colour) or 1, 2, ... (darker
    and lighter shades of it, so that two motions of one metric differ)."""

    metric: str
    visible: bool = True
    shade: int = 0

    @property
    def color(self) -> tuple[int, int, int]:
        return shade_color(METRIC_COLORS[self.metric], self.shade)


POSE_NAME, CONFIGURATION_NAME = "pose", "here"  # a book-pose endpoint, a configuration endpoint (plan from here)


def endpoint_name(endpoint: object) -> str:
    """How a start or goal is named in labels, titles and the table: a compartment by its name, a book pose (4, 4)
    as 'pose', a configuration (14,) as 'here' (the app's configurations come from playback: plan from here)."""
    if isinstance(endpoint, str):
        return endpoint
    return POSE_NAME if np.shape(endpoint) == (4, 4) else CONFIGURATION_NAME


def endpoint_key(endpoint: object) -> tuple:
    """A hashable key of a start or goal (motions of one problem share it): the name, or the rounded values."""
    if isinstance(endpoint, str):
        return (endpoint,)
    return (endpoint_name(endpoint), *np.round(np.asarray(endpoint, dtype=float).ravel(), 6).tolist())


def problem_name(start: object, goal: object) -> str:
    """'B→T', 'M→pose', 'here→T'."""
    return f"{endpoint_name(start)}→{endpoint_name(goal)}"


def title(motion: Motion) -> str:
    """'B→T explicit/euclidean' (with ' +s' when smoothed); 'pose' or 'here' for a custom endpoint."""
    return (f"{problem_name(motion.start, motion.goal)} {motion.representation}/{motion.metric}"
            + (" +s" if motion.smoothed else ""))


SHADE_FACTORS = (0.0, -0.45, 0.45, -0.7, 0.7, -0.25, 0.25, -0.85, 0.85, -0.6)  # <0 towards black, >0 white


def shade_color(base: tuple[int, int, int], shade: int) -> tuple[int, int, int]:
    """Shade `shade` of a metric colour: 0 is the colour itself, then alternately darker and lighter."""
    f = SHADE_FACTORS[shade % len(SHADE_FACTORS)]
    target = 0.0 if f < 0 else 255.0
    return tuple(int(round(c + abs(f) * (target - c))) for c in base)  # noqa: RUF046 - numpy floats


def free_shade(views: list[View], metric: str) -> int:
    """The smallest shade no kept motion of `metric` uses."""
    taken = {v.shade for v in views if v.metric == metric}
    return next(k for k in range(len(taken) + 1) if k not in taken)


def make_label(index: int, start: object, goal: object, representation: str, metric: str) -> str:
    """'m3_BT_exp_kinetic' between compartments; 'm4_M-pose_exp_euclidean', 'm5_here-T_imp_kinetic' when an
    endpoint is a book pose or a configuration (`endpoint_name`); always a valid session name part."""
    a, b = endpoint_name(start), endpoint_name(goal)
    problem = f"{a}{b}" if isinstance(start, str) and isinstance(goal, str) else f"{a}-{b}"
    return check_name(f"m{index}_{problem}_{representation[:3]}_{metric}", "label")


# ------------------------------------------------------------------------------------------------- timeline


@dataclass
class Timeline:
    """What playback shows: sample times `t` (M,) s, configurations `q` (M, 14), book poses (M, 4, 4)."""

    t: np.ndarray
    q: np.ndarray
    book: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def index(self, time: float) -> int:
        return int(np.clip(np.searchsorted(self.t, time, side="right") - 1, 0, len(self.t) - 1))


def timeline_times(motion: Motion, rate: float = PLAYBACK_RATE) -> tuple[np.ndarray, np.ndarray]:
    """Sample times and configurations for playback: the retimed trajectory subsampled to `rate`, or (no
    trajectory) the path at a constant joint-space speed of FALLBACK_SPEED rad/s."""
    if motion.trajectory is not None:
        t, q = motion.trajectory.t, motion.trajectory.q
        step = max(1, round(1.0 / (rate * max(float(np.median(np.diff(t))), 1e-6))))
        idx = np.unique(np.r_[np.arange(0, len(t), step), len(t) - 1])
        return t[idx], q[idx]
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(motion.q, axis=0), axis=1))]
    total = max(s[-1] / FALLBACK_SPEED, 1e-3)
    t = np.arange(0.0, total, 1.0 / rate)
    t = np.r_[t, total] if t[-1] < total else t
    sq = s / s[-1] * total if s[-1] > 0 else np.linspace(0.0, total, len(s))
    q = np.column_stack([np.interp(t, sq, motion.q[:, j]) for j in range(14)])
    return t, q


def make_timeline(robot, motion: Motion) -> Timeline:
    """The playback timeline of `motion`; `robot` gives the book poses (call it under the app's robot lock)."""
    t, q = timeline_times(motion)
    return Timeline(t, q, robot.book_poses(q))


# -------------------------------------------------------------------------------------------------- table

TABLE_COLUMNS = ("#", "problem", "metric", "L_E", "L_KE", "T (s)", "plan (s)", "smooth (s)")


def table_rows(motions: list[Motion]) -> list[tuple[str, ...]]:
    """One row of strings per motion, in TABLE_COLUMNS order."""
    rows = []
    for i, m in enumerate(motions, 1):
        smooth = m.timings.get("smooth")
        rep = {"explicit": "exp", "implicit": "imp"}[m.representation]
        rows.append((str(i), f"{problem_name(m.start, m.goal)} {rep}", m.metric + (" +s" if m.smoothed else ""),
                     f"{m.lengths['euclidean']:.3f}", f"{m.lengths['kinetic']:.3f}",
                     "—" if m.duration is None else f"{m.duration:.2f}",
                     f"{m.timings.get('plan', 0.0) + m.timings.get('postprocess', 0.0):.2f}",
                     "—" if smooth is None else f"{smooth:.2f}"))
    return rows


BEST_COLUMNS = {3: "euclidean", 4: "kinetic", 5: "T", 6: "plan", 7: "smooth"}  # lower is better
BEST_MARK = "★"


def best_cells(motions: list[Motion], rows: list[tuple[str, ...]]) -> set[tuple[int, int]]:
    """(row, column) of the best value of each column among the motions of the same problem (start, goal), when
    that problem has at least two motions with a value there; ties are all marked."""
    out: set[tuple[int, int]] = set()
    groups: dict[tuple, list[int]] = {}
    for i, m in enumerate(motions):
        groups.setdefault((endpoint_key(m.start), endpoint_key(m.goal)), []).append(i)
    for members in groups.values():
        for col in BEST_COLUMNS:
            values = [(float(rows[i][col]), i) for i in members if rows[i][col] != "—"]
            if len(values) < 2:
                continue
            best = min(v for v, _ in values)
            out |= {(i, col) for v, i in values if v == best}
    return out


def table_html(motions: list[Motion], views: dict[str, View]) -> str:
    """The results table as HTML (motion colour swatches; lengths are induced lengths of the final path; the best
    value per column and problem is marked)."""
    head = "".join(f"<th style='padding:2px 4px;text-align:left'>{c}</th>" for c in TABLE_COLUMNS)
    rows = table_rows(motions)
    best = best_cells(motions, rows)
    body = []
    for i, (m, row) in enumerate(zip(motions, rows, strict=True)):
        r, g, b = views[m.label].color
        swatch = f"<span style='display:inline-block;width:9px;height:9px;background:rgb({r},{g},{b})'></span> "
        cells = [row[0], row[1], swatch + row[2], *row[3:]]
        cells = [f"<b>{c} {BEST_MARK}</b>" if (i, col) in best else c for col, c in enumerate(cells)]
        style = "" if views[m.label].visible else " style='opacity:0.45'"
        body.append(f"<tr{style} title='{m.label}'>"
                    + "".join(f"<td style='padding:2px 4px'>{c}</td>" for c in cells) + "</tr>")
    if not body:
        body.append(f"<tr><td colspan='{len(TABLE_COLUMNS)}' style='padding:2px 4px'>no results yet</td></tr>")
    return ("<div style='font-size:0.7em;overflow-x:auto'><table style='border-collapse:collapse'>"
            f"<thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"
            "<div style='opacity:0.7;margin-top:3px'>L_E, L_KE: induced Euclidean and kinetic-energy length of the "
            "final path; T: retimed duration; plan: planning + post-processing; +s: smoothed; "
            f"{BEST_MARK}: lowest in its column among the motions of the same problem</div></div>")


def book_path(robot, motion: Motion, step: float = 0.02) -> np.ndarray:
    """Book-centre positions (K, 3) along a motion's joint path (`book_points`)."""
    return book_points(robot, motion.q, step)


def book_points(robot, q: np.ndarray, step: float = 0.02) -> np.ndarray:
    """Book-centre positions (K, 3) along a joint path q (N, 14), densified to <= `step` rad of joint motion per
    step."""
    pts = [q[:1]]
    for a, b in itertools.pairwise(q):
        m = max(1, int(np.ceil(np.max(np.abs(b - a)) / step)))
        s = np.linspace(0.0, 1.0, m + 1)[1:, None]
        pts.append(a + s * (b - a))
    Q = np.concatenate(pts)
    return robot.book_poses(Q)[:, :3, 3]
