"""The smoothing step behind one function, so the smoother (`workbench.smoothing`) is wired in one place.

`available()` tells the panel whether the smoother exists; `smooth_path` runs it on a path in planning coordinates
(u (N, 8) for explicit, q (N, 14) for implicit) and returns the smoothed path in the same coordinates. Runs in the
planning worker process, never in the server.
"""

from __future__ import annotations

import importlib
import importlib.util

import numpy as np

UNAVAILABLE = "smoother not available"
_SMOOTHER = "workbench.smoothing"


def available() -> bool:
    """Whether `workbench.smoothing` can be imported (checked without importing it)."""
    try:
        return importlib.util.find_spec(_SMOOTHER) is not None
    except (ImportError, ValueError):
        return False


def smooth_path(ws, representation: str, objective: str, path: np.ndarray) -> np.ndarray:
    """Smooth `path` under `objective` (the metric name) with the SCP smoother; ImportError if it is absent."""
    smoother = importlib.import_module(_SMOOTHER)
    fn = smoother.smooth_explicit if representation == "explicit" else smoother.smooth_implicit
    out = np.asarray(fn(ws, np.asarray(path, dtype=float), objective).path, dtype=float)
    if out.ndim != 2 or out.shape[1] != path.shape[1] or len(out) < 2 or not np.all(np.isfinite(out)):
        raise ValueError(f"the smoother returned an array of shape {out.shape}, expected (N, {path.shape[1]})")
    return out
