"""Workspace: the scene with its robot, collision checker, both manifolds and the metrics, built once."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

from workbench.collision import CollisionChecker
from workbench.geometry.explicit import ExplicitManifold
from workbench.geometry.implicit import ImplicitManifold
from workbench.geometry.induced import InducedGeometry
from workbench.geometry.metrics import make_metric
from workbench.robot import BimanualPanda
from workbench.scene import Scene, load_scene


@dataclass
class Workspace:
    """Everything built from one scene. Attributes are created on first use."""

    scene: Scene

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

    def geometry(self, representation: str, metric: str) -> InducedGeometry:
        """InducedGeometry for `representation` ('explicit'|'implicit') and `metric` ('flat'|'euclidean'|'kinetic')."""
        manifold = self.explicit if representation == "explicit" else self.implicit
        return InducedGeometry(manifold, make_metric(metric, self.robot))


def load_workspace(path=None) -> Workspace:
    """The Workspace of the scene file at `path` (default: the shipped scenes/bimanual_shelf.toml)."""
    return Workspace.load(path)
