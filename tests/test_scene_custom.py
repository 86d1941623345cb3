"""Scenes with their own compartments: the shipped second scene (scenes/wide_shelf.toml: arms 0.80 m apart, a longer
book, a wider shelf with four compartments) and seeded random perturbations of the shipped scene. Each is loaded,
checked, resolved on the chart's branch and planned end to end through the public API on an iteration cap, and every
path is re-checked here, independently of the pipeline: its states come from the reference implementations
(frankik's IK for the chart, the numpy projection for the implicit curve) and coal checks true contact."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

import workbench as wb
from workbench.bench.scene_report import chord_collides, report
from workbench.errors import SceneError
from workbench.resolve import resolve_scene
from workbench.scene import DEFAULT_SCENE, load_scene, write_resolved
from workbench.workspace import Workspace, check_scene

WIDE = DEFAULT_SCENE.parent / "wide_shelf.toml"
WIDE_COMPARTMENTS = ("lower_left", "lower_right", "upper_left", "upper_right")
SAFETY_BUDGET = 600.0  # s: never reached; the iteration cap ends every run, so no result depends on the machine
MAX_ITERATIONS = 3000
PLAN_SEEDS = 3  # seeds tried per problem (each run exactly repeatable under its iteration cap)
STEP = 0.02  # rad: the re-check's largest joint step between consecutive states (the planner's edge resolution)


@pytest.fixture(scope="module")
def wide() -> Workspace:
    return Workspace.load(WIDE)


def local_curve_states(ws: Workspace, representation: str, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """States q (K, 14) on the local curve from planning point a to b (the chord in u through frankik's IK, or the
    numpy projection of the chord in q), sampled uniformly and refined until no joint moves more than STEP."""

    def point(t: float) -> np.ndarray:
        if representation == "explicit":
            q = ws.explicit.try_phi_frankik(a + t * (b - a))
            assert q is not None, f"the chord leaves the chart at t = {t:.4f}"
            return q
        res = ws.implicit.project_reference((1.0 - t) * a + t * b)
        assert res.converged, f"the projected chord leaves the projection's basin at t = {t:.4f}"
        return res.q

    n = 2
    while True:
        Q = np.array([point(t) for t in np.linspace(0.0, 1.0, n + 1)])
        if np.max(np.abs(np.diff(Q, axis=0))) <= STEP:
            return Q
        assert n < 4096, "the local curve jumps (a branch switch or a projection flip)"
        n *= 2


def recheck(ws: Workspace, representation: str, motion, start: str, goal: str) -> int:
    """Re-check a planned motion state by state; the number of states checked. Asserts: it starts and ends at the
    compartments' stored configurations, every state closes the grasp (|h| <= 1e-8), lies within the joint ranges
    and touches nothing (coal, no margin)."""
    path = np.asarray(motion.path, dtype=float)
    assert path.ndim == 2 and len(path) >= 2
    states = [local_curve_states(ws, representation, a, b) for a, b in itertools.pairwise(path)]
    Q = np.concatenate(states)
    np.testing.assert_allclose(Q[0], ws.scene.compartments[start].q, atol=1e-6)
    np.testing.assert_allclose(Q[-1], ws.scene.compartments[goal].q, atol=1e-6)
    h = np.array([np.max(np.abs(ws.implicit.constraint(q))) for q in Q])
    assert h.max() <= 1e-8, f"grasp error {h.max():.1e} at state {int(h.argmax())}"
    assert ws.robot.within_limits_batch(Q).all()
    free = ws.contact.valid_batch(Q)
    assert free.all(), f"state {int(np.argmin(free))} of {len(Q)} is in contact"
    return len(Q)


def plan_and_recheck(ws: Workspace, start: str, goal: str, representation: str, metric: str = "euclidean"):
    """Plan start -> goal through the public API (seeds 0..PLAN_SEEDS-1, the first that succeeds), assert the
    pipeline verified it and re-check it here; the motion."""
    messages = []
    for seed in range(PLAN_SEEDS):
        request = wb.PlanRequest(start, goal, representation, metric, budget=SAFETY_BUDGET, seed=seed,
                                 max_iterations=MAX_ITERATIONS)
        motion = wb.plan(request, ws)
        if motion.success:
            assert getattr(motion, "verified", True), motion.verification  # success means verified
            assert motion.verification.endswith("states ok"), motion.verification
            assert all(math.isfinite(v) and v > 0 for v in motion.lengths.values())
            assert recheck(ws, representation, motion, start, goal) > len(motion.path)
            return motion
        messages.append(f"seed {seed}: {motion.message}")
    pytest.fail(f"{ws.scene.path}: {start}->{goal} ({representation}) not planned within {MAX_ITERATIONS} "
                f"iterations: {'; '.join(messages)}")


# --- the shipped second scene -------------------------------------------------------------------------------------

def test_wide_shelf_names_its_own_compartments():
    scene = load_scene(WIDE)
    assert scene.compartment_names == WIDE_COMPARTMENTS
    assert scene.problems == tuple((a, b) for a in WIDE_COMPARTMENTS for b in WIDE_COMPARTMENTS if a != b)
    assert len(scene.problems) == 12
    assert all(scene.compartments[c].q is not None and scene.compartments[c].q.shape == (14,)
               for c in WIDE_COMPARTMENTS)
    shipped = load_scene(DEFAULT_SCENE)
    assert scene.base_left[1, 3] - scene.base_right[1, 3] == pytest.approx(0.80)  # the shipped arms: 0.72 m
    assert shipped.base_left[1, 3] - shipped.base_right[1, 3] == pytest.approx(0.72)
    assert scene.book_size[1] == pytest.approx(0.32) and shipped.book_size[1] == pytest.approx(0.24)
    assert max(b.size[1] for b in scene.shelf) == pytest.approx(0.54)


def test_wide_shelf_passes_the_scene_checks(wide):
    check_scene(wide)  # stored q hold the book at each compartment, within limits, no contact, no box in a base
    text, ok = report(wide)
    assert ok, text
    # the lateral moves on one board slide the book along its own compartment; every other chord collides
    free = sorted(f"{a}->{b}" for a, b in wide.scene.problems if not chord_collides(wide, a, b))
    assert free == ["lower_left->lower_right", "lower_right->lower_left"], free
    assert "10 of 12" in text


def test_wide_shelf_stores_what_resolve_computes(wide):
    resolved = resolve_scene(wide.scene)
    assert tuple(resolved) == WIDE_COMPARTMENTS
    for c in WIDE_COMPARTMENTS:
        np.testing.assert_allclose(resolved[c].q, wide.scene.compartments[c].q, atol=1e-9)
        assert resolved[c].constraint_residual <= 1e-10 and resolved[c].clearance > wide.scene.collision_margin


@pytest.mark.parametrize("representation", ["explicit", "implicit"])
def test_wide_shelf_plans_across_levels(wide, representation):
    """lower_left -> upper_right: up one level and across, a problem whose chord collides."""
    assert chord_collides(wide, "lower_left", "upper_right")
    plan_and_recheck(wide, "lower_left", "upper_right", representation)


# --- random scenes near the shipped one -----------------------------------------------------------------------------

DRAWS = 4  # bounded retry: at most this many draws per seed before the test fails with every draw's reason


def perturbed_scene_text(rng: np.random.Generator, spread: float = 0.03) -> tuple[str, dict[str, float]]:
    """A scene like the shipped one with random offsets of up to `spread` (m): arm spacing, shelf position (x, z),
    book length and depth (width follows the book: the hands keep 2 cm from its ends and the shelf 11 cm beyond each
    hand). Compartments B, M, T; the book 4 cm inside each opening. Returns the TOML text and the draw."""
    d = {"half_spacing": 0.36 + rng.uniform(-spread, spread) / 2,
         "shelf_dx": rng.uniform(-spread, spread), "shelf_dz": rng.uniform(-spread, spread),
         "book_length": 0.24 + rng.uniform(-spread, spread), "book_depth": 0.17 + rng.uniform(-spread, spread) / 2}
    length, depth, thick = d["book_length"], d["book_depth"], 0.03
    mass = 0.6 * length * depth / (0.24 * 0.17)
    inertia = [mass / 12 * (length**2 + thick**2), mass / 12 * (depth**2 + thick**2),
               mass / 12 * (depth**2 + length**2)]  # solid box, book frame
    hand = length / 2 - 0.02
    width = length + 0.22
    sx, sz = 0.53 + d["shelf_dx"], d["shelf_dz"]
    front = sx - 0.15
    text = f"""schema_version = 1
