"""The anytime display's bookkeeping, as plain data (no viser): which of the planner's progress messages carry a path
to draw, and the cost-against-time curve.

G-RRT* (`planning/grrt.py`) reports every `progress_interval` with `best_cost`, `iterations`, `elapsed`, `nodes`,
`run`, and, whenever its best solution improved since its last report, `best_q` (the configurations of that
solution). The pipeline then reports the `postprocess` stage with `raw_q`, the raw path post-processing starts
from. The job keeps a message's extra keys until a later message replaces them, so a path is new when its list
object is not the one seen before.

Which cost belongs to `best_q`: `solve_with_restarts` forwards a run's `best_q` only when that run's cost is below
every earlier run's, so a message's `best_cost` is the cost of its `best_q`, and a path is drawn when that cost is
below the cost of the path on screen. (A `best_q_cost` key, if a planner sends one, takes precedence.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

MAX_POINTS = 600  # curve points kept (older points are thinned, the first and the latest kept)


@dataclass
class LivePath:
    """A path to draw now: configurations (N, 14), its cost, 'anytime' (planning) or 'raw' (post-processing)."""

    q: np.ndarray
    cost: float
    kind: str
    run: int | None = None


@dataclass
class AnytimeTracker:
    """Feed it each progress snapshot of one job; it says when a path should be (re)drawn and keeps the curve."""

    times: list[float] = field(default_factory=list)
    costs: list[float] = field(default_factory=list)
    shown_cost: float = math.inf
    first_solution: float = math.nan
    paths_drawn: int = 0
    _seen_best: object = None
    _seen_raw: object = None
    _last_elapsed: float = -1.0

    def reset(self) -> None:
        self.__init__()

    def feed(self, stage: str, best_cost: float, elapsed: float, extra: dict) -> LivePath | None:
        """Take one progress snapshot; return the path to draw, if this snapshot brings a better one."""
        if stage == "planning" and math.isfinite(best_cost) and elapsed > self._last_elapsed:
            self._last_elapsed = float(elapsed)
            if math.isnan(self.first_solution):
                self.first_solution = float(elapsed)
            self.times.append(float(elapsed))
            self.costs.append(float(best_cost))
            if len(self.times) > MAX_POINTS:
                keep = np.unique(np.r_[np.linspace(0, len(self.times) - 2, MAX_POINTS // 2).round().astype(int),
                                       len(self.times) - 1])
                self.times = [self.times[i] for i in keep]
                self.costs = [self.costs[i] for i in keep]
        raw = extra.get("raw_q")
        if raw is not None and raw is not self._seen_raw:
            self._seen_raw = raw
            return self._take(raw, best_cost, "raw", extra.get("run"))
        best = extra.get("best_q")
        if best is not None and best is not self._seen_best and stage == "planning":
            self._seen_best = best
            cost = extra.get("best_q_cost", best_cost)
            if isinstance(cost, (int, float)) and cost < self.shown_cost - 1e-12:
                return self._take(best, float(cost), "anytime", extra.get("run"))
        return None

    def _take(self, q, cost: float, kind: str, run) -> LivePath | None:
        Q = np.asarray(q, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != 14 or len(Q) < 2 or not np.all(np.isfinite(Q)):
            return None
        self.shown_cost = float(cost) if math.isfinite(cost) else self.shown_cost
        self.paths_drawn += 1
        return LivePath(Q, float(cost), kind, run if isinstance(run, int) else None)

    def curve(self) -> tuple[np.ndarray, np.ndarray]:
        """(elapsed s, best cost) of the points so far; a single point is repeated so the chart has a line."""
        t, c = np.asarray(self.times, dtype=float), np.asarray(self.costs, dtype=float)
        if len(t) == 0:
            return np.array([0.0, 0.0]), np.array([np.nan, np.nan])
        return t, c


def sparkline(costs: list[float], width: int = 24) -> str:
    """The cost curve as text (lower blocks = lower cost), for the status line."""
    if not costs:
        return ""
    bars = "▁▂▃▄▅▆▇█"
    c = np.asarray(costs[-width:], dtype=float)
    lo, hi = float(c.min()), float(c.max())
    if hi - lo < 1e-12:
        return bars[0] * len(c)
    return "".join(bars[int(round((x - lo) / (hi - lo) * (len(bars) - 1)))] for x in c)  # noqa: RUF046 - numpy floats
