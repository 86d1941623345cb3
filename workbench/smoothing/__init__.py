"""Trajectory smoothing of planner paths: the SCP (sequential convex programming) B-spline smoother."""

from workbench.smoothing.scp import SCPResult, SCPSettings, lifted_energy, smooth_explicit, smooth_implicit

__all__ = ["SCPResult", "SCPSettings", "lifted_energy", "smooth_explicit", "smooth_implicit"]
