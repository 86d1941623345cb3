"""The pipeline (`workbench.motion`) and its one record: stages, notes when a stage fails, the retimed trajectory's
contact check, and sessions that save and restore Motion records."""

from dataclasses import replace

import numpy as np
import pytest

from workbench.errors import SessionError, SmoothingError, WorkbenchError
from workbench.geometry.paths import induced_lengths
from workbench.motion import Motion, plan, retime_motion, run
from workbench.planning.request import PlanRequest
from workbench.session import load_session, motions_from_session, save_session, session_from_motions, with_motion

BUDGET = 600.0  # never reached: every plan here is capped by iterations


@pytest.fixture(scope="module")
def smoothed(ws):
    return run(PlanRequest("M", "T", "explicit", "euclidean", BUDGET, seed=1, max_iterations=1500, restarts=1), ws,
               smooth=True)


def test_run_plans_smooths_and_retimes_one_record(ws, smoothed):
    assert smoothed.success and smoothed.smoothed and smoothed.label == "smoothed", smoothed.notes
    planned = smoothed.planned
    assert planned is not None and planned.success and not planned.smoothed and planned.trajectory is None
    assert smoothed.smoothing["status"] and smoothed.smoothing["iterations"] >= 0
    np.testing.assert_array_equal(smoothed.q, ws.explicit.configurations(smoothed.path))
    assert smoothed.lengths == induced_lengths(ws.explicit, smoothed.path)
    assert smoothed.trajectory is not None and smoothed.duration == smoothed.timings["duration"] > 0
    np.testing.assert_allclose(smoothed.trajectory.q[[0, -1]], ws.explicit.configurations(smoothed.path[[0, -1]]),
                               atol=1e-9)
    assert {"plan", "postprocess", "smooth", "retime"} <= set(smoothed.timings)
    assert smoothed.representation == "explicit" and smoothed.start == "M" and smoothed.goal == "T"


def test_a_failed_smoothing_keeps_the_planned_path_with_a_note(ws, monkeypatch):
    from workbench.smoothing import scp

    def refuse(*args, **kwargs):
        raise SmoothingError("refused on purpose")

    monkeypatch.setattr(scp, "smooth", refuse)
    m = run(PlanRequest("M", "T", "implicit", "euclidean", BUDGET, seed=0, max_iterations=800, restarts=1), ws,
            smooth=True)
    assert m.success and not m.smoothed and m.label == "planned"
    assert any("smoothing failed (refused on purpose)" in n for n in m.notes), m.notes
    assert m.trajectory is not None  # the planner's path was retimed instead


def _chord_instead_of_postprocessing(monkeypatch):
    """Post-processing replaced by the straight chord between the path's ends (M -> T: it collides)."""
    from workbench import motion

    monkeypatch.setattr(motion, "postprocess", lambda space, candidates, rng: candidates[0][[0, -1]])


def test_a_postprocessed_path_that_fails_the_recheck_falls_back_to_the_planners_path(ws, monkeypatch):
    from workbench.planning.verify import verify_path

    raw = plan(PlanRequest("M", "T", "explicit", "euclidean", BUDGET, seed=0, max_iterations=400, restarts=1,
                           postprocess=False), ws)
    _chord_instead_of_postprocessing(monkeypatch)
    m = plan(PlanRequest("M", "T", "explicit", "euclidean", BUDGET, seed=0, max_iterations=400, restarts=1), ws)
    assert not verify_path(ws.explicit, ws.collision, raw.path[[0, -1]]).valid  # the substitute is refused ...
    assert m.success and m.message == "solved"
    np.testing.assert_array_equal(m.path, raw.path)  # ... and the planner's own path, re-checked, returned
    assert m.verification.endswith("states ok") and verify_path(ws.explicit, ws.collision, m.path).valid
    assert any("failed the independent re-check" in n and "without post-processing" in n for n in m.notes), m.notes