name = "perturbed"

[robot]
finger_opening = 0.015

[arms.left]
base_xyz = [0.0, {d['half_spacing']!r}, 0.0]

[arms.right]
base_xyz = [0.0, {-d['half_spacing']!r}, 0.0]

[book]
size = [{depth!r}, {length!r}, {thick!r}]
mass = {mass!r}
inertia = [{', '.join(repr(v) for v in inertia)}]

[grasp]
left_tcp_xyz = [0.0, {hand!r}, 0.0]
left_tcp_rpy = [1.5707963267948966, 0.0, 0.0]
right_tcp_xyz = [0.0, {-hand!r}, 0.0]
right_tcp_rpy = [1.5707963267948966, 0.0, 3.141592653589793]

[chart]
shoulder_sign = 1
wrist_sign = 1
singularity_margin = 0.01

[collision]
margin = 0.005
"""
    boards = [0.11 + sz + 0.32 * k for k in range(4)]
    for k, z in enumerate(boards):
        text += f'\n[[shelf.boxes]]\nname = "board_{k}"\nsize = [0.30, {width!r}, 0.02]\nxyz = [{sx!r}, 0.0, {z!r}]\n'
    text += (f'\n[[shelf.boxes]]\nname = "back_wall"\nsize = [0.02, {width!r}, 0.98]\n'
             f'xyz = [{sx + 0.16!r}, 0.0, {0.59 + sz!r}]\n')
    for name, lo, hi in zip("BMT", boards[:-1], boards[1:], strict=True):
        text += (f"\n[compartments.{name}]\nbook_xyz = [{front + 0.04!r}, 0.0, {(lo + hi) / 2!r}]\n"
                 f"book_rpy = [0.0, 0.0, 0.0]\nopening_lo = [{front!r}, {-width / 2!r}, {lo + 0.01!r}]\n"
                 f"opening_hi = [{front + 0.30!r}, {width / 2!r}, {hi - 0.01!r}]\n")
    return text, d


def feasible_perturbed_scene(rng: np.random.Generator, folder: Path) -> Path:
    """A perturbed scene file in `folder`, loaded, resolved (`resolve_scene`, configurations written back) and
    passing the scene checks: the first of DRAWS draws from `rng` that does; pytest.fail naming every draw's
    reason when none does."""
    reasons = []
    for k in range(DRAWS):
        text, draw = perturbed_scene_text(rng)
        path = folder / f"perturbed_{k}.toml"
        path.write_text(text)
        try:
            scene = load_scene(path)
            assert scene.compartment_names == ("B", "M", "T") and scene.compartments["B"].q is None
            write_resolved(scene, {c: r.q for c, r in resolve_scene(scene, grid=24).items()})
            ws = Workspace.load(path)
            check_scene(ws)
            text_report, ok = report(ws)
            if ok:
                return path
            reasons.append(f"draw {k} {draw}: scene check failed: {text_report}")
        except SceneError as exc:
            reasons.append(f"draw {k} {draw}: {exc}")
    pytest.fail(f"no feasible perturbed scene in {DRAWS} draws:\n" + "\n".join(reasons))


@pytest.mark.parametrize("seed", [0, 1])
def test_random_perturbed_scene_resolves_and_plans(tmp_path, seed):
    path = feasible_perturbed_scene(np.random.default_rng(seed), tmp_path)
    ws = wb.load_workspace(path)
    assert all(ws.scene.compartments[c].q is not None for c in ws.scene.compartment_names)
    assert len(ws.scene.problems) == 6
    assert chord_collides(ws, "M", "T")
    plan_and_recheck(ws, "M", "T", "explicit")


def test_resolve_names_an_unreachable_compartment(tmp_path):
    text, _ = perturbed_scene_text(np.random.default_rng(0))
    far = text.replace("[compartments.M]\nbook_xyz = [", "[compartments.M]\nbook_xyz = [1.5, 0.0, 0.6] # [")
    assert far != text
    path = tmp_path / "far.toml"
    path.write_text(far)
    with pytest.raises(SceneError, match=r"far\.toml: key 'compartments\.M\.book_xyz': no collision-free"):
        resolve_scene(load_scene(path), grid=8)
