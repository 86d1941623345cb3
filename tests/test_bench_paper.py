import json

from workbench.cli import main


def test_quick_paper_sweep_writes_all_tables_and_plots(tmp_path, capsys):
    out = tmp_path / "paper"
    assert main(["bench", "paper", "--quick", "--workers", "2", "--out", str(out)]) == 0
    tables = (out / "tables.md").read_text()
    for title in ("Table I.", "Table II.", "Table III.", "Table IV."):
        assert title in tables
    summary = json.loads((out / "summary.json").read_text())
    assert summary["trials"] == 4
    row = summary["table_ii"]["planner:explicit-euclidean"]["M->T"]
    assert row["euclidean"] is not None and row["euclidean"] > 0
    assert summary["table_iii"]["euclidean"]["kinetic"] is not None
    assert summary["table_iv"]["kinetic"]["T->M"]["duration_s"] > 0
    prop = summary["table_ii_property"]
    assert set(prop) == {"planner:implicit", "planner:explicit", "smoothed:explicit", "smoothed:implicit"}
    assert prop["planner:explicit"]["B->T"] is None  # a problem the quick run skips is undecided
    assert "Table II property" in tables
    for name in ("anytime.png", "anytime.svg", "lengths.png", "lengths.svg"):
        assert (out / name).stat().st_size > 1000
    lines = (out / "results.jsonl").read_text().splitlines()
    assert len(lines) == 4
    # a rerun skips every finished trial
    assert main(["bench", "paper", "--quick", "--workers", "2", "--out", str(out)]) == 0
    assert (out / "results.jsonl").read_text().splitlines() == lines
    assert "Table IV" in capsys.readouterr().out
