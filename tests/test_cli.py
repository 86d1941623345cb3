import json
import re

import numpy as np

from workbench.bench import equivalence
from workbench.cli import main


def test_check_equivalence_cli(tmp_path, capsys):
    out = tmp_path / "eq.json"
    code = main(["check", "equivalence", "--samples", "200", "--json", str(out)])
    assert code == 0
    data = json.loads(out.read_text())
    assert data["max_relative_difference"] <= 1e-6
    assert set(data["eigenvalue_ratio"]) == {"euclidean", "kinetic"}
    assert data["eigenvalue_ratio"]["kinetic"] > data["eigenvalue_ratio"]["euclidean"] > 1
    assert {p["name"].split()[1] for p in data["paths"] if p["name"].startswith("walk")} >= {"B#0", "M#0", "T#0"}
    assert "Eigenvalue ratio" in capsys.readouterr().out


def test_equivalence_detects_an_off_manifold_velocity(ws):
    """The check can fail: a chart whose Dphi is wrong in one column gives different explicit and implicit lengths."""
    U = np.stack([ws.explicit.chart(ws.scene.compartments["M"].q), ws.explicit.chart(ws.scene.compartments["T"].q)])
    original = ws.explicit.dphi_at

    def skewed(q):
        D = original(q)
        D[:, 7] *= 1.01
        return D

    ws.explicit.dphi_at = skewed
    try:
        lengths, _ = equivalence.measure(ws, U, step=1e-3)
    finally:
        ws.explicit.dphi_at = original
    e, i = lengths["euclidean"]
    assert abs(e - i) / e > 1e-5


def test_bench_kernels_cli(tmp_path):
    from workbench.bench.kernels import KERNELS

    out = tmp_path / "k.json"
    assert main(["bench", "kernels", "--repeats", "60", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert all(data[k]["median_us"] > 0 for k in KERNELS)
    for representation in ("explicit", "implicit"):  # the planner-edge rates of the compiled core
        assert data[f"edge_states_per_second_{representation}"] > 0 and data[f"edge_microseconds_{representation}"] > 0
        assert 0 <= data[f"coal_fraction_{representation}"] <= 1


# Commands that plan run on iteration caps; their time budgets are safety nets (600 s), so a busy machine changes
# how long these tests take, never their outcome.
SAFETY_BUDGET = "600"


def test_plan_then_smooth_then_validate_cli(tmp_path, capsys):
    from workbench.scene import load_scene
    from workbench.session import load_session

    out = tmp_path / "mt.json"
    assert main(["plan", "--start", "M", "--goal", "T", "--repr", "explicit", "--metric", "euclidean", "--budget",
                 SAFETY_BUDGET, "--max-iterations", "2000", "--seed", "0", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "success: True (solved)" in text and f"wrote {out}" in text
    assert 0 < int(re.search(r"iterations: (\d+),", text).group(1)) <= 2000  # the cap, not the budget, ended it
    session = load_session(out)
    assert len(session.results) == 1 and session.results[0].q.shape[1] == 14
    planned = session.results[0]
    np.testing.assert_allclose(planned.q[0], load_scene(None).compartments["M"].q, atol=1e-12)

    assert main(["smooth", str(out)]) == 0
    text = capsys.readouterr().out
    assert text.startswith("smoothed (") and "retimed duration" in text and f"wrote {out}" in text
    smoothed = load_session(out).results
    assert len(smoothed) == 2 and smoothed[1].has_trajectory
    assert smoothed[1].lengths["euclidean"] <= planned.lengths["euclidean"] + 1e-9  # smoothing under its metric

    assert main(["validate", str(out)]) == 0
    assert main(["plan", "--start", "M", "--goal", "M", "--budget", SAFETY_BUDGET]) == 2  # a clean error
    assert "same compartment" in capsys.readouterr().err


def test_scene_resolve_cli_recomputes_the_stored_configurations(tmp_path, capsys):
    from workbench.scene import DEFAULT_SCENE, load_scene

    copy = tmp_path / "scene.toml"
    copy.write_text(re.sub(r"\nq = \[[^\]]*\]", "", DEFAULT_SCENE.read_text()))  # no stored configurations
    assert all(c.q is None for c in load_scene(copy).compartments.values())
    assert main(["--scene", str(copy), "scene", "resolve"]) == 0
    assert f"wrote resolved configurations to {copy}" in capsys.readouterr().out
    resolved, shipped = load_scene(copy), load_scene(DEFAULT_SCENE)
    for c in "BMT":  # the shipped configurations are what resolve computes
        np.testing.assert_allclose(resolved.compartments[c].q, shipped.compartments[c].q, atol=1e-9)
    assert main(["--scene", str(copy), "scene", "check"]) == 0


def test_bench_smoothing_cli_smallest(tmp_path, monkeypatch, capsys):
    """One trial of M->T; every planner capped at 2,500 iterations (all five solve trial 0 within 2,319)."""
    import functools

    from workbench.bench import paper

    monkeypatch.setattr(paper, "trials_for", functools.partial(paper.trials_for, problems=("M->T",),
                                                                max_iterations=2500))
    out = tmp_path / "smoothing.json"
    assert main(["bench", "smoothing", "--trials", "1", "--budget", SAFETY_BUDGET, "--workers", "1",
                 "--out", str(tmp_path / "runs"), "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    for objective in ("flat", "euclidean", "kinetic"):
        row = data["results"][objective]["M->T"]
        assert row["median_solve_s"] > 0 and row["median_length_euclidean"] > 0
        assert data["results"][objective]["B->T"]["median_solve_s"] is None  # not run
        assert data["median_solve_s"][objective] > 0
    assert data["results"]["euclidean"]["M->T"]["median_duration_s"] > 0
    assert set(data["table_ii_property"]) == {"smoothed:explicit", "smoothed:implicit"}
    assert "median solve time per objective" in capsys.readouterr().out


def test_bench_scaling_cli_smallest(tmp_path, capsys):
    out = tmp_path / "scaling.json"
    assert main(["bench", "scaling", "--tasks", "2", "--max-iterations", "300", "--executor", "local",
                 "--workers", "2", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["tasks"] == 2 and data["workers"] == [1, 2] and set(data["wall_s"]) == {"local"}
    assert all(v > 0 for v in data["wall_s"]["local"].values())
    assert data["identical_results"] is True  # fixed work: the same per-trial results with 1 and 2 workers
    assert all(c is not None and c > 0 for v in data["lengths"].values() for c in v)
    assert "identical per-trial results across runs: yes" in capsys.readouterr().out
