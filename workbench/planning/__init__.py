"""Sampling-based planning on the constraint manifold under induced metrics."""

DEFAULT_RESTARTS = 8
"""Independent G-RRT* runs per plan by default (`solve_with_restarts`). More runs see more homotopy classes, each
run improves for less time. On the 20 x 10 s paper protocol (docs/results/bench-paper-20x10s-d3738e0 against the
same seeds with 3 runs, bench-paper-20x10s-96bb521) 8 runs took the explicit kinetic-energy planner's long-class
trials on B->M, M->B and T->B from 24 to 4 of 60 and the own-metric ordering per Table II block from 3, 3, 3 and 4
(of 4) to 4, 4, 6 and 6 of 6, at a cost: post-processing 21-27 % longer (more candidates), B->T's explicit
kinetic-energy median 2.74 -> 2.81 and the implicit kinetic-energy planner's B->T class at 4.1 lost. A run's first
solution is unchanged (run 0 is the plain planner's run)."""
