"""The SCP smoother's linearization records: inequality rows as they are collected, and one iterate's evaluation.

A row is c_k(P + delta) ~ value_k + grad_k . sum_l w_kl delta[idx_kl] >= 0: the constraint's value at the iterate
(m for clearance and singularity rows, rad for joint limits, m or rad for the grasp band), its gradient (dim,) with
respect to the state of the sample (chart parameters u or joint configuration q), and the 4 control points idx_k
with B-spline weights w_k that carry the sample. Frames: world (every clearance row's geometry was world frame).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Evaluation:
    """Everything the QP needs at one iterate P (n, d).

    energy: unscaled lifted energy sum |r_i|^2; residual (n-1, m), jac_prev / jac_next (n-1, m, d) the Jacobians
    of r_i with respect to P_{i-1} and P_i with the metric frozen; grad_extra (n, d) the rest of the energy's exact
    gradient (the metric's own dependence on the midpoints; zero for constant metrics). Inequality rows
    c_k(P + delta) ~ value_k + grad_k . sum_l w_kl delta[idx_kl] >= 0, with idx/w (R, 4) the control points and
    weights each row touches.
    """

    P: np.ndarray
    energy: float
    residual: np.ndarray
    jac_prev: np.ndarray
    jac_next: np.ndarray
    row_idx: np.ndarray
    row_w: np.ndarray
    row_value: np.ndarray
    row_grad: np.ndarray
    grad_extra: np.ndarray

    def violation(self, tolerance: float = 0.0) -> float:
        """Sum over rows of the violation beyond `tolerance`, max(0, -value - tolerance) (m and rad mixed)."""
        return float(np.sum(np.maximum(0.0, -self.row_value - tolerance)))

    @property
    def max_violation(self) -> float:
        """Largest violation of any row (m or rad; 0 when every row holds)."""
        return float(max(0.0, -self.row_value.min())) if len(self.row_value) else 0.0


class Rows:
    """Accumulates inequality rows value + grad . (sum_l w_l delta[idx_l]) >= 0, in the order they are added."""

    def __init__(self, dim: int) -> None:
        self.dim = dim
        self.idx: list[np.ndarray] = []
        self.w: list[np.ndarray] = []
        self.value: list[np.ndarray] = []
        self.grad: list[np.ndarray] = []

    def add(self, idx: np.ndarray, w: np.ndarray, value: np.ndarray, grad: np.ndarray) -> None:
        """idx, w (k, 4), value (k,), grad (k, dim)."""
        if len(value):
            self.idx.append(idx)
            self.w.append(w)
            self.value.append(value)
            self.grad.append(grad)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(idx (R, 4), w (R, 4), value (R,), grad (R, dim)) of every row added."""
        if not self.value:
            return np.zeros((0, 4), dtype=np.int64), np.zeros((0, 4)), np.zeros(0), np.zeros((0, self.dim))
        return (np.concatenate(self.idx), np.concatenate(self.w), np.concatenate(self.value),
                np.concatenate(self.grad))
