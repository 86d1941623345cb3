import numpy as np
import pytest

from workbench.context import Workspace


@pytest.fixture(scope="session")
def ws() -> Workspace:
    return Workspace.load()


@pytest.fixture(scope="session")
def chart_points(ws) -> np.ndarray:
    """100 seeded chart points u (100, 8)."""
    return ws.explicit.sample(np.random.default_rng(1234), 100)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)
