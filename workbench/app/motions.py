"""The app's results as plain data: `Motion` (one finished plan), its playback `Timeline`, the results table, and
the conversion to and from a `workbench.session.Session`. No viser here.

A session keeps one problem at its top level; the app's motions may come from different problems, so each motion's
problem travels in `settings["motions"]` as a list `[label, start, goal, representation, metric, smoothed, budget,
seed]` (sessions hold JSON scalars and lists only). A session without that list (e.g. one written by the CLI) gives
each result the session's own problem.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from workbench.errors import SessionError
from workbench.scene import COMPARTMENTS
from workbench.session import METRICS, REPRESENTATIONS, MotionResult, Session, check_name

METRIC_COLORS = {"flat": (240, 135, 20), "euclidean": (35, 105, 225), "kinetic": (35, 160, 65)}
METRIC_NAMES = {"flat": "flat", "euclidean": "Euclidean", "kinetic": "kinetic energy"}
PLAYBACK_RATE = 100.0  # Hz: samples of a timeline (the 1 kHz trajectory is subsampled)
FALLBACK_SPEED = 0.5  # rad/s of joint-space arc length when a motion has no retimed trajectory
SETTINGS_VERSION = 1


@dataclass(eq=False)
class Motion:
    """One finished motion. `path` is in planning coordinates (u (N, 8) for explicit, q (N, 14) for implicit),
    `q` (N, 14) its joint path; `trajectory` (t, q, dq, ddq) at 1 kHz or None; `lengths` induced Euclidean and
    kinetic-energy lengths; `timings` seconds per stage (plan, postprocess, smooth, retime, first_solution)."""

    label: str
    start: str
    goal: str
    representation: str
    metric: str
    path: np.ndarray
    q: np.ndarray
    lengths: dict[str, float]
    timings: dict[str, float]
    trajectory: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
    smoothed: bool = False
    budget: float = 0.0
    seed: int = 0
    notes: list[str] = field(default_factory=list)
    visible: bool = True
    shade: int = 0  # 0: the metric's colour; 1, 2, ...: darker and lighter shades of it (set by the app)

    @property
    def color(self) -> tuple[int, int, int]:
        return shade_color(METRIC_COLORS[self.metric], self.shade)

    @property
    def duration(self) -> float | None:
        return float(self.trajectory[0][-1]) if self.trajectory is not None else None

    @property
    def title(self) -> str:
        return f"{self.start}→{self.goal} {self.representation}/{self.metric}"

    def result(self) -> MotionResult:
        """This motion as a session result."""
        t = self.trajectory
        return MotionResult(
            label=self.label, q=np.ascontiguousarray(self.q, dtype=np.float64),
            u=np.ascontiguousarray(self.path, dtype=np.float64) if self.representation == "explicit" else None,
            lengths={k: float(self.lengths[k]) for k in ("euclidean", "kinetic")},
            timings={k: float(v) for k, v in self.timings.items()},
            **({} if t is None else {"trajectory_t": t[0], "trajectory_q": t[1], "trajectory_dq": t[2],
                                     "trajectory_ddq": t[3]}),
        )


SHADE_FACTORS = (0.0, -0.45, 0.45, -0.7, 0.7, -0.25, 0.25, -0.85, 0.85, -0.6)  # <0 towards black, >0 white


def shade_color(base: tuple[int, int, int], shade: int) -> tuple[int, int, int]:
    """Shade `shade` of a metric colour: 0 is the colour itself, then alternately darker and lighter."""
    f = SHADE_FACTORS[shade % len(SHADE_FACTORS)]
    target = 0.0 if f < 0 else 255.0
    return tuple(int(round(c + abs(f) * (target - c))) for c in base)  # noqa: RUF046 - numpy floats


def free_shade(motions: list[Motion], metric: str) -> int:
    """The smallest shade no kept motion of `metric` uses."""
    taken = {m.shade for m in motions if m.metric == metric}
    return next(k for k in range(len(taken) + 1) if k not in taken)


def make_label(index: int, start: str, goal: str, representation: str, metric: str) -> str:
    return check_name(f"m{index}_{start}{goal}_{representation[:3]}_{metric}", "label")


def motion_from_output(output, index: int, request, smoothed_requested: bool) -> Motion:
    """A Motion from a worker's PipelineOutput."""
    return Motion(label=make_label(index, request.start, request.goal, request.representation, request.metric),
                  start=request.start, goal=request.goal, representation=request.representation,
                  metric=request.metric, path=np.asarray(output.path, dtype=float), q=np.asarray(output.q, float),
                  lengths={k: float(v) for k, v in output.lengths.items()}, timings=dict(output.timings),
                  trajectory=output.trajectory, smoothed=bool(output.smoothed and smoothed_requested),
                  budget=float(request.budget), seed=int(request.seed), notes=list(output.notes))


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
        t, q = motion.trajectory[0], motion.trajectory[1]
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
        rows.append((str(i), f"{m.start}→{m.goal} {rep}", m.metric + (" +s" if m.smoothed else ""),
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
    groups: dict[tuple[str, str], list[int]] = {}
    for i, m in enumerate(motions):
        groups.setdefault((m.start, m.goal), []).append(i)
    for members in groups.values():
        for col in BEST_COLUMNS:
            values = [(float(rows[i][col]), i) for i in members if rows[i][col] != "—"]
            if len(values) < 2:
                continue
            best = min(v for v, _ in values)
            out |= {(i, col) for v, i in values if v == best}
    return out


def table_html(motions: list[Motion]) -> str:
    """The results table as HTML (motion colour swatches; lengths are induced lengths of the final path; the best
    value per column and problem is marked)."""
    head = "".join(f"<th style='padding:2px 4px;text-align:left'>{c}</th>" for c in TABLE_COLUMNS)
    rows = table_rows(motions)
    best = best_cells(motions, rows)
    body = []
    for i, (m, row) in enumerate(zip(motions, rows, strict=True)):
        r, g, b = m.color
        swatch = f"<span style='display:inline-block;width:9px;height:9px;background:rgb({r},{g},{b})'></span> "
        cells = [row[0], row[1], swatch + row[2], *row[3:]]
        cells = [f"<b>{c} {BEST_MARK}</b>" if (i, col) in best else c for col, c in enumerate(cells)]
        style = "" if m.visible else " style='opacity:0.45'"
        body.append(f"<tr{style} title='{m.label}'>"
                    + "".join(f"<td style='padding:2px 4px'>{c}</td>" for c in cells) + "</tr>")
    if not body:
        body.append(f"<tr><td colspan='{len(TABLE_COLUMNS)}' style='padding:2px 4px'>no results yet</td></tr>")
    return ("<div style='font-size:0.7em;overflow-x:auto'><table style='border-collapse:collapse'>"
            f"<thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"
            "<div style='opacity:0.7;margin-top:3px'>L_E, L_KE: induced Euclidean and kinetic-energy length of the "
            "final path; T: retimed duration; plan: planning + post-processing; +s: smoothed; "
            f"{BEST_MARK}: lowest in its column among the motions of the same problem</div></div>")


# ---------------------------------------------------------------------------------------------- sessions


def session_of(motions: list[Motion], scene, name: str, problem: dict[str, str] | None = None) -> Session:
    """A session holding `motions`; the top-level problem is `problem` (start, goal, representation, metric) or the
    first motion's."""
    if not motions:
        raise SessionError("nothing to export: plan a motion first")
    first = motions[0]
    p = problem or {"start": first.start, "goal": first.goal, "representation": first.representation,
                    "metric": first.metric}
    rows = [[m.label, m.start, m.goal, m.representation, m.metric, bool(m.smoothed), float(m.budget), int(m.seed)]
            for m in motions]
    settings = {"app_settings_version": SETTINGS_VERSION, "motions": rows}
    return Session(scene_path=str(scene.path), scene_hash=scene.content_hash(), start=p["start"], goal=p["goal"],
                   representation=p["representation"], metric=p["metric"], settings=settings,
                   seed=int(first.seed), results=[m.result() for m in motions], name=check_name(name))


def _motion_meta(session: Session) -> dict[str, list]:
    rows = session.settings.get("motions")
    out: dict[str, list] = {}
    if not isinstance(rows, list):
        return out
    for row in rows:
        ok = (isinstance(row, list) and len(row) == 8 and isinstance(row[0], str) and row[1] in COMPARTMENTS
              and row[2] in COMPARTMENTS and row[1] != row[2] and row[3] in REPRESENTATIONS and row[4] in METRICS
              and not (row[4] == "flat" and row[3] != "explicit") and isinstance(row[5], bool)
              and isinstance(row[6], (int, float)) and not isinstance(row[6], bool)
              and isinstance(row[7], int) and not isinstance(row[7], bool))
        if ok:
            out[row[0]] = row
    return out


def motions_of(session: Session, chart=None) -> list[Motion]:
    """The motions of a loaded session. `chart(q) -> u` supplies chart parameters for an explicit result saved
    without them; SessionError if a result cannot be shown."""
    meta = _motion_meta(session)
    out = []
    for r in session.results:
        row = meta.get(r.label) or [r.label, session.start, session.goal, session.representation, session.metric,
                                    False, float(session.settings.get("budget", 0.0) or 0.0), int(session.seed)]
        _, start, goal, representation, metric, smoothed, budget, seed = row
        if representation == "explicit":
            if r.u is not None:
                path = r.u
            elif chart is not None:
                try:
                    path = np.array([chart(q) for q in r.q])
                except Exception as exc:
                    raise SessionError(f"result {r.label}: explicit, but its configurations are outside the chart "
                                       f"({exc})") from None
            else:
                raise SessionError(f"result {r.label}: explicit, but saved without chart parameters u")
        else:
            path = r.q
        traj = (r.trajectory_t, r.trajectory_q, r.trajectory_dq, r.trajectory_ddq) if r.has_trajectory else None
        out.append(Motion(label=r.label, start=start, goal=goal, representation=representation, metric=metric,
                          path=path, q=r.q, lengths=dict(r.lengths), timings=dict(r.timings), trajectory=traj,
                          smoothed=smoothed, budget=float(budget), seed=int(seed)))
    return out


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
