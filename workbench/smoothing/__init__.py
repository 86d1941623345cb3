"""Trajectory smoothing of planner paths: the SCP (sequential convex programming) B-spline smoother."""

from workbench.smoothing.problems import lifted_energy
from workbench.smoothing.scp import smooth_explicit, smooth_implicit
from workbench.smoothing.settings import SCPResult, SCPSettings

__all__ = ["SCPResult", "SCPSettings", "lifted_energy", "smooth_explicit", "smooth_implicit"]
