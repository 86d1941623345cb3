"""Worker processes: one body for every job, and workers that die with their parent."""

import itertools
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from workbench.jobs import Job


def _children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(entry))
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _square(x, progress=None, cancel=None):
    progress({"stage": "squaring"})
    return x * x


def test_a_job_runs_any_task_and_reports_its_progress():
    job = Job(task=_square, args=(7,)).start()
    result = job.wait(timeout=120)
    assert result is not None and result.ok and result.motion == 49
    assert job.progress.stage == "squaring"


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_the_planning_worker_dies_with_the_cli(sig, tmp_path):
    """`workbench plan` killed mid-plan (a one-hour budget) takes its worker with it."""
    cli = subprocess.Popen([sys.executable, "-m", "workbench.cli", "plan", "--start", "B", "--goal", "T",
                            "--budget", "3600", "--restarts", "1"], stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 120
        workers: list[int] = []
        while not workers and time.monotonic() < deadline:
            workers = [p for p in _children(cli.pid) if _alive(p)]
            time.sleep(0.2)
        assert workers, "the CLI started no worker process"
        time.sleep(1.0)  # let the worker get into its planning loop
        cli.send_signal(sig)
        cli.wait(timeout=30)
        deadline = time.monotonic() + 60
        while any(_alive(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(p) for p in workers), "a planning worker outlived its CLI"
    finally:
        if cli.poll() is None:
            cli.kill()


def test_progress_carries_the_anytime_path_whenever_it_improves(ws):
    """Every `best_q` a plan reports is a path from the start to the goal whose cost is below the previous one's.
    Progress is reported at every iteration here (progress_interval 0), so the test does not depend on timing."""
    from workbench.planning.grrt import GRRTStar, PlannerSettings, solve_with_restarts
    from workbench.planning.space import make_space

    space = make_space(ws.geometry("explicit", "euclidean"), ws.collision, seed=0)
    start, goal = (space.point_of(ws.scene.compartments[c].q) for c in "MT")
    seen: list[tuple[float, list]] = []

    def progress(info: dict) -> None:
        if "best_q" in info:
            seen.append((info["best_cost"], info["best_q"]))

    planner = GRRTStar(space, PlannerSettings(budget=600, progress_interval=0.0))
    result = solve_with_restarts(planner, start, goal, np.random.default_rng(0), restarts=3, progress=progress,
                                 max_iterations=1500)
    assert result.success and len(seen) >= 2
    costs = [c for c, _ in seen]
    assert all(b < a for a, b in itertools.pairwise(costs))
    assert costs[-1] >= result.cost  # the last report is the best path at that time
    for _, path in seen:
        Q = np.array(path)
        assert Q.shape[1] == 14
        np.testing.assert_allclose(Q[0], ws.scene.compartments["M"].q, atol=1e-12)
        np.testing.assert_allclose(Q[-1], ws.scene.compartments["T"].q, atol=1e-12)
