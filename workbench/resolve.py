"""Resolve each compartment's configuration: the book pose there -> a 14-joint q on the explicit chart's branch.

For every leader q7 on a grid and every leader IK branch, and every follower q7 on a grid, phi gives a candidate on
the chart; candidates must be collision-free and within limits. Each leader branch label is scored by its worst
compartment, so all of the scene's compartments (any number, `Scene.compartment_names`) share one leader branch;
within it the candidate with the largest margin (limits, singularity, clearance, and the share of small parameter steps
that stay in the chart) wins. The result satisfies h = 0 to the IK's precision (<= 1e-10). Nothing here is specific to
the shipped scene: the arms' base poses, the shelf, the book, the grasp and the compartments all come from the `Scene`.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

import frankik
import numpy as np

from workbench.collision import CollisionChecker
from workbench.errors import SceneError
from workbench.geometry.explicit import _TCP_TO_IK, ExplicitManifold, branch_label, singularity_measure
from workbench.geometry.implicit import ImplicitManifold
from workbench.robot import BimanualPanda
from workbench.scene import Scene


@dataclass(frozen=True)
class Resolved:
    """One compartment's resolved configuration q (14,) and its margins."""

    compartment: str
    q: np.ndarray
    clearance: float
    limit_margin: float
    singularity: float
    constraint_residual: float


class UnreachablePoseError(SceneError):
    """No configuration on the chart's branch holds the book at a pose; `reason` says why in words."""

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


DIAGNOSE_GRID = 12  # seventh-joint samples per arm when `why_unreachable` explains a pose


def leader_ik_target(scene: Scene, book_pose: np.ndarray) -> np.ndarray:
    """The leader (left) arm's IK target (4x4, in its base frame, frankik's flange convention) that puts its hand
    on the book at `book_pose` (4x4, world)."""
    return np.linalg.solve(scene.base_left, book_pose @ scene.tcp_left_in_book) @ _TCP_TO_IK


def _seventh_joints(lim, joint: int, n: int) -> np.ndarray:
    """n values (rad) of a seventh joint (6: leader, 13: follower) on a grid 0.05 rad inside its limits."""
    return np.linspace(lim.q_lo[joint] + 0.05, lim.q_hi[joint] - 0.05, n)


def _leader_solutions(target: np.ndarray, q7: float) -> np.ndarray:
    """The leader's IK solutions (k, 7) for `target` (`leader_ik_target`) at its seventh joint q7, finite rows only."""
    sols = frankik.ik_full(target, frankik.kQDefault, float(q7), False)
    return sols[np.isfinite(sols[:, 0])]


def why_unreachable(scene: Scene, explicit: ExplicitManifold, checker: CollisionChecker, book_pose: np.ndarray,
                    grid: int = DIAGNOSE_GRID) -> str:
    """Why no configuration on the chart's branch holds the book at `book_pose` (4x4, world), in words: the first of
    the leader's reach, the follower's grasp on the chart's branch, or the pairs in collision (the three most
    frequent, on a grid x grid of both arms' seventh joints), else the planner's collision margin or a joint limit."""
    lim = explicit.robot.limits
    target = leader_ik_target(scene, book_pose)
    leaders = [qL for q7 in _seventh_joints(lim, 6, grid) for qL in _leader_solutions(target, q7)]
    if not leaders:
        return "out of the left arm's reach: no joint angles put the left hand on the book there"
    on_chart, s_grid = [], _seventh_joints(lim, 13, grid)
    for qL in leaders:
        for s in s_grid:
            q = explicit.try_phi(np.concatenate([qL, [s]]))
            if q is not None:
                on_chart.append(q)
    if not on_chart:
        why = explicit.why_invalid(np.concatenate([leaders[0], [0.0]]))
        return f"the right arm cannot hold the book's other end on the chart's IK branch ({why})"
    counts: dict[tuple[str, str], int] = {}
    for q in on_chart:
        for pair in checker.colliding_pairs(q):
            counts[pair] = counts.get(pair, 0) + 1
    if counts:
        worst = sorted(counts, key=lambda p: -counts[p])[:3]
        return "in collision: " + ", ".join(f"{_part(a)}–{_part(b)}" for a, b in worst)
    return (f"too close to an obstacle or a joint limit (the planner keeps a {1000 * checker.margin:.0f} mm "
            "collision margin)")


def _part(geometry: str) -> str:
    """A collision geometry's name without coal's hull index ('left_panda_hand_0' -> 'left_panda_hand')."""
    return re.sub(r"_\d+$", "", geometry)


