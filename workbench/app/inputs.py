"""What the panel accepts, as pure functions (no viser): every check returns the value or a refusal in words, and
never rewrites what the user typed. The panel shows a refusal next to its control and Plan refuses to start.

Budget and seed are text fields, not number fields: a browser's number field rewrites what it cannot parse
(Mantine turned `1e9` into 19 and `1,5` into 15), so the text arrives as typed and is judged here.
"""

from __future__ import annotations

import math
import re

from workbench.geometry.names import METRICS, REPRESENTATIONS, metrics_for

BUDGET_MIN, BUDGET_MAX = 0.1, 3600.0  # s
SEED_MAX = 2**31 - 1

_DECIMAL = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")
_INTEGER = re.compile(r"[+-]?\d+")


class RefusalError(ValueError):
    """A value the panel does not accept; str() is the refusal shown to the user."""


def _text(value: object, what: str) -> str:
    """The text of a field (numbers set from Python are taken as their decimal text)."""
    if isinstance(value, bool):
        raise RefusalError(f"{what}: expected a number, got {value!r}")
    if isinstance(value, (int, float)):
        return repr(value)
    if not isinstance(value, str):
        raise RefusalError(f"{what}: expected a number, got {type(value).__name__}")
    return value.strip()


def _shown(text: str) -> str:
    return repr(text[:24] + ("…" if len(text) > 24 else ""))


def parse_budget(value: object) -> float:
    """The planning budget in seconds, or RefusalError: a plain decimal number (a point for decimals) in [0.1, 3600]."""
    text = _text(value, "budget")
    if not text:
        raise RefusalError(f"budget: enter a number of seconds between {BUDGET_MIN:g} and {BUDGET_MAX:g}")
    if "," in text and _DECIMAL.fullmatch(text.replace(",", ".", 1)):
        raise RefusalError(f"budget {_shown(text)} is not a number here: use a point for decimals "
                      f"({text.replace(',', '.', 1)})")
    if not _DECIMAL.fullmatch(text):
        raise RefusalError(f"budget {_shown(text)} is not a number: enter seconds, e.g. 5 or 2.5")
    budget = float(text)
    if not math.isfinite(budget) or budget > BUDGET_MAX:
        raise RefusalError(f"budget {_shown(text)} s is above the maximum of {BUDGET_MAX:g} s (one hour)")
    if budget < BUDGET_MIN:
        raise RefusalError(f"budget {_shown(text)} s is below the minimum of {BUDGET_MIN:g} s")
    return budget


def parse_seed(value: object) -> int:
    """The random seed, or RefusalError: a whole number in [0, 2^31 - 1]."""
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    text = _text(value, "seed")
    if not _INTEGER.fullmatch(text):
        raise RefusalError(f"seed {_shown(text)} is not a whole number: enter e.g. 0 or 42")
    seed = int(text)
    if not 0 <= seed <= SEED_MAX:
        raise RefusalError(f"seed {_shown(text)} is outside [0, 2^31 - 1]")
    return seed


def problem_refusals(start: object, goal: object, representation: object, metric: object,
                     compartments: tuple[str, ...], start_extra: tuple[str, ...] = (),
                     goal_extra: tuple[str, ...] = ()) -> dict[str, str]:
    """Refusals of the problem's choices, keyed by the control they belong next to ('goal', 'metric', ...);
    `compartments` are the scene's, `start_extra` / `goal_extra` further choices of Start / Goal (a dragged pose,
    the configuration from playback), which are never the same endpoint as each other."""
    out: dict[str, str] = {}
    for key, value, choices in (("start", start, compartments + tuple(start_extra)),
                                ("goal", goal, compartments + tuple(goal_extra)),
                                ("representation", representation, REPRESENTATIONS), ("metric", metric, METRICS)):
        if value not in choices:
            out[key] = f"{key} {str(value)[:20]!r} is not one of {', '.join(choices)}"
    if "start" not in out and "goal" not in out and start == goal:
        out["goal"] = ("start and goal are the same compartment: pick two different ones" if start in compartments
                       else f"start and goal cannot both be {start!r}: one gizmo drags one of them")
    if "metric" not in out and "representation" not in out and metric not in metrics_for(str(representation)):
        out["metric"] = ("the flat metric needs the explicit representation (it is the identity in the chart's "
                         "parameters u): pick Euclidean or kinetic, or the explicit representation")
    return out


def field_refusals(fields: dict[str, object], compartments: tuple[str, ...], start_extra: tuple[str, ...] = (),
                   goal_extra: tuple[str, ...] = ()) -> dict[str, str]:
    """Every refusal of the panel's fields (start, goal, representation, metric, budget, seed), keyed by field;
    `compartments` are the scene's, the extras as in `problem_refusals`."""
    out = problem_refusals(fields.get("start"), fields.get("goal"), fields.get("representation"),
                           fields.get("metric"), compartments, start_extra, goal_extra)
    for key, parse in (("budget", parse_budget), ("seed", parse_seed)):
        try:
            parse(fields.get(key))
        except RefusalError as exc:
            out[key] = str(exc)
    return out
