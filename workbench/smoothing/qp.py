"""The convex subproblem of one SCP step: the trust-region QP at an iterate, assembled as CSC and solved by Clarabel.

Variables: the step delta ((n-2) d,) of the free control points (the endpoints are fixed), row-major (control point,
coordinate), in the control points' units (rad), plus one l1 slack per elastic row. Objective: the Gauss-Newton model
lam (|r + J delta|^2 + extra . delta) of the scaled lifted energy plus proximal |delta|^2 and mu times the slacks.
Constraints: the linearized rows c0 + G delta >= 0 (hard where they hold at delta = 0, elastic otherwise) and the box
lo <= delta <= hi (trust region intersected with the control points' bounds).
"""

from __future__ import annotations

import clarabel
import numpy as np
import scipy.sparse as sp

from workbench.smoothing.evaluation import Evaluation


def trust_box(P: np.ndarray, lower: np.ndarray, upper: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray]:
    """Bounds lo, hi ((n-2) d,) of the step of the free control points P[1:-1] (n, d): the box |delta|_inf <= delta
    intersected with lower <= P + delta <= upper (d,), never excluding delta = 0."""
    Pf = P[1:-1]
    lo = np.minimum(np.maximum(-delta, lower - Pf).ravel(), 0.0)
    hi = np.maximum(np.minimum(delta, upper - Pf).ravel(), 0.0)
    return lo, hi


