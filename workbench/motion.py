"""The pipeline: a `PlanRequest` in, one `Motion` record out.

plan (G-RRT* with restarts) -> post-process -> verify -> measure -> optionally smooth (SCP, under the request's
metric) -> verify -> measure -> retime (TOPP-RA). The CLI, the app's worker and the benchmark all call these
functions; sessions save the records they return. Pure data in, pure data out, so it runs in worker processes.
Every function asks the request's manifold, never branches on the representation's name.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from workbench.blas import one_blas_thread
from workbench.clearance import ClearanceModel
from workbench.collision import CollisionChecker
from workbench.errors import SmoothingError, WorkbenchError
from workbench.geometry.paths import dense_configurations, induced_lengths
from workbench.planning.grrt import GRRTStar, PlannerSettings, solve_with_restarts
from workbench.planning.path_objective import BUFFER, PathObjective
from workbench.planning.postprocess import SUBSTEP, postprocess
from workbench.planning.request import PlanRequest, endpoint_point
from workbench.planning.space import PlanningSpace, make_space
from workbench.planning.verify import PathCheck, verify_path
from workbench.timing import Trajectory, retime
from workbench.workspace import Workspace

TRAJECTORY_CHECK_STEP = 0.01  # rad: the largest joint motion between two trajectory samples the contact check takes
Progress = Callable[[dict], None]
Cancel = Callable[[], bool]


@dataclass(eq=False)
class Motion:
    """One motion from a request, whatever stage it reached.

    `path` (N, point_dim) planning points (chart parameters u (N, 8) explicit, configurations (N, 14) implicit),
    `q` (N, 14) its configurations (rad; empty when not `success`); `lengths` {measure: induced length} under the
    Euclidean (rad) and the kinetic-energy (sqrt(kg) m) metric; `cost` its induced length under the request's own
    metric (`raw_cost` before post-processing); `timings` seconds per stage ('plan', 'first_solution',
    'postprocess' (with verification and lengths), 'smooth', 'retime') and the trajectory's 'duration';
    `trajectory` the retimed motion at 1 kHz or None; `smoothed` whether the SCP smoother produced `path`, then
    `planned` is the planner's motion it started from and `smoothing` the smoother's report (status, QPs solved,
    scaled objective); `notes` sentences on what a stage could not do (smoothing
    rejected, retiming failed), `verification` the independent re-check's verdict; `history` the planner's
    (seconds, best cost) anytime curve."""

    request: PlanRequest
    success: bool
    message: str
    path: np.ndarray
    q: np.ndarray
    lengths: dict[str, float] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    label: str = "planned"
    cost: float = np.inf
    raw_cost: float = np.inf
    iterations: int = 0
    history: list[tuple[float, float]] = field(default_factory=list)
    verification: str = ""
    trajectory: Trajectory | None = None
    smoothed: bool = False
    planned: Motion | None = None
    smoothing: dict[str, object] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def start(self):
        return self.request.start

    @property
    def goal(self):
        return self.request.goal

    @property
    def representation(self) -> str:
        return self.request.representation

    @property
    def metric(self) -> str:
        return self.request.metric

    @property
    def first_solution_time(self) -> float:
        """Seconds to the planner's first solution (NaN when it found none)."""
        return float(self.timings.get("first_solution", np.nan))

    @property
    def planning_time(self) -> float:
        return float(self.timings.get("plan", 0.0))

    @property
    def postprocess_time(self) -> float:
        return float(self.timings.get("postprocess", 0.0))

    @property
    def duration(self) -> float | None:
        """The retimed motion's duration (s), or None without a trajectory."""
        return None if self.trajectory is None else float(self.trajectory.duration)


@one_blas_thread
def plan(request: PlanRequest, ws: Workspace | None = None, progress: Progress | None = None,
         cancel: Cancel | None = None) -> Motion:
    """Plan, post-process, verify and measure one request; the planner's Motion (no trajectory). PlanningError for
    an invalid start or goal; a Motion with `success` False when no (valid) path was found."""
    request.validate()
    ws = ws or Workspace.load(request.scene_path)
    geo = ws.geometry(request.representation, request.metric)
    manifold = geo.manifold
    space = make_space(geo, ws.collision, seed=request.seed, chart=ws.explicit)
    start = endpoint_point(ws, space, request.start, "start")
    goal = endpoint_point(ws, space, request.goal, "goal")
    rng = np.random.default_rng(request.seed)
    planner = GRRTStar(space, PlannerSettings(budget=request.budget))
    result = solve_with_restarts(planner, start, goal, rng, request.restarts, progress=progress, cancel=cancel,
                                 max_iterations=request.max_iterations)
    timings = {"plan": float(result.elapsed)}
    if np.isfinite(result.first_solution_time):
        timings["first_solution"] = float(result.first_solution_time)
    if not result.success:
        return Motion(request, False, result.message, np.empty((0, manifold.point_dim)), np.empty((0, 14)),
                      timings=timings, iterations=result.iterations, history=result.history)
    t0 = time.perf_counter()
    notes: list[str] = []
    if request.postprocess and not (cancel and cancel()):
        if progress:
            progress({"stage": "postprocess", "best_cost": result.cost, "iterations": result.iterations,
                      "elapsed": result.elapsed, "raw_q": result.configurations.tolist()})
        path, check, notes = postprocess_verified(space, ws.collision, result.candidates, result.path, rng)
    else:
        path, check = result.path, verify_path(manifold, ws.collision, result.path)
    Q = manifold.configurations(path)
    lengths = induced_lengths(manifold, path)
    timings["postprocess"] = time.perf_counter() - t0
    return Motion(request, check.valid, "solved" if check.valid else f"invalid: {check.failure}", path, Q, lengths,
                  timings, cost=geo.length(path), raw_cost=result.cost, iterations=result.iterations,
                  history=result.history, verification=check.failure or f"{check.states} states ok", notes=notes)


