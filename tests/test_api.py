"""The public Python API: `import workbench as wb`, the examples, and starts and goals given as configurations or
book poses."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import workbench as wb
from workbench.planning.grrt import PlanningError

ROOT = Path(__file__).resolve().parent.parent


def test_every_public_name_resolves():
    for name in wb.__all__:
        assert getattr(wb, name) is not None
    with pytest.raises(AttributeError):
        _ = wb.no_such_name


@pytest.mark.parametrize("script", sorted(p.name for p in (ROOT / "examples").glob("*.py")))
def test_examples_run(script, tmp_path):
    args = [sys.executable, str(ROOT / "examples" / script), "--max-iterations", "2000"]
    if script == "plan_and_retime.py":
        args += ["--out", str(tmp_path / "session")]
    done = subprocess.run(args, capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
    if script == "plan_and_retime.py":
        session = wb.load_session(tmp_path / "session" / "example.json")
        assert session.start == "M" and session.goal == "T"


def test_endpoints_resolve_to_configurations(ws):
    q_m = ws.scene.compartments["M"].q
    assert np.array_equal(wb.endpoint_configuration(ws, "M"), q_m)
    assert np.array_equal(wb.endpoint_configuration(ws, q_m), q_m)
    q = wb.endpoint_configuration(ws, ws.scene.compartments["T"].book_pose)
    assert np.max(np.abs(ws.implicit.constraint(q))) < 1e-9
    assert np.allclose(ws.robot.book_pose(q), ws.scene.compartments["T"].book_pose, atol=1e-9)
    assert ws.collision.valid(q)
    for name, c in ws.scene.compartments.items():  # a compartment's own book pose gives its stored configuration
        assert np.array_equal(wb.endpoint_configuration(ws, ws.robot.book_pose(c.q)), c.q), name
    nudged = ws.robot.book_pose(q_m)
    nudged[2, 3] += 1e-4  # 0.1 mm off: resolved, holding the book at the nudged pose
    q = wb.endpoint_configuration(ws, nudged)
    assert not np.array_equal(q, q_m) and np.allclose(ws.robot.book_pose(q), nudged, atol=1e-9)


def test_bad_endpoints_are_refused_with_the_reason(ws):
    q_m = ws.scene.compartments["M"].q
    with pytest.raises(PlanningError, match="not a compartment"):
        wb.endpoint_configuration(ws, "Z")
    off = q_m.copy()
    off[9] += 0.05
    with pytest.raises(PlanningError, match="does not hold the book"):
        wb.endpoint_configuration(ws, off)
    far = np.eye(4)
    far[:3, 3] = [3.0, 0.0, 1.0]
    with pytest.raises(PlanningError, match=r"no collision-free configuration .* m: out of the left arm's reach"):
        wb.endpoint_configuration(ws, far)
    with pytest.raises(wb.WorkbenchError, match="compartment name, a configuration"):
        wb.PlanRequest(np.zeros(3), "T").validate()
    with pytest.raises(wb.WorkbenchError, match="same configuration"):
        wb.PlanRequest(q_m, q_m.copy()).validate()


def test_the_readme_python_example_runs(tmp_path):
    text = (ROOT / "README.md").read_text()
    blocks = text.split("```python\n")[1:]
    assert blocks, "README.md has no Python example"
    code = blocks[0].split("```")[0]
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    assert (tmp_path / "sessions" / "m_to_t.json").is_file()


def test_the_callers_blas_threads_change_nothing(ws):
    """A notebook's BLAS (one thread per core by default) gives the same motion as the CLI's single thread: the
    pipeline's stages run with one BLAS thread whatever the caller set (multi-threaded reductions round differently,
    and the planner's path then differs), and the caller's setting is restored after."""
    from threadpoolctl import threadpool_info, threadpool_limits

    request = wb.PlanRequest("M", "T", "explicit", "euclidean", budget=600, seed=0, max_iterations=400)
    with threadpool_limits(1, user_api="blas"):
        single = wb.plan(request, ws)
    with threadpool_limits(2, user_api="blas"):
        before = [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]
        threaded = wb.plan(request, ws)
        after = [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]
    assert single.success and threaded.success
    np.testing.assert_array_equal(single.path, threaded.path)
    assert after == before