def test_a_motion_whose_every_path_fails_the_recheck_is_invalid(ws, monkeypatch):
    from workbench import motion
    from workbench.planning.verify import PathCheck

    _chord_instead_of_postprocessing(monkeypatch)
    monkeypatch.setattr(motion, "verify_path", lambda manifold, collision, path: PathCheck(False, 1, 0.0, 0.0,
                                                                                           "refused on purpose"))
    m = plan(PlanRequest("M", "T", "explicit", "euclidean", BUDGET, seed=0, max_iterations=400, restarts=1), ws)
    assert not m.success and m.message == "invalid: refused on purpose" and not m.notes


def test_a_failed_plan_is_a_record_without_a_path(ws):
    m = run(PlanRequest("B", "T", "explicit", "euclidean", BUDGET, seed=0, max_iterations=3, restarts=1), ws,
            smooth=True)
    assert not m.success and "no path found" in m.message
    assert m.path.shape == (0, 8) and m.q.shape == (0, 14) and m.trajectory is None and m.iterations == 3


def test_retiming_refuses_a_trajectory_in_contact(ws):
    """The straight chord M->T in u collides: its retimed trajectory must be refused, not returned."""
    u0, u1 = (ws.explicit.chart(ws.scene.compartments[c].q) for c in "MT")
    U = u0 + np.linspace(0.0, 1.0, 30)[:, None] * (u1 - u0)
    Q = ws.explicit.configurations(U)
    assert not ws.contact.valid_batch(Q).all()
    chord = Motion(PlanRequest("M", "T"), True, "a colliding chord", U, Q)
    with pytest.raises(WorkbenchError, match="in contact or beyond a joint limit at t = "):
        retime_motion(ws, chord)


def test_sessions_save_and_restore_motion_records(ws, smoothed, tmp_path):
    session = session_from_motions([smoothed.planned, smoothed], ws.scene, "pair")
    loaded = load_session(save_session(session, tmp_path), scene=ws.scene)
    back = motions_from_session(loaded, ws)
    assert [m.label for m in back] == ["planned", "smoothed"] and [m.smoothed for m in back] == [False, True]
    for a, b in zip([smoothed.planned, smoothed], back, strict=True):
        np.testing.assert_array_equal(a.path, b.path)
        np.testing.assert_array_equal(a.q, b.q)
        assert a.lengths == b.lengths and (a.request.start, a.request.goal, a.metric) == (b.start, b.goal, b.metric)
    assert back[0].trajectory is None
    np.testing.assert_array_equal(back[1].trajectory.ddq, smoothed.trajectory.ddq)
    again = with_motion(loaded, replace(smoothed, label="smoothed", lengths={"euclidean": 1.0, "kinetic": 2.0}))
    assert [r.label for r in again.results] == ["planned", "smoothed"] and again.results[1].lengths["kinetic"] == 2.0


def test_an_implicit_record_restores_its_configurations_as_its_path(ws, tmp_path):
    m = plan(PlanRequest("M", "T", "implicit", "kinetic", BUDGET, seed=0, max_iterations=800, restarts=1), ws)
    assert m.success
    back = motions_from_session(load_session(save_session(session_from_motions([m], ws.scene, "imp"), tmp_path)), ws)
    np.testing.assert_array_equal(back[0].path, m.path)
    assert back[0].representation == "implicit" and back[0].metric == "kinetic"


def test_sessions_refuse_motions_between_poses(ws, smoothed):
    pose = ws.robot.book_pose(ws.scene.compartments["T"].q)
    custom = replace(smoothed.planned, request=replace(smoothed.request, goal=pose))
    with pytest.raises(SessionError, match="between named compartments"):
        session_from_motions([custom], ws.scene, "custom")
    with pytest.raises(SessionError, match="labels must be unique"):
        session_from_motions([smoothed, smoothed], ws.scene, "twice")


