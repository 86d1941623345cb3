"""The SCP iteration: trust-region steps at a fixed penalty, penalty increases, and dense-check rounds.

`SCPLoop.inner` takes trust-region QP steps (trajopt's BasicTrustRegionSQP schedule, with a second-order correction
before a rejection) until the predicted or recent merit decrease is negligible, the trust region collapses or the QP
budget is spent. `solve` wraps it in the penalty loop (mu grows while the violation exceeds the tolerance) and the
dense-check rounds (violated dense parameters become sample rows); it returns every iterate for the selection step
(`workbench.smoothing.selection`). The merit is the scaled lifted energy plus mu times the violations beyond
`feasibility_tolerance`. Sample parameters s in [0, 1]; steps and trust regions in the control points' units (rad).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from workbench.smoothing.bspline import basis_matrix, basis_rows
from workbench.smoothing.evaluation import Evaluation
from workbench.smoothing.problems import Problem
from workbench.smoothing.qp import TrustRegionQP, trust_box
from workbench.smoothing.settings import SCPSettings


@dataclass
class Counters:
    """What a run has spent and accepted: QPs, Clarabel solves, accepted steps, the merit after each accepted step,
    and one trace record per QP."""

    qps: int = 0
    solves: int = 0
    accepted: int = 0
    merits: list[float] = field(default_factory=list)
    trace: list[dict] = field(default_factory=list)


@dataclass
class Solved:
    """What the solve step leaves for the select step.

    seed: the seed spline's evaluation; final: the last iterate; history: every iterate kept (seed first); reason:
    why the last inner loop stopped ('converged' | 'stalled' | 'budget'); final_ok: the final iterate passed the
    dense check; dense_result: id(evaluation) -> passed the dense check, for the iterates checked so far; rounds:
    dense checks that found violations and re-solved."""

    seed: Evaluation
    final: Evaluation
    history: list[Evaluation]
    reason: str
    final_ok: bool
    dense_result: dict[int, bool]
    rounds: int
    counters: Counters


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end] index pairs of the runs of True in a bool array."""
    out = []
    k = 0
    n = len(mask)
    while k < n:
        if mask[k]:
            e = k
            while e + 1 < n and mask[e + 1]:
                e += 1
            out.append((k, e))
            k = e + 1
        else:
            k += 1
    return out


