import copy
import json

import numpy as np

from workbench.bench import paper

# Iteration caps make the sweep's outcome independent of the machine's speed; the budget is a safety net only.
# Trial 0 of M->T and T->M: every variant's first solution comes within 2,319 iterations (implicit kinetic, M->T).
MAX_ITERATIONS, SAFETY_BUDGET = 2500, 600.0


def test_capped_paper_sweep_writes_all_tables_and_plots(tmp_path):
    out = tmp_path / "paper"
    out.mkdir()
    todo = paper.trials_for(1, SAFETY_BUDGET, problems=("M->T", "T->M"), max_iterations=MAX_ITERATIONS)
    records = paper.run(todo, out, workers=2)
    assert len(records) == 2
    for r in records:  # every variant solves these problems within the cap
        assert all(p["success"] for p in r["planners"].values()), {k: p["message"] for k, p in r["planners"].items()}
    text = paper.report(out, records)
    tables = (out / "tables.md").read_text()
    assert text.strip() and "Table IV" in text
    for title in ("Table I.", "Table II.", "Table III.", "Table IV."):
        assert title in tables
    summary = json.loads((out / "summary.json").read_text())
    assert summary["trials"] == 2
    row = summary["table_ii"]["planner:explicit-euclidean"]["M->T"]
    assert row["euclidean"] is not None and row["euclidean"] > 0
    assert summary["table_iii"]["euclidean"]["kinetic"] is not None
    assert summary["table_iv"]["kinetic"]["T->M"]["duration_s"] > 0
    prop = summary["table_ii_property"]
    assert set(prop) == {"planner:implicit", "planner:explicit", "smoothed:explicit", "smoothed:implicit"}
    assert prop["planner:explicit"]["B->T"] is None  # a problem the run skips is undecided
    assert prop["planner:explicit"]["M->T"] is not None
    assert "Table II property" in tables
    for name in ("anytime.png", "anytime.svg", "lengths.png", "lengths.svg"):
        assert (out / name).stat().st_size > 1000
    lines = (out / "results.jsonl").read_text().splitlines()
    assert len(lines) == 2
    # the first solutions' median and 95th percentile per planner and problem, over the trials' records
    one = next(r for r in records if r["problem"] == "M->T")
    times = np.linspace(0.01, 0.4, 20) ** 2
    trials = []
    for t in times:
        r = copy.deepcopy(one)
        r["planners"]["explicit-euclidean"]["first_solution_s"] = float(t)
        trials.append(r)
    cell = paper.aggregate(trials)["planning"]["explicit-euclidean"]["M->T"]
    assert cell["median_first_solution_s"] == np.median(times)
    assert cell["p95_first_solution_s"] == np.percentile(times, 95) > cell["median_first_solution_s"]
    assert f"/ {cell['p95_first_solution_s']:.2f} |" in paper.format_markdown(paper.aggregate(trials))
    # a rerun skips every finished trial
    assert paper.run(todo, out, workers=2) == records
    assert (out / "results.jsonl").read_text().splitlines() == lines


def test_anytime_median_counts_unsolved_trials_as_infinite():
    """The anytime plot's median is over every trial: inf until half of them have a solution, then the median of
    the trials' best costs with the unsolved ones at inf (not the median of the solved ones alone)."""
    curves = [[(1.0, 5.0), (3.0, 3.0)], [(2.0, 4.0)], []]
    got = paper.anytime_median(curves, np.array([0.5, 1.5, 2.5, 3.5]))
    assert np.isinf(got[0]) and np.isinf(got[1])  # 0 and 1 of 3 solved
    assert got[2] == 5.0 and got[3] == 4.0  # [5, 4, inf] and [3, 4, inf]