class TrustRegionQP:
    """The trust-region QP at one evaluation, assembled from vectorized index arrays (Clarabel CSC form)."""

    def __init__(self, ev: Evaluation, n: int, dim: int) -> None:
        self.n, self.dim = n, dim
        self.nv = (n - 2) * dim
        m = ev.residual.shape[1]
        seg = np.arange(n - 1)
        rows, cols, data = [], [], []
        for ctrl, jac in ((seg, ev.jac_prev), (seg + 1, ev.jac_next)):
            keep = (ctrl >= 1) & (ctrl <= n - 2)
            s, c = seg[keep], ctrl[keep]
            rr = s[:, None, None] * m + np.arange(m)[None, :, None]
            cc = (c - 1)[:, None, None] * dim + np.arange(dim)[None, None, :]
            shape = (len(s), m, dim)
            rows.append(np.broadcast_to(rr, shape).ravel())
            cols.append(np.broadcast_to(cc, shape).ravel())
            data.append(np.asarray(jac)[keep].ravel())
        self.J = sp.csr_matrix((np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))),
                               shape=((n - 1) * m, self.nv))
        self.r = ev.residual.ravel()
        R = len(ev.row_value)
        self.R = R
        if R:
            keep = (ev.row_idx >= 1) & (ev.row_idx <= n - 2) & (ev.row_w != 0.0)
            rr, kk = np.nonzero(keep)
            coef = ev.row_w[rr, kk][:, None] * ev.row_grad[rr]  # (nnz4, dim)
            r3 = np.repeat(rr, dim)
            c3 = ((ev.row_idx[rr, kk] - 1)[:, None] * dim + np.arange(dim)[None, :]).ravel()
            self.G = sp.csr_matrix((coef.ravel(), (r3, c3)), shape=(R, self.nv))
        else:
            self.G = sp.csr_matrix((0, self.nv))
        self.c0 = ev.row_value
        self.g1 = np.abs(ev.row_grad).sum(axis=1)
        self.last_rows = 0
        self.solves = 0
        upper = sp.triu((self.J.T @ self.J).tocoo())  # upper triangle with every diagonal entry stored
        ar = np.arange(self.nv)
        rows, cols = np.concatenate([upper.row, ar]), np.concatenate([upper.col, ar])
        vals = np.concatenate([upper.data, np.zeros(self.nv)])
        diag = np.concatenate([np.zeros(upper.nnz), np.ones(self.nv)])
        order = np.lexsort((rows, cols))  # column-major, rows ascending: the CSC data order
        rows, cols, vals, diag = rows[order], cols[order], vals[order], diag[order]
        keep = np.ones(len(rows), dtype=bool)
        keep[1:] = (rows[1:] != rows[:-1]) | (cols[1:] != cols[:-1])
        group = np.cumsum(keep) - 1  # merge each duplicate (the diagonal) into one entry
        vals, diag = np.bincount(group, vals), np.bincount(group, diag)
        indptr = np.concatenate([[0], np.cumsum(np.bincount(cols[keep], minlength=self.nv))])
        self.JtJ_upper = sp.csc_matrix((vals, rows[keep], indptr), shape=(self.nv, self.nv))
        self.JtJ_diag = diag  # 1.0 where JtJ_upper.data is a diagonal entry
        self.Jtr = self.J.T @ self.r
        self.extra = ev.grad_extra[1:-1].ravel()

    def model(self, delta: np.ndarray, lam: float, mu: float, tolerance: float) -> float:
        """Model merit lam (|r + J delta|^2 + extra . delta) + mu sum max(0, -(c0 + G delta) - tolerance) at a
        step delta (nv,)."""
        res = self.r + self.J @ delta
        viol = np.maximum(0.0, -(self.c0 + self.G @ delta) - tolerance).sum() if self.R else 0.0
        return float(lam * (res @ res + self.extra @ delta) + mu * viol)

    def solve(self, lam: float, mu: float, lo: np.ndarray, hi: np.ndarray, proximal: float,
              screen: float = 0.25, max_rounds: int = 5) -> np.ndarray | None:
        """argmin of the QP over delta (nv,) with lo <= delta <= hi, or None when Clarabel does not solve it.

        Rows that cannot reach zero inside the box (c0 - |g|_1 max|delta| > 0, exact for the linear model) never
        matter. Of the others, the QP starts with those that could reach zero within `screen` times the box and
        adds every row the solution violates (cutting planes) until none is (at most `max_rounds` solves; the
        result is then exact for the full row set). Rows that hold at delta = 0 are hard constraints, so
        delta = 0 stays feasible; rows violated at delta = 0 are elastic, their slacks carrying the l1 penalty mu
        (trajopt's penalty model restricted to the rows that need it, which keeps the QP small)."""
        reach = max(float(np.max(np.abs(lo), initial=0.0)), float(np.max(np.abs(hi), initial=0.0)))
        if self.R:
            candidates = np.flatnonzero(self.c0 - self.g1 * reach <= 0.0)
            rows = candidates[self.c0[candidates] - self.g1[candidates] * (screen * reach) <= 0.0]
        else:
            candidates = rows = np.zeros(0, dtype=np.int64)
        self.solves = 0
        for _ in range(max_rounds):
            delta = self._solve_rows(rows, lam, mu, lo, hi, proximal)
            self.solves += 1
            if delta is None or len(candidates) == len(rows):
                break
            rest = np.setdiff1d(candidates, rows, assume_unique=True)
            value = self.c0[rest] + self.G[rest] @ delta
            missed = rest[value < 0.0]
            if len(missed) == 0:
                break
            rows = np.union1d(rows, missed)
        self.last_rows = len(rows)
        return delta

    def _solve_rows(self, active: np.ndarray, lam: float, mu: float, lo: np.ndarray, hi: np.ndarray,
                    proximal: float) -> np.ndarray | None:
        nv = self.nv
        R = len(active)
        elastic = active[self.c0[active] < 0.0]
        E = len(elastic)
        n = nv + E
        # P: upper triangle of 2 lam J^T J + 2 proximal I on delta, zero on the slacks (CSC, extra empty columns)
        P = sp.csc_matrix((2.0 * lam * self.JtJ_upper.data + (2.0 * proximal) * self.JtJ_diag,
                           self.JtJ_upper.indices, np.concatenate([self.JtJ_upper.indptr,
                                                                   np.full(E, self.JtJ_upper.nnz)])), shape=(n, n))
        q = np.concatenate([lam * (2.0 * self.Jtr + self.extra), np.full(E, mu)])
        # A x <= b (nonnegative cone on b - A x): rows -G delta - S t <= c0, -t <= 0, delta <= hi, -delta <= -lo
        G = self.G[active].tocoo()
        pos = np.searchsorted(active, elastic)  # the elastic rows' positions among the active rows
        ar_e, ar_v = np.arange(E), np.arange(nv)
        rows = np.concatenate([G.row, pos, R + ar_e, R + E + ar_v, R + E + nv + ar_v])
        cols = np.concatenate([G.col, nv + ar_e, nv + ar_e, ar_v, ar_v])
        vals = np.concatenate([-G.data, np.full(E, -1.0), np.full(E, -1.0), np.ones(nv), -np.ones(nv)])
        A = sp.csc_matrix((vals, (rows, cols)), shape=(R + E + 2 * nv, n))
        b = np.concatenate([self.c0[active], np.zeros(E), hi, -lo])
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        try:
            solver = clarabel.DefaultSolver(P, q, A, b, [clarabel.NonnegativeConeT(A.shape[0])], settings)
            sol = solver.solve()
        except Exception:  # a Clarabel failure is a rejected step, never an abort
            return None
        if sol.status not in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved):
            return None
        x = np.asarray(sol.x)
        if not np.all(np.isfinite(x)):
            return None
        return np.clip(x[:nv], lo, hi)
