"""Compiled array kernels (numba) for the planner's inner loop.

Pure functions over numpy arrays: nothing here imports from `workbench`. The modules above build the arrays (joint
placements, sphere sets, boxes) from the scene once and call these kernels for whole batches of states.
"""
