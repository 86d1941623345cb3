"""Workspace: the scene with its robot, collision checker, both manifolds and the metrics, built once."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from workbench.collision import CollisionChecker
from workbench.geometry.explicit import ExplicitManifold
from workbench.geometry.implicit import ImplicitManifold
from workbench.geometry.induced import InducedGeometry
from workbench.geometry.metrics import make_metric
from workbench.geometry.names import check_pair, check_representation
from workbench.robot import BimanualPanda
from workbench.scene import Scene, load_scene


@dataclass
class Workspace:
    """Everything built from one scene. Attributes are created on first use."""

    scene: Scene
    _geometries: dict[tuple[str, str], InducedGeometry] = field(default_factory=dict, init=False, repr=False,
                                                                compare=False)

    @classmethod
    def load(cls, path=None) -> Workspace:
        return cls(load_scene(path))

    @cached_property
    def robot(self) -> BimanualPanda:
        return BimanualPanda(self.scene)

    @cached_property
    def collision(self) -> CollisionChecker:
        return CollisionChecker(self.robot)

    @cached_property
    def contact(self) -> CollisionChecker:
        """A checker with no margin: true contact, for verification and dense checks (planning uses `collision`,
        which keeps the scene's margin)."""
        return CollisionChecker(self.robot, margin=0.0)

    @cached_property
    def explicit(self) -> ExplicitManifold:
        return ExplicitManifold(self.robot)

    @cached_property
    def implicit(self) -> ImplicitManifold:
        return ImplicitManifold(self.robot)

    def manifold(self, representation: str) -> ExplicitManifold | ImplicitManifold:
        """The manifold of `representation` (one of `names.REPRESENTATIONS`): the one place that maps the name to
        the object every caller then asks (configurations, local curves, lengths, validity)."""
        return {"explicit": self.explicit, "implicit": self.implicit}[check_representation(representation)]

    def geometry(self, representation: str, metric: str) -> InducedGeometry:
        """InducedGeometry for `representation` ('explicit'|'implicit') and `metric` ('flat'|'euclidean'|'kinetic'),
        built once per pair: what is derived from it once (a planning space's metric bounds, `planning.space`) is
        then shared by every plan on it."""
        check_pair(representation, metric)
        key = (representation, metric)
        if key not in self._geometries:
            self._geometries[key] = InducedGeometry(self.manifold(representation), make_metric(metric, self.robot))
        return self._geometries[key]


def load_workspace(path=None) -> Workspace:
    """The Workspace of the scene file at `path` (default: the shipped scenes/bimanual_shelf.toml)."""
    return Workspace.load(path)


BOOK_POSE_MM = 1.0  # a compartment's stored q must hold the book within 1 mm ...
BOOK_POSE_DEG = 0.1  # ... and 0.1 degrees of the compartment's book pose
GRASP_RESIDUAL = 1e-6  # |h(q)| of a stored configuration


def check_scene(ws: Workspace) -> None:
    """Refuse a scene whose geometry is silently wrong; SceneError listing every problem, else None.

    Every command that loads a scene to plan, smooth, export, validate, serve or check it runs this, so that none
    of them passes what another refuses. Checks: each compartment's stored q holds the book at the compartment's
    pose (BOOK_POSE_MM, BOOK_POSE_DEG) with the grasp closed (|h| <= GRASP_RESIDUAL), lies within the joint ranges
    and touches nothing; no shelf box intersects either robot's base link (world-fixed pairs, which the collision
    checker skips because they cannot move)."""
    import coal

    from workbench.errors import SceneError

    scene, robot = ws.scene, ws.robot
    problems = []
    limits = robot.limits
    for name, compartment in scene.compartments.items():
        q = compartment.q
        if q is None:
            continue  # `scene resolve` computes it; the commands that need it say so
        pose = robot.book_pose(q)
        target = compartment.book_pose
        mm = 1e3 * float(np.linalg.norm(pose[:3, 3] - target[:3, 3]))
        cos = np.clip((np.trace(target[:3, :3].T @ pose[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
        deg = float(np.degrees(np.arccos(cos)))
        if mm > BOOK_POSE_MM or deg > BOOK_POSE_DEG:
            problems.append(f"compartment {name}: its stored q holds the book {mm:.1f} mm and {deg:.2f} degrees away "
                            f"from its book_xyz/book_rpy (tolerance {BOOK_POSE_MM:g} mm, {BOOK_POSE_DEG:g} degrees)")
            continue
        h = float(np.max(np.abs(ws.implicit.constraint(q))))
        if h > GRASP_RESIDUAL:
            problems.append(f"compartment {name}: its stored q does not close the grasp (|h| = {h:.1e})")
        outside = np.maximum(limits.q_lo - q, q - limits.q_hi)
        if outside.max() > 0:
            j = int(np.argmax(outside))
            problems.append(f"compartment {name}: its stored q puts joint {j % 7 + 1} of the "
                            f"{('left', 'right')[j // 7]} arm {outside[j]:.4f} rad beyond its range")
        elif not ws.contact.valid(q):
            problems.append(f"compartment {name}: its stored q is in collision")
    gm = ws.contact.geom_model
    fixed = [go for go in gm.geometryObjects if go.parentJoint == 0]
    bases = [go for go in fixed if go.name.startswith(("left_", "right_"))]
    boxes = [go for go in fixed if go.name.startswith("shelf_")]
    for base in bases:
        for box in boxes:
            d = coal.distance(base.geometry, coal.Transform3s(base.placement.rotation, base.placement.translation),
                              box.geometry, coal.Transform3s(box.placement.rotation, box.placement.translation),
                              coal.DistanceRequest(), coal.DistanceResult())
            if d <= 0.0:
                problems.append(f"shelf box {box.name[len('shelf_'):]!r} intersects the {base.name.split('_')[0]} "
                                f"robot's base link (panda_link0) by {-d * 1e3:.1f} mm: move the box or the base")
    if problems:
        stale = any("stored q" in p for p in problems)
        raise SceneError(f"{scene.path}: " + "; ".join(problems)
                         + ("; if the book poses or bases were edited on purpose, run `workbench scene resolve` to "
                            "recompute the compartments' configurations" if stale else ""))
