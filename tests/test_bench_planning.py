"""The planning benchmark's aggregation (Table II property, peer ratios), its reuse of a paper sweep's planner runs,
and the scaling benchmark's fixed sweep; on synthetic records, so the logic is checked on its own."""

import pytest

from workbench.bench import planning, scaling
from workbench.scene import PROBLEMS

PROBLEM_NAMES = [f"{a}->{b}" for a, b in PROBLEMS]
# (Euclidean, kinetic) median lengths with the paper's ordering: each variant lowest under its own measure within
# its representation, flat worst under both (the statement; the paper's own table has explicit kinetic
# longer than flat under the Euclidean measure)
GOOD = {"implicit-euclidean": (4.0, 2.7), "implicit-kinetic": (4.3, 2.6), "explicit-flat": (4.8, 2.9),
        "explicit-euclidean": (3.9, 2.7), "explicit-kinetic": (4.7, 2.5)}


def _records(lengths: dict, seeds: int = 3, peers: dict | None = None) -> list[dict]:
    out = []
    for variant, (le, lk) in {**lengths, **(peers or {})}.items():
        for p in PROBLEM_NAMES:
            for s in range(seeds):
                out.append({"variant": variant, "problem": p, "seed": s, "budget": 10.0, "success": True,
                            "first_solution_s": 0.5 + s, "length_euclidean": le + 0.01 * s,
                            "length_kinetic": lk + 0.01 * s})
    return out


def test_table_ii_property_holds_for_the_papers_ordering():
    summary = planning.aggregate(_records(GOOD))
    assert all(summary["table_ii_property"][p] is True for p in PROBLEM_NAMES)
    cell = summary["results"]["explicit-kinetic"]["B->T"]
    assert cell["success_rate"] == 1.0 and cell["median_length_kinetic"] == pytest.approx(2.51)
    assert cell["median_first_solution_s"] == pytest.approx(1.5)


@pytest.mark.parametrize("variant, lengths", [
    ("explicit-kinetic", (4.7, 2.8)),  # not lowest under its own measure
    ("implicit-euclidean", (4.4, 2.7)),  # beaten by implicit kinetic under the Euclidean measure
    ("explicit-flat", (4.6, 2.9)),  # not worst under the Euclidean measure (explicit kinetic: 4.7)
])
def test_table_ii_property_fails_when_an_ordering_breaks(variant, lengths):
    summary = planning.aggregate(_records({**GOOD, variant: lengths}))
    assert not any(summary["table_ii_property"].values())


def test_missing_variant_leaves_the_property_undecided():
    summary = planning.aggregate(_records({k: v for k, v in GOOD.items() if k != "explicit-flat"}))
    assert all(v is None for v in summary["table_ii_property"].values())


def test_peer_ratios_use_the_best_peer():
    peers = {"ompl-BITstar": (5.0, 3.0), "ompl-RRTConnect": (7.8, 4.0)}
    summary = planning.aggregate(_records(GOOD, peers=peers))
    r = summary["peer_ratios"]["M->T"]["explicit-euclidean"]
    assert r["first_solution"] == pytest.approx(1.0)  # same synthetic times
    assert r["length_euclidean"] == pytest.approx(3.91 / 5.01)


def test_records_from_a_paper_sweep_keep_the_budget_and_fields():
    rec = {"success": True, "first_solution_s": 0.4, "length_euclidean": 4.0, "length_kinetic": 2.5,
           "message": "solved", "history": [[0.4, 9.0]]}
    paper = [{"key": "B->T|0|10|None", "problem": "B->T", "seed": 1, "planners": {"explicit-kinetic": rec}},
             {"key": "B->T|0|5|None", "problem": "B->T", "seed": 1, "planners": {"explicit-kinetic": rec}}]
    out = planning.records_from_paper(paper, 10.0)
    assert out == [{"variant": "explicit-kinetic", "problem": "B->T", "seed": 1, "budget": 10.0, "success": True,
                    "first_solution_s": 0.4, "length_euclidean": 4.0, "length_kinetic": 2.5, "message": "solved"}]


def test_planners_from_an_empty_paper_directory_is_a_clear_error(tmp_path):
    from workbench.errors import WorkbenchError

    with pytest.raises(WorkbenchError, match="no finished paper trials"):
        planning.run(1, 10.0, tmp_path / "r.jsonl", peers=False, planners_from=tmp_path)


def test_scaling_sweep_is_fixed_work_and_tabulates():
    trials = scaling.fixed_trials(4, 1000)
    assert [t.problem for t in trials] == ["M->T", "T->M", "M->T", "T->M"]
    assert len({t.key for t in trials}) == 4 and all(t.max_iterations == 1000 for t in trials)
    table = scaling.format_table({"tasks": 4, "max_iterations": 1000, "workers": [1, 2],
                                  "wall_s": {"local": {1: 60.0, 2: 31.0}}, "speedup": {"local": 60 / 31},
                                  "identical_results": True})
    assert "| local | 60.0 | 31.0 | 1.94 |" in table and "yes" in table