def candidates(scene: Scene, explicit: ExplicitManifold, checker: CollisionChecker, book_pose: np.ndarray,
               grid: int = 48) -> list[tuple[tuple[int, int], float, np.ndarray]]:
    """(leader branch label, score, q) for every valid configuration that holds the book at `book_pose`."""
    robot = explicit.robot
    lim = robot.limits
    target = leader_ik_target(scene, book_pose)
    out = []
    q7s, s_grid = _seventh_joints(lim, 6, grid), _seventh_joints(lim, 13, grid)
    for q7 in q7s:
        for qL in _leader_solutions(target, q7):
            if not robot.within_limits(np.concatenate([qL, qL]), 0.05):
                continue
            for s in s_grid:
                q = explicit.try_phi(np.concatenate([qL, [s]]))
                if q is None or not checker.valid(q):
                    continue
                margin = float(np.min(np.minimum(q - lim.q_lo, lim.q_hi - q)))
                clearance = checker.min_distance(q)
                score = min(margin / 0.5, float(singularity_measure(q[7:])) / 0.1, clearance / 0.03)
                out.append((branch_label(qL), score, q))
    # among the best, prefer configurations deep inside the chart: the share of 0.1 rad perturbations that stay valid
    out.sort(key=lambda c: -c[1])
    rng = np.random.default_rng(0)
    dirs = rng.standard_normal((24, 8))
    dirs *= 0.1 / np.linalg.norm(dirs, axis=1, keepdims=True)
    rescored = []
    for label, score, q in out[:40]:
        u = explicit.chart(q)
        inside = np.mean([explicit.try_phi(u + d) is not None for d in dirs])
        rescored.append((label, min(score, inside), q))
    out = rescored + out[40:]
    return out


def configuration_for_book_pose(scene: Scene, explicit: ExplicitManifold, checker: CollisionChecker,
                                book_pose: np.ndarray, leader_label: tuple[int, int] | None = None,
                                grid: int = 24) -> np.ndarray:
    """A configuration q (14,) on the chart's branch, collision-free and within limits, that holds the book at
    `book_pose` (4x4, world frame): the best-scored candidate (see `candidates`), on the leader IK branch
    `leader_label` when one such candidate exists. `UnreachablePoseError`, with `why_unreachable`'s reason, when no
    candidate holds the book there."""
    pose = np.asarray(book_pose, dtype=float)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)) or not np.allclose(pose[3], [0, 0, 0, 1]) or \
            not np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-6) or np.linalg.det(pose[:3, :3]) < 0:
        raise SceneError("a book pose must be a finite 4x4 rigid transform (rotation and translation, last row "
                         "0 0 0 1)")
    cands = candidates(scene, explicit, checker, pose, grid)
    if not cands:
        why = why_unreachable(scene, explicit, checker, pose)
        raise UnreachablePoseError(f"no collision-free configuration on the chart's branch holds the book at "
                              f"{np.round(pose[:3, 3], 3).tolist()} m: {why}", why)
    preferred = [c for c in cands if c[0] == leader_label]
    return max(preferred or cands, key=lambda c: c[1])[2]


def resolve_scene(scene: Scene, grid: int = 48,
                  progress: Callable[[float, str], None] | None = None) -> dict[str, Resolved]:
    """Resolved configurations of all of the scene's compartments, keyed by name in the file's order.

    `grid` is the number of q7 samples per arm (leader and follower; the work grows as grid^2 per compartment);
    `progress(fraction, message)` is told before each compartment. SceneError when a compartment has no valid
    configuration on the chart's branch or the compartments share no leader IK branch."""
    robot = BimanualPanda(scene)
    explicit = ExplicitManifold(robot)
    checker = CollisionChecker(robot)
    implicit = ImplicitManifold(robot)
    per_comp = {}
    names = scene.compartment_names
    for k, name in enumerate(names):
        if progress:
            progress(k / len(names), f"resolving compartment {name}")
        cands = candidates(scene, explicit, checker, scene.compartments[name].book_pose, grid)
        if not cands:
            raise SceneError(f"{scene.path}: key 'compartments.{name}.book_xyz': no collision-free configuration on "
                             f"the chart's branch holds the book there; move the book pose, the shelf or the arm "
                             f"bases (arms.*.base_xyz)")
        per_comp[name] = cands
    labels = set.intersection(*({c[0] for c in cands} for cands in per_comp.values()))
    if not labels:
        raise SceneError(f"{scene.path}: key 'compartments': the compartments {', '.join(names)} share no leader IK "
                         f"branch (each is reachable, but not on a common one); move the book poses closer "
                         f"together or the arm bases")

    def best(name: str, label: tuple[int, int]) -> tuple[float, np.ndarray]:
        s, q = max(((c[1], c[2]) for c in per_comp[name] if c[0] == label), key=lambda t: t[0])
        return s, q

    label = max(labels, key=lambda lab: min(best(n, lab)[0] for n in names))
    out = {}
    for name in names:
        _, q = best(name, label)
        lim = robot.limits
        out[name] = Resolved(
            name, q, checker.min_distance(q), float(np.min(np.minimum(q - lim.q_lo, lim.q_hi - q))),
            float(singularity_measure(q[7:])), float(np.max(np.abs(implicit.constraint(q)))),
        )
    if progress:
        progress(1.0, "resolved")
    return out
