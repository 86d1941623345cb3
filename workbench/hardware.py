"""Export a session's motion for the Franka interface, and validate sessions and exports from positions alone.

`export_session(session_json, out_dir)` writes into `out_dir`:

- `left.csv`, `right.csv`: one arm each, header `t,q0..q6,dq0..dq6,ddq0..ddq6` (q0 is joint 1), one row per 1 kHz
  sample: t (s) from 0 in steps of 1 ms, q (rad), dq (rad/s), ddq (rad/s²) of that arm's seven joints, printed so
  that they parse back to the same float64;
- `left.npz`, `right.npz`: the same arrays `t` (M,), `q`, `dq`, `ddq` (M, 7), float64 (`np.savez`, no pickles);
- `scene.toml`: the session's scene file, byte for byte, so that the export validates without the original;
- `validation.json`: the `ValidationReport` of the exported samples;
- `metadata.json`, written last: schema version, the source session (file, sha256, name, motion label, whether the
  motion was retimed here), the scene (name, sha256), problem, metric, representation, robot model, the limits used
  (seven per arm, both arms alike), rate, duration, sample count, and the sha256 of every other file.

The motion is the session's last retimed result. Without one, the last result's path is retimed first
(`timing.retime`, the scene's robot model's limits, default safety); the session file is not changed. dq and ddq
are the time-parameterized spline's analytic derivatives; the robot interface receives them, so validation checks
them against the positions' finite differences (`derivative_problems`). The
files are written as one atomic set (temporary files, fsync, renames with the metadata last, rollback on failure).
If `out_dir` already holds an export of another session, or files of ours that no readable metadata.json accounts
for, exporting is refused unless `force`; other files in `out_dir` are left alone.

`validate(path)` checks a session JSON (the motion as export would write it) or an export folder, computing
everything itself, against the robot model's limits (`robot.limits_for`; the FR3 also with its position-dependent
velocity envelope). At every 1 kHz sample, from differences of q over the 1 ms cycle, per arm: max |dq|/dq_max, max
|dq|/envelope(q) (FR3), max |ddq|/ddq_max, max |dddq|/dddq_max, the position excursion beyond the joint range (and
the margin when inside), at rest at the first and last sample (`timing.check`'s tolerances). Both arms: the grasp
drift |h_v| (mm) and |h_w| (degrees) of h(q) (`ImplicitManifold.constraint`) at every sample, against GRASP_MM and
GRASP_DEG; the clearance (`CollisionChecker.min_distance`, signed, m), which must stay positive (no contact: the
scene's collision margin is a planning buffer, which smoothing may spend down to contact), evaluated at the first
and last sample, every CLEARANCE_STRIDE samples (10 ms), and at every sample where some tracked point (joint
origins, both TCPs, the book's corners) has moved more than CLEARANCE_MOVE (5 mm) since the last evaluation. The
commanded dq and ddq against the central differences of q (DQ_TOLERANCE; DDQ_TOLERANCE_CYCLES x dddq_max x 1 ms),
and at rest at both ends. The first and last sample against the problem's start and goal compartment
configurations (ENDPOINT_TOLERANCE). All of it in a reference scene: the one the user names (`scene`), else the
scene file the motion was planned on (a session's scene path, hash-checked; an export's recorded source), never
only the copy under check; an export's scene.toml that differs from the reference is a violation. For an
export folder also: the time column is the 1 kHz grid, every file matches the sha256 in metadata.json, and each CSV
holds exactly its NPZ's numbers.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from workbench.errors import ExportError, WorkbenchError
from workbench.files import commit_files, read_bytes_capped
from workbench.robot import SIDES, BimanualPanda, JointLimits, VelocityEnvelope
from workbench.scene import MAX_SCENE_BYTES, Scene, load_scene
from workbench.session import MAX_JSON_BYTES as MAX_SESSION_BYTES
from workbench.session import MAX_SAMPLES, MotionResult, Session, load_session
from workbench.timing import TimingReport, Trajectory, check, retime
from workbench.workspace import Workspace, check_scene

SCHEMA_VERSION = 1
KIND = "workbench-export"
RATE_HZ = 1000.0
DT = 1.0 / RATE_HZ
ARM_FILES = tuple(f"{side}.{ext}" for side in SIDES for ext in ("csv", "npz"))
EXPORT_FILES = (*ARM_FILES, "scene.toml", "validation.json", "metadata.json")
ARM_CSV_HEADER = ",".join(["t"] + [f"{p}{i}" for p in ("q", "dq", "ddq") for i in range(7)])
ARM_FIELDS = ("t", "q", "dq", "ddq")
GRASP_MM = 1.0  # grasp drift tolerance: translation of h(q), mm
GRASP_DEG = 0.2  # and its rotation, degrees
CLEARANCE_STRIDE = 10  # samples between clearance evaluations (10 ms at 1 kHz) ...
CLEARANCE_MOVE = 0.005  # ... or sooner, once a tracked point has moved this far (m)
GRID_TOLERANCE = 1e-9  # s: how far a sample time may be from k * 1 ms
DQ_TOLERANCE = 0.005  # rad/s: |dq - central difference of q|; the bound is dddq_max dt^2 / 6 = 1.25e-3 at 7,500 rad/s^3
DDQ_TOLERANCE_CYCLES = 0.5  # |ddq - second difference of q| <= this x dddq_max x 1 ms (the bound is 1/3 of it)
ENDPOINT_TOLERANCE = 1e-5  # rad: first (last) sample vs the start (goal) compartment's stored configuration
MAX_METADATA_BYTES = 1_000_000
MAX_ARM_CSV_BYTES = 500 * MAX_SAMPLES  # a row of 22 shortest-repr float64s stays below 500 bytes


@dataclass(frozen=True)
class ArmValidation:
    """One arm's limit checks: `timing` is `timing.check` of its samples against its seven joints' limits, on the
    1 ms cycle (joint indices 0-6 there are joints 1-7); `position_margin` (rad) is the least distance of any joint
    to the end of its range, negative when beyond it."""

    timing: TimingReport
    position_margin: float


@dataclass(frozen=True)
class ValidationReport:
    """What `validate` found. `violations` lists every violated check in plain words; empty means valid.

    `samples` (M) and `duration` ((M - 1) ms, s) of the motion; per arm ("left", "right") an ArmValidation; the
    largest grasp drift, translation `grasp_mm` (mm) at `grasp_mm_at` (s) and rotation `grasp_deg` (degrees) at
    `grasp_deg_at` (s); the least `clearance` (m, signed) at `clearance_at` (s) over `clearance_evaluations`
    evaluated samples; the `tolerances` used (grasp mm and degrees, the clearance margin in m).
    """

    source: str
    robot_model: str
    samples: int
    duration: float
    arms: dict[str, ArmValidation]
    grasp_mm: float
    grasp_mm_at: float
    grasp_deg: float
    grasp_deg_at: float
    clearance: float
    clearance_at: float
    clearance_evaluations: int
    tolerances: dict[str, float]
    dq_error: float | None = None
    ddq_error: float | None = None
    start_error: float | None = None
    goal_error: float | None = None
    problem: str | None = None
    scene: str | None = None
    scene_sha256: str | None = None
    violations: tuple[str, ...] = field(default=())

    @property
    def ok(self) -> bool:
        """True when no check is violated."""
        return not self.violations

    def to_dict(self) -> dict[str, Any]:
        """The report as JSON-ready data (validation.json); a non-finite number (a ratio to a zero limit) becomes
        the string "inf", "-inf" or "nan"."""
        data = _finite(dataclasses.asdict(self))
        data["ok"] = self.ok
        return data

    def table(self) -> str:
        """A short human-readable table of the checks, then the violations."""
        arms = [self.arms[s] for s in SIDES]

        def row(name: str, values: list[str], limit: str) -> str:
            return f"{name:<34}" + "".join(f"{v:>12}" for v in values) + f"   {limit}"

        lines = [f"{self.source}: {self.robot_model}, {self.samples} samples, {self.duration:.3f} s at 1 kHz: "
                 + ("OK" if self.ok else f"{len(self.violations)} violation(s)")]
        if self.scene is not None:
            lines.append(f"checked in scene {self.scene} (sha256 {(self.scene_sha256 or '?')[:12]}...)"
                         + (f", problem {self.problem}" if self.problem else ""))
        lines += [row("per arm", list(SIDES), "limit"),
                 row("velocity |dq| / dq_max", [f"{a.timing.vel_ratio:.3f}" for a in arms], "<= 1")]
        if self.robot_model == "fr3":
            lines.append(row("velocity |dq| / envelope(q)", [f"{a.timing.envelope_ratio:.3f}" for a in arms],
                             "<= 1"))
        lines += [row("acceleration |ddq| / ddq_max", [f"{a.timing.acc_ratio:.3f}" for a in arms], "<= 1"),
                  row("jerk |dddq| / dddq_max", [f"{a.timing.jerk_ratio:.3f}" for a in arms], "<= 1"),
                  row("position margin (rad)", [f"{a.position_margin:.4f}" for a in arms], ">= 0"),
                  row("at rest at start / end",
                      [f"{_yes(a.timing.starts_at_rest)}/{_yes(a.timing.ends_at_rest)}" for a in arms], "yes/yes"),
                  "both arms",
                  row("grasp drift (mm)", [f"{self.grasp_mm:.3f}", ""], f"<= {self.tolerances['grasp_mm']:g}"),
                  row("grasp drift (degrees)", [f"{self.grasp_deg:.4f}", ""], f"<= {self.tolerances['grasp_deg']:g}"),
                  row("clearance (mm)", [f"{self.clearance * 1e3:.2f}", ""],
                      f">= {self.tolerances['clearance_margin_m'] * 1e3:g}  ({self.clearance_evaluations} samples "
                      f"evaluated)")]
        if self.dq_error is not None:
            lines += [row("dq vs differences of q (rad/s)", [f"{self.dq_error:.2e}", ""],
                          f"<= {self.tolerances['dq']:g}"),
                      row("ddq vs differences of q (rad/s^2)", [f"{self.ddq_error:.2e}", ""],
                          "<= 0.5 x dddq_max x 1 ms")]
        if self.start_error is not None:
            lines.append(row("start / goal offset (rad)", [f"{self.start_error:.1e}", f"{self.goal_error:.1e}"],
                             f"<= {self.tolerances['endpoint_rad']:g}"))
        lines += [f"violation: {v}" for v in self.violations]
        return "\n".join(lines)


def _yes(flag: bool) -> str:
    return "yes" if flag else "no"


def _finite(value: Any) -> Any:
    """`value` (nested dicts, lists, numbers) with every non-finite float replaced by its name as a string."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return str(value)
    return value