class SCPLoop:
    """Trust-region SCP on one problem's splines of `settings.n_ctrl` control points."""

    def __init__(self, problem: Problem, settings: SCPSettings) -> None:
        self.problem = problem
        self.s = settings
        self.n = settings.n_ctrl
        self.dim = problem.dim

    def evaluate(self, P: np.ndarray, params: np.ndarray) -> Evaluation | None:
        """The linearization at control points P (n, d) with sample rows at the parameters `params` (M,)."""
        idx, w = basis_rows(params, self.n)
        return self.problem.evaluate(P, idx, w)

    def merit(self, ev: Evaluation, lam: float, mu: float) -> float:
        return lam * ev.energy + mu * ev.violation(self.s.feasibility_tolerance)

    def inner(self, ev: Evaluation, params: np.ndarray, deferred: np.ndarray, lam: float, mu: float,
              delta: float, st: Counters, history: list[Evaluation]
              ) -> tuple[Evaluation, np.ndarray, np.ndarray, float, str]:
        """Trust-region iterations at fixed mu until convergence, stall or QP budget. Returns
        (ev, params, deferred, delta, reason) with reason 'converged' | 'stalled' | 'budget'; accepted iterates
        are appended to `history`. `deferred` (k,) are sample parameters that could not be linearized yet: they
        join `params` as soon as an accepted iterate can linearize them."""
        s = self.s
        qp, qp_of = None, None
        cap = s.trust_region_max
        recent = [self.merit(ev, lam, mu)]  # merits after each accepted step at this mu
        while True:
            if st.qps >= s.max_qps:
                return ev, params, deferred, delta, "budget"
            if len(recent) > s.stall_window and \
                    recent[-1 - s.stall_window] - recent[-1] < s.stall_improvement * recent[-1]:
                return ev, params, deferred, delta, "converged"
            if qp_of is not ev:
                qp, qp_of = TrustRegionQP(ev, self.n, self.dim), ev
            merit0 = self.merit(ev, lam, mu)
            trial = self._trial(qp, ev, params, lam, mu, delta, merit0, st)
            if trial is None:
                return ev, params, deferred, delta, "converged"
            cand, ratio, size = trial
            if ratio > s.accept_ratio:
                ev = cand
                st.accepted += 1
                # the next box follows the step actually taken, so that it stays tight (and prunes rows) near the end
                grow = s.expand if ratio > s.expand_ratio else 1.0
                delta = min(max(grow * size, s.trust_region_min_step), cap)
                cap = min(cap * s.cap_relax, s.trust_region_max)
                ev, params, deferred = self._admit_deferred(ev, params, deferred)
                history.append(ev)
                st.merits.append(self.merit(ev, lam, mu))
                recent.append(st.merits[-1])
                continue
            if size is not None:  # remember the rejected size: the box grows back towards it only gradually
                cap = max(s.cap_fraction * size, s.trust_region_min)
            delta *= s.shrink
            if delta < s.trust_region_min:
                return ev, params, deferred, delta, "stalled"

    def _trial(self, qp: TrustRegionQP, ev: Evaluation, params: np.ndarray, lam: float, mu: float, delta: float,
               merit0: float, st: Counters) -> tuple[Evaluation | None, float, float | None] | None:
        """One trust-region QP at `ev` (plus a correction QP when its candidate is rejected), recorded in st.trace.
        Returns (candidate or None, actual / predicted merit decrease, step size |delta|_inf or None when the QP
        failed), or None when the predicted decrease is below `min_relative_improvement` (converged)."""
        s = self.s
        lo, hi = trust_box(ev.P, self.problem.lower, self.problem.upper, delta)
        t0 = time.perf_counter()
        step = qp.solve(lam, mu, lo, hi, s.proximal)
        record = {"qp": st.qps + 1, "mu": mu, "trust_region": delta, "merit": merit0, "rows": qp.last_rows,
                  "solves": qp.solves, "qp_time": time.perf_counter() - t0}
        st.qps += 1
        st.solves += qp.solves
        st.trace.append(record)
        if step is None:
            record.update(accepted=False, failure="the QP was not solved")
            return None, -np.inf, None
        predicted = merit0 - qp.model(step, lam, mu, s.feasibility_tolerance)
        size = float(np.abs(step).max())
        record.update(predicted=predicted, step=size)
        if predicted < s.min_relative_improvement * max(merit0, 1e-12):
            record.update(accepted=False, failure="converged")
            return None
        P_new = ev.P.copy()
        P_new[1:-1] += step.reshape(self.n - 2, self.dim)
        t0 = time.perf_counter()
        cand = self.evaluate(P_new, params)
        record["eval_time"] = time.perf_counter() - t0
        ratio = -np.inf if cand is None else (merit0 - self.merit(cand, lam, mu)) / predicted
        record.update(ratio=ratio, accepted=bool(ratio > s.accept_ratio),
                      failure="" if cand is not None else self.problem.last_failure)
        if cand is not None:
            record.update(energy=lam * cand.energy, max_violation=cand.max_violation)
        if not ratio > s.accept_ratio and cand is not None and s.correction > 0.0 and st.qps < s.max_qps:
            # second-order correction: one QP at the rejected candidate (whose energy did drop) with a small box
            # usually restores the rows that the linearization missed; keep the pair if together they pass
            # the ratio test against the original prediction
            corr = self._correct(cand, params, lam, mu, s.correction * delta, st)
            if corr is not None:
                ratio_c = (merit0 - self.merit(corr, lam, mu)) / predicted
                record.update(correction_ratio=ratio_c)
                if ratio_c > s.accept_ratio:
                    cand, ratio = corr, ratio_c
                    size = float(np.abs(corr.P - ev.P).max())
                    record.update(accepted=True, failure="", energy=lam * corr.energy,
                                  max_violation=corr.max_violation)
        return cand, ratio, size

    def _correct(self, cand: Evaluation, params: np.ndarray, lam: float, mu: float, box: float,
                 st: Counters) -> Evaluation | None:
        """One trust-region QP at `cand` with half-width `box`; the evaluation it leads to, or None."""
        qp = TrustRegionQP(cand, self.n, self.dim)
        lo, hi = trust_box(cand.P, self.problem.lower, self.problem.upper, box)
        step = qp.solve(lam, mu, lo, hi, self.s.proximal)
        st.qps += 1
        st.solves += qp.solves
        if step is None:
            return None
        P = cand.P.copy()
        P[1:-1] += step.reshape(self.n - 2, self.dim)
        return self.evaluate(P, params)

    def _admit_deferred(self, ev: Evaluation, params: np.ndarray, deferred: np.ndarray
                        ) -> tuple[Evaluation, np.ndarray, np.ndarray]:
        """Move the deferred sample parameters that the accepted iterate `ev` can linearize into `params`
        (re-evaluating `ev` with their rows); (ev, params, deferred) unchanged when none can or the re-evaluation
        fails."""
        if len(deferred):
            ok = self.problem.sample_ok(np.asarray(basis_matrix(deferred, self.n) @ ev.P))
            if ok.any():
                trial = np.sort(np.concatenate([params, deferred[ok]]))
                ev_more = self.evaluate(ev.P, trial)
                if ev_more is not None:
                    return ev_more, trial, deferred[~ok]
        return ev, params, deferred

    def dense_violations(self, P: np.ndarray) -> np.ndarray:
        """Parameters (k,) of the dense samples of the spline with control points P (n, d) that fail, reduced to
        each failing run's ends and middle and capped at `max_new_samples`."""
        params = np.union1d(np.linspace(0.0, 1.0, self.s.n_dense), np.linspace(0.0, 1.0, self.s.n_output))
        X = np.asarray(basis_matrix(params, self.n) @ P)
        bad = self.problem.dense_invalid(X)
        picks = []
        for a, b in _runs(bad):
            picks.extend({a, (a + b) // 2, b})
        picks = sorted(picks)
        if len(picks) > self.s.max_new_samples:
            picks = [picks[k] for k in np.linspace(0, len(picks) - 1, self.s.max_new_samples).astype(int)]
        return params[picks]

    def _resample(self, ev: Evaluation, params: np.ndarray, bad: np.ndarray, history: list[Evaluation]
                  ) -> tuple[Evaluation, np.ndarray] | None:
        """The iterate to resume from with the failed dense parameters `bad` (k,) added to the sample rows, and the
        new parameters; None when no iterate can linearize any of them."""
        trial = np.union1d(params, bad)
        new_ev = self.evaluate(ev.P, trial)
        if new_ev is None:  # a new parameter is outside the chart here: resume from the newest iterate where it is not
            for old in reversed(history[:-1]):
                new_ev = self.evaluate(old.P, trial)
                if new_ev is not None:
                    break
        if new_ev is None:  # only the rows that can be linearized at the current iterate
            Xb = np.asarray(basis_matrix(bad, self.n) @ ev.P)
            trial = np.union1d(params, bad[self.problem.sample_ok(Xb)])
            new_ev = self.evaluate(ev.P, trial)
            if new_ev is None:
                return None
        return new_ev, trial

    def solve(self, seed: Evaluation, params: np.ndarray, deferred: np.ndarray, lam: float) -> Solved:
        """The penalty loop inside the dense-check rounds, from the seed spline's evaluation `seed` with sample rows
        at `params` (M,) (`deferred` (k,) waiting) and the objective scale lam = 1 / E(P^0)."""
        s = self.s
        st = Counters()
        ev = seed
        history: list[Evaluation] = [ev]
        mu, delta = s.penalty, s.trust_region
        increases, rounds = 0, 0
        reason = "converged"
        final_ok = False
        dense_result: dict[int, bool] = {}
        for rnd in range(s.dense_rounds + 1):
            while True:
                ev, params, deferred, delta, reason = self.inner(ev, params, deferred, lam, mu, delta, st, history)
                if (reason == "budget" or ev.max_violation <= s.feasibility_tolerance
                        or increases >= s.max_penalty_increases):
                    break
                mu *= s.penalty_factor
                increases += 1
                delta = max(delta, s.trust_region)
            bad = self.dense_violations(ev.P)
            dense_result[id(ev)] = len(bad) == 0
            if len(bad) == 0:
                final_ok = True
                break
            if rnd == s.dense_rounds or reason == "budget":
                break
            rounds += 1
            resumed = self._resample(ev, params, bad, history)
            if resumed is None:
                break
            ev, params = resumed
            history.append(ev)
            delta = max(delta, s.trust_region)
        return Solved(seed, ev, history, reason, final_ok, dense_result, rounds, st)
