import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from sweep_tasks import GATE_FIRST  # tests/ is on sys.path (pytest's rootdir-relative import of test modules)

from workbench.bench import paper
from workbench.bench.sweep import append_record, code_version, read_done, run_sweep

HERE = Path(__file__).resolve().parent


def test_torn_lines_are_ignored_and_completed(tmp_path):
    path = tmp_path / "r.jsonl"
    append_record(path, {"key": "a", "v": 1})
    with path.open("a") as fh:
        fh.write('{"key": "b", "v"')  # a crash mid-write
    assert set(read_done(path)) == {"a"}
    append_record(path, {"key": "c", "v": 3})
    assert set(read_done(path)) == {"a", "c"}


def test_killed_sweep_resumes_without_redoing_finished_trials(tmp_path):
    results = tmp_path / "results.jsonl"
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(HERE)!r})
        from pathlib import Path
        from sweep_tasks import key, slow_square
        from workbench.bench.sweep import run_sweep
        if __name__ == "__main__":
            run_sweep(slow_square, list(range(12)), key, Path({str(results)!r}), workers=2)
    """)
    runner = tmp_path / "run.py"
    runner.write_text(script)
    gate = tmp_path / "gate"  # tasks GATE_FIRST.. cannot finish before it exists: the first run is killed mid-sweep
    env = {**os.environ, "PYTHONPATH": str(HERE) + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "SWEEP_GATE": str(gate)}
    proc = subprocess.Popen([sys.executable, str(runner)], env=env, start_new_session=True)
    deadline = time.monotonic() + 300  # a safety net against a hung sweep
    while len(read_done(results)) < 3:
        assert time.monotonic() < deadline and proc.poll() is None, "the sweep never finished three tasks"
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    first = read_done(results)
    assert 3 <= len(first) <= GATE_FIRST and set(first) <= {f"task-{i}" for i in range(GATE_FIRST)}
    lines_before = results.read_text().count("\n")
    gate.touch()
    subprocess.run([sys.executable, str(runner)], env=env, check=True, timeout=600)
    done = read_done(results)
    assert set(done) == {f"task-{i}" for i in range(12)}
    keys = [json.loads(line)["key"] for line in results.read_text().splitlines() if line.strip().endswith("}")]
    assert len(keys) == len(set(keys)) == 12  # nothing finished was redone
    assert results.read_text().count("\n") >= lines_before


def test_ray_executor_matches_local(tmp_path):
    import ray

    trials = [paper.PaperTrial(p, 0, budget=600.0, max_iterations=1500, planners=("explicit-euclidean",),
                               smooth=False) for p in ("M->T", "T->M")]
    local = paper.run(trials, tmp_path / "local", workers=2)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        remote = paper.run(trials, tmp_path / "ray", workers=2, executor="ray")
    finally:
        ray.shutdown()

    def stable(record):
        rec = json.loads(json.dumps(record))
        for planner in rec["planners"].values():
            for key in ("first_solution_s", "planning_s", "postprocess_s", "history"):
                planner.pop(key, None)
        return rec

    assert len(local) == len(remote) == 2
    assert [stable(r) for r in local] == [stable(r) for r in remote]
    assert all(r["planners"]["explicit-euclidean"]["success"] for r in local)


def test_run_sweep_skips_done_keys(tmp_path):
    import sys as _sys

    _sys.path.insert(0, str(HERE))
    from sweep_tasks import key, slow_square

    results = tmp_path / "r.jsonl"
    append_record(results, {"key": "task-0", "x": 0, "y": 0, "marker": True, "code": code_version()})
    done = run_sweep(slow_square, [0, 1], key, results, workers=1)
    assert done["task-0"]["marker"] is True and done["task-1"]["y"] == 1
    assert done["task-1"]["code"] == code_version()  # stamped by the worker that measured it


def test_records_of_other_code_are_refused_kept_or_measured_again(tmp_path):
    """A results file whose records came from other code (or from a version that named none) is not silently
    resumed: the sweep refuses before running anything, unless told to keep those records or measure them again."""
    import sys as _sys

    import pytest

    from workbench.errors import WorkbenchError

    _sys.path.insert(0, str(HERE))
    from sweep_tasks import key, pid_square

    results = tmp_path / "r.jsonl"
    append_record(results, {"key": "task-0", "x": 0, "y": -1})  # no code named: an older version's record
    append_record(results, {"key": "task-1", "x": 1, "y": -1, "code": "0123456789abcdef"})
    append_record(results, {"key": "task-2", "x": 2, "y": -1, "code": code_version()})
    before = results.read_text()
    with pytest.raises(WorkbenchError, match=r"holds 2 of this sweep's records measured by other code"):
        run_sweep(pid_square, [0, 1, 2, 3], key, results, workers=1)
    assert results.read_text() == before  # nothing ran, nothing written
    assert set(run_sweep(pid_square, [2, 3], key, results, workers=1)) == {f"task-{i}" for i in range(4)}
    kept = run_sweep(pid_square, [0, 1, 2, 3], key, results, workers=1, other_code="keep")
    assert [kept[f"task-{i}"]["y"] for i in range(4)] == [-1, -1, -1, 9]
    again = run_sweep(pid_square, [0, 1, 2, 3], key, results, workers=1, other_code="remeasure")
    assert [again[f"task-{i}"]["y"] for i in range(4)] == [0, 1, -1, 9]
    assert {r["code"] for r in read_done(results).values()} == {code_version()}  # the new lines supersede the old
    assert results.read_text().startswith(before)  # the old lines are still there
    with pytest.raises(WorkbenchError, match="other_code must be one of"):
        run_sweep(pid_square, [0], key, results, workers=1, other_code="ignore")


def test_a_task_that_raises_loses_only_its_own_record(tmp_path):
    import sys as _sys

    import pytest

    from workbench.errors import WorkbenchError

    _sys.path.insert(0, str(HERE))
    from sweep_tasks import key, square_but_three

    results = tmp_path / "r.jsonl"
    with pytest.raises(WorkbenchError, match=r"1 of 8 tasks raised.*task-3: ValueError: task 3 fails"):
        run_sweep(square_but_three, list(range(8)), key, results, workers=2)
    assert set(read_done(results)) == {f"task-{i}" for i in range(8) if i != 3}


def test_a_worker_that_dies_every_time_is_named_not_dropped(tmp_path):
    """A task whose worker process dies breaks the pool on every attempt: every other task still gets its record (the
    tasks after it, pending in the broken pool, too), and the sweep then names the one without (before, it returned
    as if complete, without the dead task's record and those pending with it)."""
    import sys as _sys

    import pytest

    from workbench.errors import WorkbenchError

    _sys.path.insert(0, str(HERE))
    from sweep_tasks import key, square_but_three_dies

    results = tmp_path / "r.jsonl"
    with pytest.raises(WorkbenchError, match=r"1 of 6 tasks raised.*task-3: RuntimeError: its worker process died"):
        run_sweep(square_but_three_dies, list(range(6)), key, results, workers=1)
    assert set(read_done(results)) == {f"task-{i}" for i in range(6) if i != 3}


def test_more_tasks_than_a_worker_runs_all_finish_on_fresh_workers(tmp_path):
    """With more tasks than workers x TASKS_PER_WORKER, every task finishes (on Python 3.11 the executor's own
    max_tasks_per_child deadlocks there, CPython gh-115634: this sweep hung after 8 tasks) and no worker process runs
    more than TASKS_PER_WORKER of them. In a subprocess with a timeout, so that a hang fails the test."""
    script = textwrap.dedent(f"""
        import collections, json, sys
        sys.path.insert(0, {str(HERE)!r})
        from pathlib import Path
        from sweep_tasks import key, pid_square
        from workbench.bench.sweep import TASKS_PER_WORKER, run_sweep
        n = 2 * TASKS_PER_WORKER + 3
        done = run_sweep(pid_square, list(range(n)), key, Path({str(tmp_path / "r.jsonl")!r}), workers=1)
        per_pid = collections.Counter(r["pid"] for r in done.values())
        print(json.dumps({{"n": n, "done": len(done), "most": max(per_pid.values()), "limit": TASKS_PER_WORKER,
                          "workers": len(per_pid), "ok": all(r["y"] == r["x"] ** 2 for r in done.values())}}))
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["done"] == got["n"] and got["ok"]
    assert got["most"] <= got["limit"] and got["workers"] >= 3