# --------------------------------------------------------------------------------------------------- validation


def validate(path: str | os.PathLike[str], grasp_mm: float = GRASP_MM, grasp_deg: float = GRASP_DEG,
             scene: str | os.PathLike[str] | None = None) -> ValidationReport:
    """Validate a session JSON or an export folder (or its metadata.json); see the module docstring.

    `scene`: the scene the robots stand in, to check against; default the scene file the motion was planned on
    (the session's scene path, or the `scene.source` an export's metadata records). A bundled scene.toml or a
    session scene hash that differs from it is a violation; the samples are checked in `scene` all the same.

    Raises ExportError (or SessionError, SceneError) when the input cannot be read or trusted enough to check: a
    missing or malformed file, a scene that changed since the session was saved (without `scene`), a scene file
    that cannot be found, arms of different lengths.
    """
    path = Path(path)
    folder = path if path.is_dir() else path.parent if path.name == "metadata.json" else None
    if folder is not None:
        return _validate_export(folder, grasp_mm, grasp_deg, scene)
    problems: list[str] = []
    if scene is None:
        session, ref, result, retimed = _load_motion(path)
    else:
        session, _, result, retimed = _load_motion(path, with_scene=False)
        ref = load_scene(scene)
        if (actual := ref.content_hash()) != session.scene_hash:
            problems.append(f"the session was planned on another scene: {session.scene_path} (sha256 "
                            f"{session.scene_hash[:12]}...), checked here in {ref.path} (sha256 {actual[:12]}...)")
    ws = Workspace(ref)
    check_scene(ws)
    t, q, dq, ddq = _motion_arrays(result, ws, retimed)
    return check_samples(t, q, ws, str(path), tuple(problems), grasp_mm=grasp_mm, grasp_deg=grasp_deg, dq=dq,
                         ddq=ddq, problem=(session.start, session.goal))


