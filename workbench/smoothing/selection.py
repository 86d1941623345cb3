"""The SCP smoother's select step: which iterate to return, checked densely and independently.

Candidates are the iterates of `SCPLoop.solve`, cheapest first. One is returned when it passes the dense check (its
spline's states at >= 1,000 parameters valid under true contact), its returned samples can be produced and, with
`verify`, they pass `workbench.planning.verify.verify_path`. The seed's spline is always a candidate; earlier
iterates are dense-checked only when the final one failed (at most `max_backtrack` of them); with
`require_improvement` nothing costlier than the seed's spline is returned. When no candidate passes, the seed itself
is returned (a `Choice` without an evaluation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.planning.verify import verify_path
from workbench.smoothing.bspline import basis_matrix
from workbench.smoothing.evaluation import Evaluation
from workbench.smoothing.loop import SCPLoop, Solved

_FINAL_STATUS = {"converged": "converged", "stalled": "stalled", "budget": "iteration_limit"}


@dataclass(frozen=True)
class Choice:
    """The returned iterate (None: return the seed itself), its returned states (n_output, d) (None with the seed),
    the result's status and a sentence saying what was returned and why."""

    evaluation: Evaluation | None
    path: np.ndarray | None
    status: str
    message: str


def _final_status(solved: Solved, ev: Evaluation, tolerance: float, max_qps: int) -> tuple[str, str]:
    status = _FINAL_STATUS[solved.reason]
    if ev.max_violation > tolerance:
        status = "margin_violated"
    msg = {"converged": "converged: the predicted (or recent) merit decrease fell below its tolerance",
           "stalled": "stalled: the trust region collapsed",
           "iteration_limit": f"stopped at the QP budget ({max_qps})",
           "margin_violated": f"valid, but the linearized margins are violated by up to "
                              f"{ev.max_violation:.2e} at the sample points"}[status]
    return status, msg


def select(loop: SCPLoop, solved: Solved, seed_energy: float) -> Choice:
    """The cheapest valid iterate of `solved` (unscaled seed-spline energy `seed_energy`), or the seed's Choice."""
    s, problem, st = loop.s, loop.problem, solved.counters
    dense_result = solved.dense_result
    pool = sorted({id(e): e for e in solved.history}.values(), key=lambda e: e.energy)
    budget = s.max_backtrack
    B_out = basis_matrix(np.linspace(0.0, 1.0, s.n_output), s.n_ctrl)
    costly = ""
    for cand in pool:
        key = id(cand)
        is_final, is_seed = cand is solved.final, cand is solved.seed
        if s.require_improvement and cand.energy > seed_energy and not is_seed:
            costly = (f"; the valid spline(s) found cost more than the seed's spline (objective "
                      f"{cand.energy / seed_energy:.4f} > 1) and require_improvement is set")
            break
        if key not in dense_result:
            if not (is_seed or (not solved.final_ok and budget > 0)):
                continue
            if not is_seed:
                budget -= 1
            dense_result[key] = len(loop.dense_violations(cand.P)) == 0
        if not dense_result[key]:
            continue
        path = problem.output(np.asarray(B_out @ cand.P))
        if path is None:
            continue
        if s.verify and not verify_path(problem.manifold, problem.ws.collision, path).valid:
            continue
        if is_seed:
            status, msg = "seed_spline", "no cheaper valid iterate was found; returned the seed's spline"
        elif is_final and solved.final_ok:
            status, msg = _final_status(solved, cand, s.feasibility_tolerance, s.max_qps)
        else:
            status = "fallback_iterate"
            msg = "the last iterate failed the dense check; returned the cheapest earlier valid iterate"
        msg += f" ({st.qps} QPs, {st.accepted} accepted steps, {solved.rounds} dense rounds)"
        return Choice(cand, path, status, msg)
    return Choice(None, None, "seed", f"no spline iterate passed the dense check and verification{costly}; returned "
                                      f"the seed unchanged ({st.qps} QPs, {solved.rounds} dense rounds)")
