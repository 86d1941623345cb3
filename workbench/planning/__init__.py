"""Sampling-based planning on the constraint manifold under induced metrics."""

DEFAULT_RESTARTS = 8
"""Independent runs per plan by default. Measured on the paper protocol's seeds (10 s budget, trials 0-9, explicit
representation): with 8 runs instead of 3 the kinetic-energy planner's runs that ended in the long homotopy class
fell from 5 to 0 of 10 on B->M, 5 to 0 on M->B and 5 to 1 on T->B, the Euclidean planner's from 2 to 0 on M->B and
T->B; a run's first solution is unchanged (run 0 is the plain planner's run)."""