def check_samples(t: np.ndarray, q: np.ndarray, ws: Workspace, source: str, problems: tuple[str, ...] = (),
                  grasp_mm: float = GRASP_MM, grasp_deg: float = GRASP_DEG, dq: np.ndarray | None = None,
                  ddq: np.ndarray | None = None, problem: tuple[object, object] | None = None) -> ValidationReport:
    """Validate a bimanual motion sampled at 1 kHz: t (M,) s, q (M, 14) rad (left arm 0-6, right 7-13), in the
    scene of `ws` for its robot model. `problems` are violations found before (file checks), listed first.

    With `dq`, `ddq` (M, 14): the commanded velocities and accelerations, which the robot interface receives, must
    agree with the positions' central differences (`derivative_problems`). With `problem` (start, goal): the first
    and last samples must be the scene's start and goal compartment configurations within ENDPOINT_TOLERANCE."""
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != 14 or t.shape != (q.shape[0],) or q.shape[0] < 4:
        raise ExportError(f"{source}: expected t (M,) and q (M, 14) with M >= 4, got {t.shape} and {q.shape}")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t))):
        raise ExportError(f"{source}: the samples contain NaN or infinity")
    robot = ws.robot
    limits = robot.limits
    violations = list(problems) + _grid_problems(t)
    dq_error = ddq_error = start_error = goal_error = None
    if dq is not None or ddq is not None:
        if dq is None or ddq is None:
            raise ExportError(f"{source}: dq and ddq go together")
        dq, ddq = np.asarray(dq, dtype=float), np.asarray(ddq, dtype=float)
        if dq.shape != q.shape or ddq.shape != q.shape:
            raise ExportError(f"{source}: dq {dq.shape} and ddq {ddq.shape} must have the shape of q {q.shape}")
        dq_error, ddq_error, found = derivative_problems(q, dq, ddq, limits)
        violations += found
    problem_name = None
    if problem is not None:
        start_error, goal_error, found = _endpoint_problems(q, ws.scene, problem)
        violations += found
        problem_name = f"{problem[0]}->{problem[1]}"
    nominal = np.arange(len(t)) * DT  # libfranka takes one sample per 1 ms cycle, whatever the t column says
    arms = {}
    for a, side in enumerate(SIDES):
        cols = slice(7 * a, 7 * a + 7)
        arm_limits = _arm_limits(limits, cols)
        unused = np.zeros_like(q[:, cols])  # check() reads positions only
        report = check(Trajectory(nominal, q[:, cols], unused, unused, float(nominal[-1])), arm_limits)
        margin = float(np.min(np.minimum(q[:, cols] - arm_limits.q_lo, arm_limits.q_hi - q[:, cols])))
        arms[side] = ArmValidation(report, margin)
        violations += _arm_violations(side, report, arm_limits)
    drift_mm, drift_deg, clearance, clearance_at, evaluations = _along_motion(q, ws)
    k_mm, k_deg = int(np.argmax(drift_mm)), int(np.argmax(drift_deg))
    margin = 0.0  # true contact; the scene's margin is the planners' buffer
    if drift_mm[k_mm] > grasp_mm:
        violations.append(f"grasp drift: the hands move {drift_mm[k_mm]:.3f} mm apart from the grasp (tolerance "
                          f"{grasp_mm:g} mm) at t = {k_mm * DT:.3f} s")
    if drift_deg[k_deg] > grasp_deg:
        violations.append(f"grasp drift: the hands turn {drift_deg[k_deg]:.3f} degrees from the grasp (tolerance "
                          f"{grasp_deg:g} degrees) at t = {k_deg * DT:.3f} s")
    if clearance < margin:
        violations.append(f"collision: signed clearance {clearance * 1e3:.2f} mm (contact) at t = {clearance_at:.3f} s")
    return ValidationReport(
        source=source, robot_model=robot.scene.robot_model, samples=len(t), duration=float(nominal[-1]), arms=arms,
        grasp_mm=float(drift_mm[k_mm]), grasp_mm_at=k_mm * DT, grasp_deg=float(drift_deg[k_deg]),
        grasp_deg_at=k_deg * DT, clearance=clearance, clearance_at=clearance_at,
        clearance_evaluations=evaluations,
        tolerances={"grasp_mm": grasp_mm, "grasp_deg": grasp_deg, "clearance_margin_m": margin,
                    "dq": DQ_TOLERANCE, "ddq_cycles": DDQ_TOLERANCE_CYCLES, "endpoint_rad": ENDPOINT_TOLERANCE},
        dq_error=dq_error, ddq_error=ddq_error, start_error=start_error, goal_error=goal_error,
        problem=problem_name, scene=str(ws.scene.path), scene_sha256=_sha256_of(ws.scene.path),
        violations=tuple(violations),
    )


