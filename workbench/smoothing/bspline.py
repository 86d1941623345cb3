"""Clamped cubic B-splines on [0, 1] with uniform interior knots: basis matrices and the arclength parameter.

A spline with n control points P (n, d) is x(s) = sum_i B_i(s) P_i, s in [0, 1]; it starts at P_0, ends at
P_{n-1} and lies in the convex hull of any 4 consecutive control points, so a box on the control points bounds the
whole curve. Basis matrices are scipy sparse (CSR), one row per parameter value with at most 4 non-zeros.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.interpolate import BSpline

DEGREE = 3


def clamped_knots(n_ctrl: int) -> np.ndarray:
    """Knot vector (n_ctrl + 4,) of a clamped cubic spline on [0, 1] with uniform interior knots."""
    if n_ctrl < DEGREE + 1:
        raise ValueError(f"a cubic B-spline needs at least {DEGREE + 1} control points, got {n_ctrl}")
    inner = np.linspace(0.0, 1.0, n_ctrl - DEGREE + 1)
    return np.concatenate([np.zeros(DEGREE), inner, np.ones(DEGREE)])


def basis_matrix(s: np.ndarray, n_ctrl: int) -> sp.csr_matrix:
    """Sparse basis matrix (len(s), n_ctrl): row k holds B_i(s_k), so x(s) = basis_matrix(s, n) @ P."""
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    return BSpline.design_matrix(s, clamped_knots(n_ctrl), DEGREE).tocsr()


def basis_rows(s: np.ndarray, n_ctrl: int) -> tuple[np.ndarray, np.ndarray]:
    """The 4 control-point indices (len(s), 4) and weights (len(s), 4) of each parameter value (dense form of
    `basis_matrix`; weights of unused slots are 0)."""
    B = basis_matrix(s, n_ctrl).tocsr()
    m = B.shape[0]
    if np.all(np.diff(B.indptr) == DEGREE + 1):  # scipy stores exactly degree + 1 entries per row
        return B.indices.reshape(m, DEGREE + 1).astype(np.int64), B.data.reshape(m, DEGREE + 1).copy()
    idx = np.zeros((m, DEGREE + 1), dtype=np.int64)
    w = np.zeros((m, DEGREE + 1))
    for k in range(m):
        cols = B.indices[B.indptr[k]:B.indptr[k + 1]]
        idx[k, :len(cols)] = cols
        w[k, :len(cols)] = B.data[B.indptr[k]:B.indptr[k + 1]]
    return idx, w


def arclength_parameter(path: np.ndarray) -> np.ndarray:
    """Parameter s (N,) in [0, 1] of a polyline's vertices (N, d) proportional to its Euclidean arclength in its
    own coordinates (the flat arclength for chart parameters)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    c = np.concatenate([[0.0], np.cumsum(seg)])
    if c[-1] <= 0:
        return np.linspace(0.0, 1.0, len(path))
    return c / c[-1]

