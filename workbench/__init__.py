"""Induced-metric planning workbench: constrained motion planning under induced Riemannian metrics.

The public face, for use as a library (`import workbench as wb`):

    ws = wb.load_workspace()                                 # a scene with its robot, checkers and manifolds
    request = wb.PlanRequest("B", "T", "explicit", "kinetic", max_iterations=3000)
    motion = wb.run(request, ws, smooth=True)                # plan, post-process, verify, smooth, retime: a Motion
    motion = wb.plan(request, ws)                            # ... or stage by stage: G-RRT* + post-processing,
    motion = wb.retime_motion(ws, wb.smooth_motion(ws, motion))  # SCP smoothing, TOPP-RA retiming
    session = wb.session_from_motions([motion], ws.scene, "b_to_t"); wb.save_session(session, "sessions/b_to_t")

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
    "PlanRequest": ("workbench.planning.request", "PlanRequest"),
    "endpoint_configuration": ("workbench.planning.request", "endpoint_configuration"),
    "Motion": ("workbench.motion", "Motion"),
    "run": ("workbench.motion", "run"),
    "plan": ("workbench.motion", "plan"),
    "smooth_motion": ("workbench.motion", "smooth_motion"),
    "retime_motion": ("workbench.motion", "retime_motion"),
    "dense_configurations": ("workbench.geometry.paths", "dense_configurations"),
    "induced_lengths": ("workbench.geometry.paths", "induced_lengths"),
    "retime": ("workbench.timing", "retime"),
    "Trajectory": ("workbench.timing", "Trajectory"),
    "Session": ("workbench.session", "Session"),
    "session_from_motions": ("workbench.session", "session_from_motions"),
    "motions_from_session": ("workbench.session", "motions_from_session"),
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
