"""Induced-metric planning workbench: constrained motion planning under induced Riemannian metrics.

The public face, for use as a library (`import workbench as wb`):

    ws = wb.load_workspace()                                   # a scene with its robot, checkers and manifolds
    request = wb.PlanRequest("B", "T", "explicit", "kinetic", max_iterations=3000)
    outcome = wb.plan(request, ws)                             # G-RRT*, post-processing, independent verification
    record, scp = wb.smooth_and_retime(ws, "explicit", "kinetic", outcome.path)   # SCP smoothing + TOPP-RA
    trajectory = wb.retime(wb.dense_configurations(ws, "explicit", outcome.path), ws.robot.limits)
    session = wb.session_from_plan(outcome, ws.scene); wb.save_session(session, "sessions/b-to-t")

A start or goal is a compartment name, a configuration q (14,) on the grasp manifold, or a book pose (4x4, world).
Names load on first use, so `import workbench` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "Workspace": ("workbench.workspace", "Workspace"),
    "load_workspace": ("workbench.workspace", "load_workspace"),
    "load_scene": ("workbench.scene", "load_scene"),
    "PlanRequest": ("workbench.planning.pipeline", "PlanRequest"),
    "PlanOutcome": ("workbench.planning.pipeline", "PlanOutcome"),
    "plan": ("workbench.planning.pipeline", "plan"),
    "endpoint_configuration": ("workbench.planning.pipeline", "endpoint_configuration"),
    "smooth": ("workbench.motion", "smooth"),
    "smooth_and_retime": ("workbench.motion", "smoothed_result"),
    "dense_configurations": ("workbench.motion", "dense_configurations"),
    "retime": ("workbench.timing", "retime"),
    "Trajectory": ("workbench.timing", "Trajectory"),
    "Session": ("workbench.session", "Session"),
    "session_from_plan": ("workbench.session", "session_from_plan"),
    "save_session": ("workbench.session", "save_session"),
    "load_session": ("workbench.session", "load_session"),
    "export_session": ("workbench.hardware", "export_session"),
    "validate": ("workbench.hardware", "validate"),
    "WorkbenchError": ("workbench.errors", "WorkbenchError"),
}

__all__ = [*_EXPORTS, "__version__"]


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'workbench' has no attribute {name!r}")
    module, attribute = _EXPORTS[name]
    value = getattr(importlib.import_module(module), attribute)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
