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


def test_peer_keys_name_the_space_and_the_planner():
    assert planning.PEER_NAMES == tuple(f"ompl-{s}-{p}" for s in ("projected", "chart") for p in planning.PEERS)
    todo = planning.trials(2, 10.0, peers=True, problems=["M->T"])
    assert {t.problem for t in todo} == {"M->T"} and len(todo) == 2 * (5 + 8)
    assert {t.variant for t in todo} >= {"ompl-projected-RRTConnect", "ompl-chart-BITstar", "explicit-kinetic"}
    assert planning.problem_names(["T->M", "B->M"]) == ["B->M", "T->M"]  # canonical order


def test_unknown_problem_is_a_clear_error():
    from workbench.errors import WorkbenchError

    with pytest.raises(WorkbenchError, match=r"unknown problem.*M-T"):
        planning.trials(1, 10.0, peers=True, problems=["M-T"])


def test_failures_count_at_the_budget_and_ratios_use_the_best_peer():
    """Times are medians over all trials with a failure at the budget; lengths are medians over successes."""
    def rec(variant, seed, ok, t=None, length=None):
        return {"variant": variant, "problem": "M->T", "seed": seed, "budget": 10.0, "success": ok,
                "first_solution_s": t, "length_euclidean": length, "length_kinetic": length}

    records = [rec("explicit-euclidean", s, True, 0.1 * (s + 1), 2.6) for s in range(3)]
    records += [rec("ompl-projected-RRTConnect", 0, True, 4.0, 3.0), rec("ompl-projected-RRTConnect", 1, False),
                rec("ompl-projected-RRTConnect", 2, False)]  # 1 of 3: median at the budget
    records += [rec("ompl-chart-RRTConnect", 0, True, 0.5, 3.4), rec("ompl-chart-RRTConnect", 1, True, 0.9, 3.6),
                rec("ompl-chart-RRTConnect", 2, False)]  # 2 of 3: median 0.9
    summary = planning.aggregate(records)
    cells = summary["results"]
    assert cells["ompl-projected-RRTConnect"]["M->T"]["median_first_solution_s"] == 10.0
    assert cells["ompl-projected-RRTConnect"]["M->T"]["median_length_euclidean"] == 3.0
    assert cells["ompl-chart-RRTConnect"]["M->T"]["median_first_solution_s"] == pytest.approx(0.9)
    assert cells["ompl-chart-RRTConnect"]["M->T"]["successes"] == 2
    r = summary["peer_ratios"]["M->T"]["explicit-euclidean"]
    assert r["first_solution"] == pytest.approx(0.2 / 0.9) and r["best_peer_first_solution"] == "ompl-chart-RRTConnect"
    assert r["length_euclidean"] == pytest.approx(2.6 / 3.0) and r["best_peer_length"] == "ompl-projected-RRTConnect"
    table = planning.format_tables(summary)
    assert "| ompl-projected-RRTConnect | 33% / 10.00 |" in table and "B->M" not in table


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


def test_a_resumed_sweep_says_that_it_keeps_earlier_records(tmp_path, capsys):
    """A results file from an earlier run is resumed, not measured again; the CLI says so on stderr (and nothing for
    a new file), and says what becomes of the records of other code, so that a rerun after a code change does not
    pass old records off as new."""
    from workbench.bench.sweep import append_record, code_version
    from workbench.cli import _note_resume

    results = tmp_path / "r.jsonl"
    _note_resume(results, "--results")
    assert capsys.readouterr().err == ""
    for k in range(3):
        append_record(results, {"key": f"trial-{k}", "x": k, "code": code_version()})
    _note_resume(results, "--results")
    err = capsys.readouterr().err
    assert f"resuming {results}: its 3 finished records of this code are kept" in err and "--results" in err
    append_record(results, {"key": "trial-3", "x": 3})  # measured by a version that named no code
    _note_resume(results, "--results")  # "refuse": the sweep itself stops with its message
    assert "other code" not in capsys.readouterr().err
    _note_resume(results, "--results", "keep")
    assert "its 1 records of other code are kept too" in capsys.readouterr().err
    _note_resume(results, "--results", "remeasure")
    assert "its 1 records of other code are measured again" in capsys.readouterr().err
