"""`workbench bench peers-evidence`: the evidence that an OMPL peer scoring zero is set up right (issue 12), run
on one peer and one problem with small caps: it solves the problem once the shelf is gone, and its space's own
samples are measured (how often OMPL's projection converges from them). Iteration caps decide; the time budget
is a safety net."""

from __future__ import annotations

import json

import numpy as np
import pytest

from workbench.bench import planning
from workbench.cli import main
from workbench.planning.ompl_bridge import without_shelf

SAFETY_BUDGET = 900.0


def test_without_shelf_removes_only_the_shelf(ws):
    bare = without_shelf(ws)
    assert ws.scene.shelf and bare.scene.shelf == ()
    assert bare.scene.compartments.keys() == ws.scene.compartments.keys()
    for name, c in ws.scene.compartments.items():
        np.testing.assert_array_equal(bare.scene.compartments[name].q, c.q)
    # a state that puts the book through a shelf board: in collision with the shelf, free without it
    qm, qt = ws.scene.compartments["M"].q, ws.scene.compartments["T"].q
    chord = [ws.implicit.project(qm + t * (qt - qm)) for t in np.linspace(0.0, 1.0, 41)]
    through = [r.q for r in chord if r.converged and not ws.collision.valid(r.q)]
    assert through, "the M->T chord never meets the shelf"
    assert any(bare.collision.valid(q) for q in through)


def test_peers_evidence_command_on_one_problem(tmp_path):
    out = tmp_path / "evidence.json"
    code = main(["bench", "peers-evidence", "--peers", "ompl-projected-RRTConnect", "--problems", "M->T",
                 "--trials", "1", "--budget", str(SAFETY_BUDGET), "--max-iterations", "50", "--samples", "20",
                 "--results", str(tmp_path / "evidence.jsonl"), "--json", str(out)])
    assert code == 0
    result = json.loads(out.read_text())
    cell = result["without_shelf"]["ompl-projected-RRTConnect"]["M->T"]
    assert cell["trials"] == 1 and cell["successes"] == 1, result["records"]
    run = next(r for r in result["records"] if r["kind"] == "noshelf")
    assert run["iterations"] <= 51 and run["ends_at_start_and_goal"] and run["states_valid_without_shelf"]
    assert run["max_constraint_residual"] <= 1e-3
    assert not run["states_valid_with_shelf"]  # the path it found runs through the shelf: the shelf was removed
    sampler = result["samplers"]["projected"]
    assert sampler["samples"] == 20
    assert sampler["converged"] > 0.5  # OMPL's projection converges from most of the peer's own samples
    assert 0 <= sampler["converged_valid"] <= sampler["converged_in_bounds"] <= sampler["converged"] <= 1
    assert sampler["sampler_valid"] <= sampler["sampler_on_manifold"]


def test_zero_cells_names_the_peers_that_score_zero():
    summary = {"results": {
        "ompl-chart-RRTConnect": {"M->T": {"successes": 2}, "B->T": {"successes": 0}},
        "ompl-projected-BITstar": {"M->T": {"successes": 0}, "B->M": {"successes": 0}},
        "ompl-projected-RRTstar": {"M->T": {"successes": 1}},
        "explicit-euclidean": {"M->T": {"successes": 0}},
    }}
    assert planning.zero_cells(summary) == {"ompl-chart-RRTConnect": ["B->T"],
                                            "ompl-projected-BITstar": ["B->M", "M->T"]}


def test_unknown_peer_is_refused(tmp_path):
    with pytest.raises(planning.WorkbenchError, match="unknown peer"):
        planning.evidence({"ompl-projected-PRM": ["M->T"]}, 1, 1.0, tmp_path / "r.jsonl")