def postprocess_verified(space: PlanningSpace, collision: CollisionChecker, candidates: Sequence[np.ndarray],
                         raw: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, PathCheck, list[str]]:
    """Post-process the planner's `candidates` (paths (N_i, point_dim)) and re-check the result independently
    (`verify_path` against `collision`); when the post-processed path fails the re-check and the planner's own path
    `raw` passes it, `raw` instead. Returns the path, its re-check and the notes (one sentence when the fallback was
    taken)."""
    manifold = space.geometry.manifold
    path = postprocess(space, candidates, rng)
    check = verify_path(manifold, collision, path)
    if check.valid:
        return path, check, []
    raw_check = verify_path(manifold, collision, raw)
    if not raw_check.valid:
        return path, check, []
    return raw, raw_check, [f"the post-processed path failed the independent re-check ({check.failure}): the "
                            f"planner's path is returned without post-processing"]


@one_blas_thread
def smooth_motion(ws: Workspace, motion: Motion, objective: str | None = None) -> Motion:
    """The SCP-smoothed copy of a successful motion under `objective` (default: the request's metric), verified
    independently and measured; the new Motion's `planned` is `motion`, it has no trajectory yet. SmoothingError
    when the smoother's path fails the re-check (nothing of `motion` is changed)."""
    from workbench.smoothing.scp import smooth

    if not motion.success:
        raise SmoothingError(f"there is no path to smooth: {motion.message}")
    rep = motion.request.representation
    manifold = ws.manifold(rep)
    manifold.configurations(motion.path)  # ChartError for a path (e.g. a loaded one) outside the manifold's domain
    res = smooth(ws, rep, motion.path, objective or motion.request.metric)
    check = verify_path(manifold, ws.collision, res.path)
    if not check.valid:
        raise SmoothingError(f"the smoothed path fails the independent re-check ({check.failure}; smoother: "
                             f"{res.status}: {res.message})")
    return replace(motion, label="smoothed", path=res.path, q=manifold.configurations(res.path),
                   lengths=induced_lengths(manifold, res.path), timings={**motion.timings, "smooth": res.solve_time},
                   cost=ws.geometry(rep, objective or motion.request.metric).length(res.path),
                   message=f"smoothed ({res.status}: {res.message})", verification=f"{check.states} states ok",
                   trajectory=None, smoothed=True, planned=motion, notes=list(motion.notes),
                   smoothing={"status": res.status, "iterations": int(res.iterations),
                              "objective": float(res.objective)})


@one_blas_thread
def retime_motion(ws: Workspace, motion: Motion) -> Motion:
    """A copy of a successful motion with its TOPP-RA trajectory under the scene's joint limits, densified along the
    path's own local curves; WorkbenchError when retiming fails or the trajectory touches anything. The contact
    check takes every k-th sample, k as large as keeps every joint within TRAJECTORY_CHECK_STEP rad between checked
    samples (and the last sample)."""
    t0 = time.perf_counter()
    traj = retime(dense_configurations(ws.manifold(motion.request.representation), motion.path), ws.robot.limits)
    step = float(np.max(np.abs(np.diff(traj.q, axis=0)))) if len(traj.q) > 1 else 0.0
    stride = max(1, int(TRAJECTORY_CHECK_STEP / step)) if step > 0 else len(traj.q)
    idx = np.unique(np.r_[np.arange(0, len(traj.q), stride), len(traj.q) - 1])
    free = ws.contact.valid_batch(traj.q[idx])
    if not free.all():
        k = int(idx[np.argmin(free)])
        raise WorkbenchError(f"the retimed trajectory is in contact or beyond a joint limit at t = {traj.t[k]:.3f} s")
    return replace(motion, trajectory=traj, timings={**motion.timings, "retime": time.perf_counter() - t0,
                                                      "duration": float(traj.duration)})


WARMUP_ITERATIONS = 30  # a capped plan per representation loads the compiled kernels of the greedy phase


