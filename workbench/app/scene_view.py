"""The 3D scene: both Pandas with their visual meshes (viser's URDF support), the shelf, the book and the
compartment labels, and the transform gizmo that drags a custom start or goal pose of the book. `show(q, book_pose)`
poses robots and book in one browser frame; `show_book` moves (and colours) the book alone.

One yourdfpy model serves both robots (and any other view built from the same `UrdfModel`, e.g. the recording
server): its `lock` serializes `update_cfg`, which writes the model's configuration before reading transforms.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import viser
import viser.transforms as vtf
from viser.extras import ViserUrdf

SHELF_COLOR = (170, 128, 86)
BOOK_COLOR = (95, 75, 125)  # a muted violet: no metric's colour, and neither the reachable green nor the red
REACHABLE_COLOR = (40, 190, 75)  # a dragged pose that resolves: reachable and collision-free
UNREACHABLE_COLOR = (225, 35, 35)  # ... that does not
RESOLVING_COLOR = (235, 175, 30)  # ... still being resolved
GIZMO_SCALE = 0.22  # m: length of the gizmo's arrows
LABEL_OFFSET_Y = 0.02  # m beside the shelf's side
CAMERA_POSITION = (-0.2, -1.5, 1.2)
CAMERA_LOOK_AT = (0.55, 0.0, 0.55)


def wxyz_of(R: np.ndarray) -> np.ndarray:
    return vtf.SO3.from_matrix(np.asarray(R, dtype=float)).wxyz


@dataclass
class UrdfModel:
    """A loaded yourdfpy model (visual or collision meshes) with the lock that guards its configuration."""

    urdf: object
    finger_opening: float
    lock: threading.Lock = field(default_factory=threading.Lock)

    @classmethod
    def load(cls, urdf_path: Path, finger_opening: float, collision: bool = False) -> UrdfModel:
        import yourdfpy

        path = Path(urdf_path)
        urdf = yourdfpy.URDF.load(path, build_scene_graph=not collision, load_meshes=not collision,
                                  build_collision_scene_graph=collision, load_collision_meshes=collision,
                                  filename_handler=partial(yourdfpy.filename_handler_magic, dir=path.parent))
        return cls(urdf, finger_opening)

    def cfg(self, q_arm: np.ndarray) -> np.ndarray:
        """yourdfpy's actuated configuration (panda_joint1..7 and the finger) for one arm's 7 joints."""
        out = []
        for name in self.urdf.actuated_joint_names:
            if name.startswith("panda_joint"):
                out.append(float(q_arm[int(name[len("panda_joint"):]) - 1]))
            else:
                out.append(self.finger_opening)
        return np.array(out)


CAMERA_PRESETS = {  # name -> (position, look_at): the arms stand at x = 0 facing +x, the shelf beyond them
    "Front": ((-1.25, 0.0, 0.95), (0.45, 0.0, 0.5)),
    "Side": ((0.35, -1.9, 0.75), (0.35, 0.0, 0.5)),
    "Top": ((0.32, 0.0, 2.4), (0.36, 0.0, 0.35)),
}


def configure_lighting(server: viser.ViserServer, low_graphics: bool):
    """Default lights, shadows and environment map; low graphics (headless software rendering, no GPU): no
    shadows, no environment map, an ambient light, whose handle is returned (None otherwise). Call again to
    switch (remove the returned ambient light when leaving low graphics)."""
    api = server.scene
    if low_graphics:
        api.configure_default_lights(enabled=True, cast_shadow=False)
        api.configure_environment_map(None)
        return api.add_light_ambient("/ambient", intensity=1.5)
    api.configure_default_lights(enabled=True, cast_shadow=True)
    api.configure_environment_map()
    return None


class SceneView:
    """Robots, shelf, book and labels on `server`."""

    def __init__(self, server: viser.ViserServer, scene, model: UrdfModel, test_lighting: bool = False) -> None:
        self.server, self.scene, self.model = server, scene, model
        api = server.scene
        api.set_up_direction("+z")
        self.low_graphics = bool(test_lighting)
        self._ambient = configure_lighting(server, True) if test_lighting else None
        server.initial_camera.position = CAMERA_POSITION
        server.initial_camera.look_at = CAMERA_LOOK_AT
        api.add_grid("/ground", width=2.4, height=2.4, cell_size=0.1, section_size=0.5, position=(0.3, 0.0, 0.0))
        self.robots: dict[str, ViserUrdf] = {}
        for side, base in (("left", scene.base_left), ("right", scene.base_right)):
            api.add_frame(f"/{side}", show_axes=False, position=base[:3, 3], wxyz=wxyz_of(base[:3, :3]))
            self.robots[side] = ViserUrdf(server, model.urdf, root_node_name=f"/{side}")
        for box in scene.shelf:
            api.add_box(f"/shelf/{box.name}", color=SHELF_COLOR, dimensions=tuple(box.size), position=tuple(box.xyz))
        self.book = api.add_box("/book", color=BOOK_COLOR, dimensions=tuple(scene.book_size))
        self.book_color = BOOK_COLOR
        self.q: np.ndarray | None = None  # the configuration the arms show (14,) rad
        # the custom pose's gizmo (world frame, the book's centre); hidden until Start or Goal is a dragged pose
        self.gizmo = api.add_transform_controls("/pose_gizmo", scale=GIZMO_SCALE, depth_test=False, visible=False)
        y_side = min(b.xyz[1] - b.size[1] / 2 for b in scene.shelf) - LABEL_OFFSET_Y
        x_back = max(b.xyz[0] + b.size[0] / 2 for b in scene.shelf)
        self.labels = {}
        for name, comp in scene.compartments.items():
            z = comp.book_pose[2, 3]
            self.labels[name] = api.add_label(f"/labels/{name}", name, position=(x_back + 0.03, y_side, z),
                                              anchor="center-left", font_screen_scale=1.3)

    def set_low_graphics(self, on: bool) -> None:
        """Switch between the default lighting and low graphics (see `configure_lighting`)."""
        if on != self.low_graphics:
            if self._ambient is not None:
                self._ambient.remove()
            self._ambient = configure_lighting(self.server, on)
            self.low_graphics = on

    def mark_problem(self, start: str, goal: str) -> None:
        """Compartment labels say which one is the start and which the goal."""
        for name, label in self.labels.items():
            label.text = name + (" (start)" if name == start else " (goal)" if name == goal else "")

    def show(self, q: np.ndarray, book_pose: np.ndarray, book_color: tuple[int, int, int] = BOOK_COLOR) -> None:
        """Pose both arms at q (14,) and the book at `book_pose` (4x4 world) in `book_color`, atomically."""
        with self.model.lock, self.server.atomic():
            self.robots["left"].update_cfg(self.model.cfg(q[:7]))
            self.robots["right"].update_cfg(self.model.cfg(q[7:]))
            self.show_book(book_pose, book_color)
            self.q = np.array(q, dtype=float)

    def show_book(self, book_pose: np.ndarray, color: tuple[int, int, int]) -> None:
        """Move the book to `book_pose` (4x4 world) and colour it (the colour is sent only when it changes)."""
        with self.server.atomic():
            self.book.position = book_pose[:3, 3]
            self.book.wxyz = wxyz_of(book_pose[:3, :3])
            if tuple(color) != self.book_color:
                self.book.color = tuple(color)
                self.book_color = tuple(color)

    def place_gizmo(self, pose: np.ndarray | None) -> None:
        """Show the gizmo at `pose` (4x4 world), or hide it (None)."""
        with self.server.atomic():
            if pose is not None:
                self.gizmo.position = pose[:3, 3]
                self.gizmo.wxyz = wxyz_of(pose[:3, :3])
            self.gizmo.visible = pose is not None


TEST_LIGHTING_ENV = "WORKBENCH_TEST_LIGHTING"


def test_lighting_requested() -> bool:
    return os.environ.get(TEST_LIGHTING_ENV, "") not in ("", "0", "false", "no")