def test_warm_up_plans_once_per_representation(ws, monkeypatch):
    from workbench import motion

    seen = []
    real = motion.plan

    def counting(request, ws=None, progress=None, cancel=None):
        out = real(request, ws, progress, cancel)
        seen.append((request.representation, request.max_iterations, out.iterations))
        return out

    monkeypatch.setattr(motion, "plan", counting)
    motion.warm_up(ws)
    assert [(r, m) for r, m, _ in seen] == [("explicit", motion.WARMUP_ITERATIONS),
                                            ("implicit", motion.WARMUP_ITERATIONS)]
    assert all(0 < it <= motion.WARMUP_ITERATIONS for _, _, it in seen)  # each really ran the planner



def test_warm_up_samples_every_spaces_metric_bounds_at_the_default_seed(ws, monkeypatch):
    """After `warm_up` of a new workspace, the planning space of every representation and metric at the default seed
    takes the metric bounds sampled then (none are sampled on a plan's clock); another seed samples its own."""
    from workbench import motion
    from workbench.geometry.names import REPRESENTATIONS, metrics_for
    from workbench.planning import space as spaces
    from workbench.workspace import Workspace

    fresh = Workspace(ws.scene)
    motion.warm_up(fresh)
    sampled = []
    for cls in (spaces.ExplicitSpace, spaces.ImplicitSpace):
        monkeypatch.setattr(cls, "_metric_bounds", lambda self, rng, n, real=cls._metric_bounds:
                            sampled.append(type(self).__name__) or real(self, rng, n))
    for representation in REPRESENTATIONS:
        for metric in metrics_for(representation):
            spaces.make_space(fresh.geometry(representation, metric), fresh.collision, seed=PlanRequest.seed,
                              chart=fresh.explicit)
    assert sampled == []
    spaces.make_space(fresh.geometry("explicit", "kinetic"), fresh.collision, seed=PlanRequest.seed + 1)
    assert sampled == ["ExplicitSpace"]

WARM_PROCESS = """
import importlib, pkgutil, sys
import numba
import workbench.kernels as kernels
from workbench.motion import load_kernels, plan, warm_up
from workbench.planning.request import PlanRequest
from workbench.workspace import Workspace

ws = Workspace.load(None)
warm_up(ws) if sys.argv[1] == "warm_up" else None
dispatchers = {}
for info in pkgutil.iter_modules(kernels.__path__):
    module = importlib.import_module(f"workbench.kernels.{info.name}")
    dispatchers.update({f"{info.name}.{k}": v for k, v in vars(module).items()
                        if isinstance(v, numba.core.registry.CPUDispatcher)})
before = {k: len(d.signatures) for k, d in dispatchers.items()}
for representation, metric in (("explicit", "flat"), ("explicit", "euclidean"), ("explicit", "kinetic"),
                               ("implicit", "euclidean"), ("implicit", "kinetic")):
    motion = plan(PlanRequest("M", "T", representation, metric, 600.0, 0, max_iterations=400, restarts=2), ws)
    assert motion.success and motion.verification.endswith("states ok"), (representation, metric)
print(" ".join(sorted(k for k, d in dispatchers.items() if len(d.signatures) > before[k])))
"""


@pytest.mark.parametrize("prepare", ["warm_up", "nothing"])
def test_warm_up_loads_every_kernel_a_plan_calls(prepare):
    """After `warm_up`, whole plans (greedy phase, improvement, post-processing, verification) in every
    representation and metric load no compiled kernel: no numba dispatcher gains a signature, so none is loaded (or,
    in a fresh checkout, compiled) on a request's clock. Without it the same plans do load kernels (the check can
    fail). In a fresh process, since this one has loaded the kernels already."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", WARM_PROCESS, prepare], capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    gained = out.stdout.split()
    if prepare == "warm_up":
        assert gained == []
    else:
        assert "projection.midpoint_distances_batch" in gained and "objective.explicit_objective" in gained