def warm_up(ws: Workspace) -> None:
    """Load the compiled kernels and the workspace's cached models in this process, off the clock of the first real
    request: one tiny capped plan per representation between the scene's first two compartments, its result
    dropped, every planning space's metric bounds at the default seed (`PlanRequest.seed`; the explicit chart's take
    ~26 ms, sampled once per workspace), then `load_kernels`. The first plan call in a process otherwise spends
    ~0.3-0.6 s loading numba's cache inside its budget (in a fresh checkout, tens of seconds compiling)."""
    from workbench.geometry.names import REPRESENTATIONS, metrics_for

    ws.collision, ws.explicit, ws.implicit  # noqa: B018 - build the cached models now
    a, b = list(ws.scene.compartments)[:2]
    for representation in REPRESENTATIONS:
        with contextlib.suppress(WorkbenchError):  # a warm-up only: the real request reports its own errors
            plan(PlanRequest(a, b, representation, "euclidean", 60.0, 0, postprocess=False,
                             max_iterations=WARMUP_ITERATIONS, restarts=1, scene_path=str(ws.scene.path)), ws)
        for metric in metrics_for(representation):
            make_space(ws.geometry(representation, metric), ws.collision, seed=PlanRequest.seed, chart=ws.explicit)
    load_kernels(ws)


def load_kernels(ws: Workspace) -> None:
    """Call once each, on two states at the scene's first resolved compartment, the compiled kernels that a plan
    reaches after the greedy phase (the improvement phase's iteration, its chart draws, distances and projections,
    post-processing's charts and edge lengths, projections, mass matrices, clearance rows, path objective and edge
    checks, the verification), with the argument kinds the pipeline passes, so that numba loads (or compiles) them
    now. The results are dropped."""
    from workbench.geometry.names import REPRESENTATIONS, metrics_for

    q = next((c.q for c in ws.scene.compartments.values() if c.q is not None), None)
    if q is None:
        return
    ex, im = ws.explicit, ws.implicit
    u = ex.chart(q)
    U = np.stack([u, u + 1e-3])
    Q, ok = ex.phi_batch(U)
    if not ok.all():
        return
    ex.phi_draws(U)
    ex.dphi_batch(Q)
    im.project(Q[1])
    im.project_batch(Q)
    im.constraint_batch(Q, jacobian=True)
    for representation in REPRESENTATIONS:
        for metric in metrics_for(representation):
            geometry = ws.geometry(representation, metric)
            X = U if geometry.explicit else Q  # the planning points: chart parameters or configurations
            geometry.pair_distances(X[:1], X[1:])
            geometry.distances(X[0], X[1:])
            geometry.chart_curve_costs(X[:1], X[1:], SUBSTEP, np.full(1, np.inf))  # post-processing's edge lengths
    ws.robot.mass_matrix_batch(Q)  # post-processing's metric matrices along a path (the kinetic-energy metric's)
    ws.collision.edge_valid(Q)
    ws.collision.uncertain_pairs(Q[0])  # the pairs coal decides for a state the spheres leave undecided
    clearance = ClearanceModel(ws.collision, check_distance=PathObjective.check_distance(ws.collision))
    clearance.witness_rows_batch(Q)
    clearance.penalty_batch(Q, [r.security_margin for r in ws.collision.geom_data.collisionRequests], BUFFER)
    for representation in REPRESENTATIONS:  # post-processing's L-BFGS objective, compiled per representation
        space = make_space(ws.geometry(representation, "euclidean"), ws.collision)
        anchor = np.stack([space.point_of(q) for q in (Q[0], Q[1], Q[0])])
        PathObjective(space, anchor, clearance).value_and_gradient(np.zeros((1, 8)))
        GRRTStar(space).load_kernels(anchor[0], anchor[1])  # the improvement phase's iteration
    state, joint = np.zeros(1, dtype=np.int64), np.ones(1, dtype=np.int64)  # a point on joint 1 at Q[0]
    clearance.point_rows(Q, state, joint, Q[:1, :3], np.array([[0.0, 0.0, 1.0]]))  # gradients: only near pairs


@one_blas_thread
def run(request: PlanRequest, ws: Workspace | None = None, smooth: bool = False, retime: bool = True,
        progress: Progress | None = None, cancel: Cancel | None = None) -> Motion:
    """The whole pipeline for one request: `plan`, then (with `smooth`) `smooth_motion`, then (with `retime`)
    `retime_motion`. A stage that fails after planning leaves a note and the previous stage's motion: a rejected
    smoothing keeps the planner's path, a failed retiming leaves no trajectory. Stops after any stage when
    `cancel()` is true."""
    ws = ws or Workspace.load(request.scene_path)
    motion = plan(request, ws, progress, cancel)
    stats = {"best_cost": motion.cost, "iterations": motion.iterations, "elapsed": motion.planning_time}
    if not motion.success or (cancel and cancel()):
        return motion
    if smooth:
        if progress:
            progress({"stage": "smoothing", **stats})
        try:
            motion = smooth_motion(ws, motion)
        except (WorkbenchError, ValueError, ArithmeticError) as exc:
            motion.notes.append(f"smoothing failed ({exc}); kept the planner's path")
    if not retime or (cancel and cancel()):
        return motion
    if progress:
        progress({"stage": "retiming", **stats})
    try:
        motion = retime_motion(ws, motion)
    except WorkbenchError as exc:
        motion.notes.append(f"retiming failed ({exc}); playback uses the geometric path")
    return motion
