"""Ambient metrics G(q) on the 14-dimensional joint space, and the flat metric of the explicit parameter domain.

`Euclidean` is the identity I_14; `KineticEnergy` is the mass matrix M(q) of both arms (kg m^2, so lengths are in
sqrt(kg) m, i.e. sqrt(2 x kinetic energy) x time). `Flat` is not an ambient metric: it is the identity on the 8
parameters u of the explicit chart, the baseline that ignores the geometry, and only pairs with the explicit chart.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from workbench.robot import BimanualPanda


class AmbientMetric(Protocol):
    """A Riemannian metric on joint space: an SPD matrix (14x14) at every configuration q (14,)."""

    name: str

    def matrix(self, q: np.ndarray) -> np.ndarray: ...

    def matrix_batch(self, Q: np.ndarray) -> np.ndarray: ...


class Euclidean:
    """G(q) = I_14 (radians squared)."""

    name = "euclidean"

    def __init__(self, n: int = 14) -> None:
        self._eye = np.eye(n)

    def matrix(self, q: np.ndarray) -> np.ndarray:
        return self._eye

    def matrix_batch(self, Q: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self._eye, (len(Q), *self._eye.shape))


class KineticEnergy:
    """G(q) = M(q), the block-diagonal mass matrix of the two arms from CRBA (kg m^2)."""

    name = "kinetic"

    def __init__(self, robot: BimanualPanda) -> None:
        self.robot = robot

    def matrix(self, q: np.ndarray) -> np.ndarray:
        return self.robot.mass_matrix(q)

    def matrix_batch(self, Q: np.ndarray) -> np.ndarray:
        """M(q) (N, 14, 14) of each row of Q (N, 14); (0, 14, 14) for no rows. One compiled call."""
        return self.robot.mass_matrix_batch(Q)


class Flat:
    """The identity on the explicit chart's parameters u (8,): ignores the manifold's geometry."""

    name = "flat"


def make_metric(name: str, robot: BimanualPanda) -> Euclidean | KineticEnergy | Flat:
    """The metric called `name` ('flat', 'euclidean' or 'kinetic')."""
    if name == "euclidean":
        return Euclidean()
    if name == "kinetic":
        return KineticEnergy(robot)
    if name == "flat":
        return Flat()
    from workbench.errors import WorkbenchError
    from workbench.geometry.names import METRICS

    raise WorkbenchError(f"unknown metric {name!r}: choose one of {', '.join(METRICS)}")
