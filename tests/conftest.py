import numpy as np
import pytest

from workbench.motion import plan
from workbench.planning.request import PlanRequest
from workbench.workspace import Workspace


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


@pytest.fixture(scope="session")
def planned(ws):
    """A Panda M->T plan (explicit, Euclidean), repeatable: fixed seeds, an iteration cap, no time budget in play.
    Shared by the export and validation suites (test modules with a `planned` of their own override it)."""
    for seed in range(6):
        out = plan(PlanRequest("M", "T", "explicit", "euclidean", budget=600, seed=seed, max_iterations=2000), ws)
        if out.success:
            return out
    pytest.fail(f"no M->T plan in 6 seeds: {out.message}")
