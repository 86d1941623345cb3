import json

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
    import numpy as np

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
    assert set(data) == set(KERNELS)
    assert all(v["median_us"] > 0 for v in data.values())
