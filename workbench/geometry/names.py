"""The names of the representations, metrics and length measures: defined here once, checked here once."""

from __future__ import annotations

from workbench.errors import WorkbenchError

REPRESENTATIONS = ("explicit", "implicit")  # a constraint solved by projection | a chart by analytic IK
METRICS = ("flat", "euclidean", "kinetic")  # the planning metrics (flat: the identity in the chart's parameters)
MEASURES = ("euclidean", "kinetic")  # the ambient metrics under which a path's induced length is reported
_METRICS_OF = {"explicit": METRICS, "implicit": ("euclidean", "kinetic")}  # flat lives in the chart's parameters


def metrics_for(representation: str) -> tuple[str, ...]:
    """The metrics a planner may use in `representation`, in METRICS order."""
    check_representation(representation)
    return _METRICS_OF[representation]


def check_representation(representation: object) -> str:
    """`representation` if it is one of REPRESENTATIONS, else WorkbenchError naming the choices."""
    if representation not in REPRESENTATIONS:
        raise WorkbenchError(f"representation must be {' or '.join(REPRESENTATIONS)}, got {representation!r}")
    return str(representation)


def check_pair(representation: object, metric: object) -> None:
    """WorkbenchError unless `metric` is a planning metric of `representation`."""
    check_representation(representation)
    if metric not in METRICS:
        raise WorkbenchError(f"metric must be {', '.join(METRICS[:-1])} or {METRICS[-1]}, got {metric!r}")
    if metric not in metrics_for(str(representation)):
        raise WorkbenchError(f"the {metric} metric lives in the explicit chart's parameters: use --repr explicit")