def _sha256_of(path: Path) -> str | None:
    try:
        return hashlib.sha256(read_bytes_capped(path, MAX_SCENE_BYTES, "scene")).hexdigest()
    except WorkbenchError:
        return None


def derivative_problems(q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
                        limits: JointLimits) -> tuple[float, float, list[str]]:
    """(max |dq - Dq| rad/s, max |ddq - D2q| rad/s^2, violations) for samples q, dq, ddq (M, 14) on the 1 ms cycle.

    Inside, Dq = (q[k+1] - q[k-1]) / 2 dt and D2q = (q[k+1] - 2 q[k] + q[k-1]) / dt^2: for a motion whose jerk stays
    within dddq_max they differ from the true dq, ddq by at most dddq_max dt^2 / 6 and dddq_max dt / 3, so
    DQ_TOLERANCE (rad/s) and DDQ_TOLERANCE_CYCLES x dddq_max x dt (per joint) leave room for rounding only. At the
    first and last sample (rest) dq and ddq must be at rest: |dq| <= 1e-3 rad/s, |ddq| <= 1 rad/s^2."""
    ddq_tol = DDQ_TOLERANCE_CYCLES * limits.dddq_max * DT
    e_dq = np.abs((q[2:] - q[:-2]) / (2 * DT) - dq[1:-1])
    e_ddq = np.abs((q[2:] - 2 * q[1:-1] + q[:-2]) / DT**2 - ddq[1:-1])
    out = []
    for what, err, tol, unit in (("dq", e_dq, np.full(14, DQ_TOLERANCE), "rad/s"),
                                 ("ddq", e_ddq, ddq_tol, "rad/s^2")):
        ratio = err / tol
        k, j = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
        if ratio[k, j] > 1.0 or not np.all(np.isfinite(err)):
            side, joint = SIDES[j // 7], j % 7 + 1
            out.append(f"{what} column of the {side} arm disagrees with the positions: joint {joint} at t = "
                       f"{(k + 1) * DT:.3f} s differs by {err[k, j]:.4g} {unit} from the finite difference of q "
                       f"(tolerance {tol[j]:g} {unit}); the robot would be commanded a velocity/acceleration its "
                       "positions do not follow")
    for name, k in (("first", 0), ("last", -1)):
        if np.max(np.abs(dq[k])) > 1e-3 or np.max(np.abs(ddq[k])) > 1.0:
            out.append(f"the {name} sample commands dq up to {np.max(np.abs(dq[k])):.4g} rad/s and ddq up to "
                       f"{np.max(np.abs(ddq[k])):.4g} rad/s^2; a motion starts and ends at rest (<= 1e-3 rad/s, "
                       "<= 1 rad/s^2)")
    return float(e_dq.max()), float(e_ddq.max()), out


def _endpoint_problems(q: np.ndarray, scene: Scene, problem: tuple[object, object]) -> tuple[
        float | None, float | None, list[str]]:
    """(start offset rad, goal offset rad, violations): q[0] and q[-1] against the problem's compartments."""
    start, goal = problem
    names = list(scene.compartments)
    if start not in names or goal not in names or start == goal:
        return None, None, [f"the problem {start!r}->{goal!r} is not two different compartments of "
                            f"{', '.join(names)}: the motion's end points cannot be checked"]
    out, errors = [], []
    for what, name, qk in (("starts", start, q[0]), ("ends", goal, q[-1])):
        target = scene.compartments[name].q
        if target is None:
            out.append(f"compartment {name} of {scene.path} has no resolved configuration: run `workbench scene "
                       "resolve`")
            errors.append(None)
            continue
        err = float(np.max(np.abs(qk - target)))
        errors.append(err)
        if err > ENDPOINT_TOLERANCE:
            j = int(np.argmax(np.abs(qk - target)))
            out.append(f"the motion {what} {err:.4g} rad away from compartment {name}'s configuration ({SIDES[j // 7]} "
                       f"arm, joint {j % 7 + 1}; tolerance {ENDPOINT_TOLERANCE:g} rad): it is not the {start}->{goal} "
                       "motion it claims to be")
    return errors[0], errors[1], out


def _grid_problems(t: np.ndarray) -> list[str]:
    """A violation when t (M,) s is not 0, 1 ms, 2 ms, ... (libfranka streams one sample per 1 ms cycle)."""
    error = np.abs(t - np.arange(len(t)) * DT)
    if error.max() <= GRID_TOLERANCE:
        return []
    k = int(np.argmax(error))
    steps = np.diff(t) * 1e3
    return [f"sample times are not the 1 kHz grid: t[{k}] = {t[k]:.6f} s instead of {k * DT:.6f} s (steps from "
            f"{steps.min():.4f} to {steps.max():.4f} ms); libfranka takes one sample per 1 ms cycle"]


def _arm_limits(limits: JointLimits, cols: slice) -> JointLimits:
    """The limits of one arm's joints `cols` (7,), envelope included."""
    envelope = limits.velocity_envelope
    if envelope is not None:
        envelope = VelocityEnvelope(**{f.name: getattr(envelope, f.name)[cols] for f in
                                       dataclasses.fields(envelope) if f.name != "tolerance"},
                                    tolerance=envelope.tolerance)
    arrays = {f.name: getattr(limits, f.name)[cols] for f in dataclasses.fields(limits)
              if f.name != "velocity_envelope"}
    return JointLimits(**arrays, velocity_envelope=envelope)


def _arm_violations(side: str, r: TimingReport, lim: JointLimits) -> list[str]:
    """One plain sentence per violated limit of one arm (joints numbered 1-7 as on the robot)."""
    out = []
    for name, ratio, (j, t), limit, unit in (
        ("velocity", r.vel_ratio, r.vel_at, lim.dq_max, "rad/s"),
        ("acceleration", r.acc_ratio, r.acc_at, lim.ddq_max, "rad/s^2"),
        ("jerk", r.jerk_ratio, r.jerk_at, lim.dddq_max, "rad/s^3"),
    ):
        if ratio > 1.0:
            out.append(f"{side} arm joint {j + 1}: {name} reaches {ratio:.3f} x its limit {limit[j]:g} {unit} "
                       f"at t = {t:.3f} s")
    if r.envelope_ratio > 1.0:
        j, t = r.envelope_at
        out.append(f"{side} arm joint {j + 1}: velocity reaches {r.envelope_ratio:.3f} x the position-dependent "
                   f"limit (the FR3's velocity envelope near the end of the joint's range) at t = {t:.3f} s")
    if r.position_violation > 0.0:
        j, t = r.position_at
        out.append(f"{side} arm joint {j + 1}: position {r.position_violation:.4g} rad beyond its range "
                   f"[{lim.q_lo[j]:g}, {lim.q_hi[j]:g}] at t = {t:.3f} s")
    out += [f"{side} arm does not {what} at rest (first differences: |dq| <= 0.001 rad/s, |ddq| <= 1 rad/s^2)"
            for what, flag in (("start", r.starts_at_rest), ("end", r.ends_at_rest)) if not flag]
    return out


def _along_motion(q: np.ndarray, ws: Workspace) -> tuple[np.ndarray, np.ndarray, float, float, int]:
    """Grasp drift at every sample of q (M, 14): translation (M,) mm and rotation (M,) degrees of h(q); and the
    least clearance (m), its time (s) and the number of samples where it was evaluated (module docstring)."""
    robot = ws.robot
    half = ws.scene.book_size / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    drift_mm, drift_deg = np.empty(len(q)), np.empty(len(q))
    clearance, clearance_at, evaluations = np.inf, 0.0, 0
    last_points, last_k = None, -CLEARANCE_STRIDE
    for k, qk in enumerate(q):
        h = ws.implicit.constraint(qk)
        drift_mm[k] = 1e3 * float(np.linalg.norm(h[:3]))
        drift_deg[k] = float(np.degrees(np.linalg.norm(h[3:])))
        points = _tracked_points(robot, qk, corners)
        moved = np.inf if last_points is None else float(np.max(np.linalg.norm(points - last_points, axis=1)))
        if k - last_k >= CLEARANCE_STRIDE or moved > CLEARANCE_MOVE or k == len(q) - 1:
            d = ws.collision.min_distance(qk)
            evaluations += 1
            if d < clearance:
                clearance, clearance_at = d, k * DT
            last_points, last_k = points, k
    return drift_mm, drift_deg, float(clearance), clearance_at, evaluations


def _tracked_points(robot: BimanualPanda, q: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """World positions (K, 3), m, at q (14,) of every joint origin, both TCPs and the book's corners (8, 3) given
    in the book frame."""
    pin.forwardKinematics(robot.model, robot.data, q)
    joints = [robot.data.oMi[i].translation for i in range(1, robot.model.njoints)]
    tcps = [pin.updateFramePlacement(robot.model, robot.data, robot.tcp_frame[s]).translation for s in SIDES]
    book = pin.updateFramePlacement(robot.model, robot.data, robot.book_frame)
    return np.vstack([joints, tcps, corners @ book.rotation.T + book.translation])


# --------------------------------------------------------------------------------------------------- sources


def _load_motion(session_json: Path, with_scene: bool = True) -> tuple[Session, Scene | None, MotionResult, bool]:
    """The session, its scene (checked against the session's scene hash; None without `with_scene`), the motion to
    export, and whether that motion still has to be retimed (no result has a trajectory)."""
    session = load_session(session_json)
    if not session.results:
        raise ExportError(f"{session_json}: the session has no motion to export")
    timed = [r for r in session.results if r.has_trajectory]
    if not with_scene:
        return session, None, (timed or session.results)[-1], not timed
    scene = load_scene(_scene_path(session, session_json))
    if scene.content_hash() != session.scene_hash:
        raise ExportError(f"{session_json}: the scene changed since the session was saved: {scene.path} has sha256 "
                          f"{scene.content_hash()[:12]}..., the session was planned on {session.scene_hash[:12]}...; "
                          "plan again, or name the scene to check against (workbench --scene FILE validate ...)")
    return session, scene, (timed or session.results)[-1], not timed


def _scene_path(session: Session, session_json: Path) -> Path:
    """The session's scene file: its path as recorded, else relative to the session's folder."""
    recorded = Path(session.scene_path)
    candidates = [recorded] if recorded.is_absolute() else [recorded, session_json.parent / recorded]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise ExportError(f"{session_json}: scene file {session.scene_path} not found (also looked in "
                      f"{session_json.parent}); run from the folder the session was planned in")


def _motion_arrays(result: MotionResult, ws: Workspace, retimed: bool) -> tuple[np.ndarray, ...]:
    """(t (M,) s, q, dq, ddq (M, 14) rad, rad/s, rad/s^2) of the motion: its stored trajectory, or with `retimed`
    its path, densified along its own local curves, retimed at 1 kHz now (`timing.retime`, default safety)."""
    if retimed:
        from workbench.geometry.paths import dense_configurations

        manifold = ws.explicit if result.u is not None else ws.implicit  # chart parameters were stored, or not
        path = manifold.path_from_stored(result.q, result.u)
        traj = retime(dense_configurations(manifold, path), ws.robot.limits, rate_hz=RATE_HZ)
        return traj.t, traj.q, traj.dq, traj.ddq
    return result.trajectory_t, result.trajectory_q, result.trajectory_dq, result.trajectory_ddq


# --------------------------------------------------------------------------------------------------- export


def export_session(session_json: str | os.PathLike[str], out_dir: str | os.PathLike[str],
                   force: bool = False) -> Path:
    """Export the session's motion into `out_dir` (created if missing); return `out_dir`. See the module docstring.

    Raises ExportError when the session has no motion, its stored trajectory is not on the 1 kHz grid, its scene
    is missing or changed, or `out_dir` holds another session's export (unless `force`); TimingError when the path
    cannot be retimed; SessionError for an unreadable session.
    """
    return _export(Path(session_json), Path(out_dir), force)[0]


def _export(json_path: Path, out: Path, force: bool) -> tuple[Path, ValidationReport]:
    """`export_session`, also returning the report written to validation.json."""
    session_bytes = _read(json_path, "session", MAX_SESSION_BYTES)
    session, scene, result, retimed = _load_motion(json_path)
    ws = Workspace(scene)
    check_scene(ws)
    limits = ws.robot.limits
    t, q, dq, ddq = _motion_arrays(result, ws, retimed)
    if problems := _grid_problems(t):
        raise ExportError(f"{json_path}: motion {result.label!r}: {problems[0]}; retime it at rate_hz=1000")
    identity = {"name": session.name, "file": str(json_path.resolve()),
                "sha256": hashlib.sha256(session_bytes).hexdigest(), "motion": result.label, "retimed": retimed}
    _check_target(out, identity, force)
    report = check_samples(t, q, ws, str(out), dq=dq, ddq=ddq, problem=(session.start, session.goal))
    files: dict[str, bytes] = {}
    for a, side in enumerate(SIDES):
        cols = slice(7 * a, 7 * a + 7)
        arm = {"t": t, "q": q[:, cols], "dq": dq[:, cols], "ddq": ddq[:, cols]}
        files[f"{side}.csv"] = _arm_csv(arm)
        files[f"{side}.npz"] = _arm_npz(arm)
    files["scene.toml"] = read_bytes_capped(scene.path, MAX_SCENE_BYTES, "scene", ExportError)
    files["validation.json"] = _json_bytes({"schema_version": SCHEMA_VERSION, **report.to_dict()})
    metadata = {
        "schema_version": SCHEMA_VERSION,
        "kind": KIND,
        "session": identity,
        "scene": {"name": scene.name, "file": "scene.toml", "source": str(scene.path),
                  "sha256": hashlib.sha256(files["scene.toml"]).hexdigest()},
        "problem": {"start": session.start, "goal": session.goal},
        "metric": session.metric,
        "representation": session.representation,
        "robot_model": scene.robot_model,
        "limits": _limits_dict(limits),
        "rate_hz": RATE_HZ,
        "duration": float((len(t) - 1) * DT),
        "samples": len(t),
        "columns": {"csv": ARM_CSV_HEADER, "units": {"t": "s", "q": "rad", "dq": "rad/s", "ddq": "rad/s^2"},
                    "joints": "q0..q6 are the arm's joints 1-7; left.* is the left arm (q 0-6 of the session), "
                              "right.* the right arm (q 7-13)"},
        "validation": {"file": "validation.json", "ok": report.ok, "violations": len(report.violations)},
        "files": {name: hashlib.sha256(data).hexdigest() for name, data in files.items()},
    }
    files["metadata.json"] = _json_bytes(metadata)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ExportError(f"cannot create export folder {out}: {exc.strerror or exc}") from exc
    commit_files([(out / name, files[name]) for name in EXPORT_FILES], f"export {out}", ExportError)
    return out, report


def _check_target(out: Path, identity: dict[str, Any], force: bool) -> None:
    """Refuse to overwrite another session's export in `out` unless `force` (same session and motion: fine)."""
    if out.exists() and not out.is_dir():
        raise ExportError(f"{out} exists and is not a folder")
    present = [name for name in EXPORT_FILES if (out / name).exists()]
    if not present or force:
        return
    try:
        source = _read_metadata(out)["session"]
        same = source["sha256"] == identity["sha256"] and source["motion"] == identity["motion"]
    except (ExportError, KeyError, TypeError):
        raise ExportError(f"{out} already holds {', '.join(present)}, from no export this workbench can identify; "
                          f"choose another folder, or force (--force) to overwrite them") from None
    if not same:
        raise ExportError(f"{out} holds the export of another session: {source.get('name')!r} "
                          f"({source.get('file')}), motion {source.get('motion')!r}; choose another folder, or "
                          f"force (--force) to overwrite it")


def _arm_csv(arm: dict[str, np.ndarray]) -> bytes:
    """CSV bytes of one arm: ARM_CSV_HEADER, then one row per sample; `repr` prints the shortest exact decimal."""
    data = np.column_stack([arm["t"], arm["q"], arm["dq"], arm["ddq"]])
    return ("\n".join([ARM_CSV_HEADER, *(",".join(map(repr, row)) for row in data.tolist())]) + "\n").encode("ascii")


def _arm_npz(arm: dict[str, np.ndarray]) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **{k: np.ascontiguousarray(arm[k], dtype=np.float64) for k in ARM_FIELDS})
    return buffer.getvalue()


def _json_bytes(data: dict[str, Any]) -> bytes:
    return (json.dumps(data, indent=2, allow_nan=False) + "\n").encode("utf-8")


def _limits_dict(limits: JointLimits) -> dict[str, Any]:
    """The limits of one arm (both arms alike) as JSON: 7-vectors in rad, rad/s, rad/s^2, rad/s^3, N m."""
    out: dict[str, Any] = {f.name: getattr(limits, f.name)[:7].tolist() for f in dataclasses.fields(limits)
                           if f.name != "velocity_envelope"}
    envelope = limits.velocity_envelope
    out["velocity_envelope"] = None if envelope is None else {
        **{f.name: getattr(envelope, f.name)[:7].tolist() for f in dataclasses.fields(envelope)
           if f.name != "tolerance"},
        "tolerance": envelope.tolerance,
        "law": "upper = max(0, min(v_max, max(0, sqrt(2 deceleration (q_hi - q)) - v_offset)) - tolerance), "
               "lower the mirror image (libfranka >= 0.10, as ported from franka_sim 1.1.7 limits/tables.py)",
    }
    return out


# --------------------------------------------------------------------------------------------------- reading


def _read(path: Path, what: str, limit: int = MAX_METADATA_BYTES) -> bytes:
    """The bytes of a regular file of at most `limit` bytes (`files.read_bytes_capped`), else ExportError."""
    return read_bytes_capped(path, limit, what, ExportError)


def _read_metadata(folder: Path) -> dict[str, Any]:
    """metadata.json of an export folder, with its kind and schema version checked."""
    path = folder / "metadata.json"
    try:
        meta = json.loads(_read(path, "metadata").decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise ExportError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("kind") != KIND:
        raise ExportError(f"{path}: not a workbench export's metadata (kind {KIND!r} missing)")
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise ExportError(f"{path}: this workbench reads export schema version {SCHEMA_VERSION}, got "
                          f"{meta.get('schema_version')!r}")
    return meta


def _read_arm_npz(path: Path) -> dict[str, np.ndarray]:
    """t (M,), q, dq, ddq (M, 7) float64 from an arm's NPZ, refusing anything else (pickles included)."""
    raw = _read(path, "NPZ", MAX_ARM_CSV_BYTES)
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
            if sorted(npz.files) != sorted(ARM_FIELDS):
                raise ExportError(f"{path}: expected arrays {', '.join(ARM_FIELDS)}, got {', '.join(npz.files)}")
            arm = {k: npz[k] for k in ARM_FIELDS}
    except ExportError:
        raise
    except Exception as exc:  # a corrupt archive can make zipfile or numpy raise almost anything
        raise ExportError(f"{path}: corrupt NPZ ({type(exc).__name__}: {exc})") from None
    m = arm["t"].shape[0] if arm["t"].ndim == 1 else -1
    for k, a in arm.items():
        if a.dtype != np.float64 or a.shape != ((m,) if k == "t" else (m, 7)) or not 4 <= m <= MAX_SAMPLES:
            raise ExportError(f"{path}: array {k} has dtype {a.dtype} and shape {a.shape}; expected float64 "
                              f"{'(M,)' if k == 't' else '(M, 7)'} with 4 <= M <= {MAX_SAMPLES}, M as for t")
    return arm


def _read_arm_csv(path: Path) -> np.ndarray:
    """The (M, 22) numbers of an arm's CSV (header checked)."""
    text = _read(path, "CSV", MAX_ARM_CSV_BYTES).decode("ascii", errors="replace")
    header, _, body = text.partition("\n")
    if header != ARM_CSV_HEADER:
        raise ExportError(f"{path}: unexpected header {header[:80]!r}; expected {ARM_CSV_HEADER[:40]}...")
    try:
        data = np.loadtxt(io.StringIO(body), delimiter=",", dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise ExportError(f"{path}: not a table of numbers ({exc})") from None
    if data.shape[1:] != (22,):
        raise ExportError(f"{path}: expected 22 columns, got {data.shape[1:]}")
    return data


def _reference_scene(folder: Path, meta: dict[str, Any], scene: str | os.PathLike[str] | None) -> Scene:
    """The scene to check an export in: `scene` when named, else the scene file the export was planned on."""
    if scene is not None:
        return load_scene(scene)
    recorded = meta.get("scene") if isinstance(meta.get("scene"), dict) else {}
    source = recorded.get("source")
    hint = (f"name the scene the robots stand in: workbench --scene FILE validate {folder} (or --scene "
            f"{folder / 'scene.toml'} to trust the export's own copy)")
    if not isinstance(source, str) or not source or "\x00" in source:
        raise ExportError(f"{folder}/metadata.json records no scene file the export was planned on; {hint}")
    if not Path(source).is_file():
        raise ExportError(f"{folder}: the scene file the export was planned on, {source}, is not found here; {hint}")
    return load_scene(source)


def _validate_export(folder: Path, grasp_mm: float, grasp_deg: float,
                     scene_path: str | os.PathLike[str] | None = None) -> ValidationReport:
    """Validate an export folder: its files' integrity, its bundled scene against the reference scene, then its
    samples (`check_samples`) in the reference scene."""
    meta = _read_metadata(folder)
    problems = []
    recorded = meta.get("files") if isinstance(meta.get("files"), dict) else {}
    bundled = b""
    for name in EXPORT_FILES[:-1]:
        data = _read(folder / name, name, MAX_SCENE_BYTES if name == "scene.toml" else MAX_ARM_CSV_BYTES)
        if name == "scene.toml":
            bundled = data
        if recorded.get(name) != hashlib.sha256(data).hexdigest():
            problems.append(f"{name} was changed after the export: its sha256 is not the one in metadata.json")
    scene = _reference_scene(folder, meta, scene_path)
    reference = read_bytes_capped(scene.path, MAX_SCENE_BYTES, "scene", ExportError)
    if bundled != reference:
        problems.append(f"scene.toml (the export's copy, sha256 {hashlib.sha256(bundled).hexdigest()[:12]}...) is "
                        f"not the scene checked here, {scene.path} (sha256 "
                        f"{hashlib.sha256(reference).hexdigest()[:12]}...): the export was made for another scene, "
                        "or one of them was edited; the samples are checked in the latter")
    if scene.robot_model != meta.get("robot_model"):
        problems.append(f"scene.toml names robot model {scene.robot_model!r}, metadata.json "
                        f"{meta.get('robot_model')!r}")
    arms = {side: _read_arm_npz(folder / f"{side}.npz") for side in SIDES}
    for side, arm in arms.items():
        table = _read_arm_csv(folder / f"{side}.csv")
        if not np.array_equal(table, np.column_stack([arm[k] for k in ARM_FIELDS])):
            problems.append(f"{side}.csv and {side}.npz hold different numbers")
    t = arms["left"]["t"]
    if arms["right"]["t"].shape != t.shape:
        raise ExportError(f"{folder}: left and right have {len(t)} and {len(arms['right']['t'])} samples")
    if not np.array_equal(arms["right"]["t"], t):  # the left arm's t is checked with the samples
        problems.append("left.npz and right.npz have different time columns")
        problems += [f"right arm: {p}" for p in _grid_problems(arms["right"]["t"])]
    if meta.get("samples") != len(t):
        problems.append(f"metadata.json says {meta.get('samples')!r} samples, the files hold {len(t)}")
    q = np.hstack([arms["left"]["q"], arms["right"]["q"]])
    dq = np.hstack([arms["left"]["dq"], arms["right"]["dq"]])
    ddq = np.hstack([arms["left"]["ddq"], arms["right"]["ddq"]])
    stated = meta.get("problem") if isinstance(meta.get("problem"), dict) else {}
    ws = Workspace(scene)
    check_scene(ws)
    return check_samples(t, q, ws, str(folder), tuple(problems), grasp_mm, grasp_deg, dq=dq, ddq=ddq,
                         problem=(stated.get("start"), stated.get("goal")))


# --------------------------------------------------------------------------------------------------- CLI


def cmd_export(session: str | os.PathLike[str], out_dir: str | os.PathLike[str], force: bool = False) -> int:
    """`workbench export SESSION OUT [--force]`: export, print the files and the validation table. Exit code 0 when
    the export is valid, 1 when it was written but violates a check, 2 on an error (nothing written)."""
    try:
        out, report = _export(Path(session), Path(out_dir), force)
    except WorkbenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sizes = ", ".join(f"{name} {(out / name).stat().st_size / 1024:.0f} KiB" for name in EXPORT_FILES)
    print(f"exported {session} to {out}: {sizes}")
    print(report.table())
    return 0 if report.ok else 1


def cmd_validate(path: str | os.PathLike[str], scene: str | os.PathLike[str] | None = None) -> int:
    """`workbench [--scene FILE] validate PATH` (session JSON or export folder): print the table. Exit code 0 when
    valid, 1 on any violation, 2 when PATH (or the scene) cannot be read."""
    try:
        report = validate(path, scene=scene)
    except WorkbenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(report.table())
    return 0 if report.ok else 1
