"""Overlays of finished motions: the book's path as a line, the book's velocity ellipsoids under the motion's
induced metric at points along it (one batched mesh per motion), and optional ghost arms at intermediate
configurations of the selected motion, which carry the book and fade along time (the earliest the faintest).
Everything lives under /overlays/{paths,ellipsoids,ghosts} so one flag hides a layer.

`ellipsoid_instances` is pure numpy: E = J_Q G_Q^-1 J_Q^T (m^2 per unit induced length^2) gives per-instance
rotations (eigenvectors, right-handed) and semi-axes sqrt(eigvals), scaled so the largest semi-axis of a motion
is ELLIPSOID_MAX m: the shape and the relative size along the path are what the picture shows (metrics differ in
units, so absolute sizes would not compare).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
import viser
from viser.extras import ViserUrdf

from workbench.motion import Motion

from .motions import Timeline, View, book_path, make_timeline
from .scene_view import UrdfModel, wxyz_of

ELLIPSOIDS_PER_PATH = 10
ELLIPSOID_MAX = 0.05  # m: largest semi-axis drawn for a motion
ELLIPSOID_MIN = 0.002  # m: thinnest semi-axis drawn, so a flat ellipsoid stays visible
ELLIPSOID_OPACITY = 0.6
PATH_THICKNESS = 0.006  # m
GHOST_OPACITY = 0.28  # a new ghost's arms, before `show_ghosts` sets its place in time
GHOST_OPACITY_FIRST, GHOST_OPACITY_LAST = 0.08, 0.45  # ghosts fade along time: the earliest is the faintest
GHOST_BOOK_EXTRA = 0.25  # the carried book is drawn this much more opaque than its ghost's arms
MAX_GHOSTS = 8


def ellipsoid_points(motion: Motion, count: int = ELLIPSOIDS_PER_PATH) -> np.ndarray:
    """Indices of the path's waypoints where ellipsoids are drawn (evenly spaced, both ends included)."""
    n = len(motion.q)
    return np.unique(np.linspace(0, n - 1, min(count, n)).round().astype(int))


def ellipsoid_matrices(ws, motion: Motion, idx: np.ndarray) -> np.ndarray:
    """Book velocity ellipsoids E (K, 3, 3) at waypoints `idx` under the motion's metric (call under the robot lock).

    Euclidean and kinetic-energy ellipsoids are the same in both representations (Theorem 1), so they are computed
    in the motion's own coordinates; flat needs chart parameters u."""
    geo = ws.geometry(motion.representation, motion.metric)
    return np.stack([geo.book_velocity_ellipsoid(motion.path[i]) for i in idx])


def ellipsoid_instances(E: np.ndarray, max_axis: float = ELLIPSOID_MAX) -> tuple[np.ndarray, np.ndarray]:
    """Per-instance wxyz (K, 4) and scales (K, 3) for unit spheres drawn as the ellipsoids E (K, 3, 3)."""
    vals, vecs = np.linalg.eigh(0.5 * (E + np.swapaxes(E, 1, 2)))
    axes = np.sqrt(np.clip(vals, 0.0, None))
    top = float(axes.max()) if axes.size else 0.0
    k = max_axis / top if top > 0 else 0.0
    flip = np.linalg.det(vecs) < 0
    vecs[flip, :, 0] *= -1.0
    wxyz = np.stack([wxyz_of(R) for R in vecs])
    return wxyz, np.maximum(axes * k, ELLIPSOID_MIN)


def label_position(points: np.ndarray, k: int) -> np.ndarray:
    """Where a motion's 3D label goes: on its book path, at a point that moves along the path with the label's
    index `k`, so that labels of motions with similar paths do not sit on top of each other."""
    fractions = (0.5, 0.35, 0.65, 0.25, 0.75, 0.45, 0.55, 0.3, 0.7, 0.4)
    i = int(round(fractions[k % len(fractions)] * (len(points) - 1)))  # noqa: RUF046 - an index
    return np.asarray(points[i], dtype=float)


@dataclass
class Drawing:
    """What the scene needs to show a motion: book path points (K, 3), ellipsoid centres (M, 3) and matrices
    (M, 3, 3), and the playback timeline."""

    book_points: np.ndarray
    centres: np.ndarray
    E: np.ndarray
    timeline: Timeline


def prepare_drawing(ws, motion: Motion) -> Drawing:
    """Compute a motion's overlays and timeline (pinocchio work: call it under the app's robot lock)."""
    idx = ellipsoid_points(motion)
    centres = ws.robot.book_poses(motion.q[idx])[:, :3, 3]
    return Drawing(book_path(ws.robot, motion), centres, ellipsoid_matrices(ws, motion, idx),
                   make_timeline(ws.robot, motion))


class Overlays:
    def __init__(self, server: viser.ViserServer, ghost_model: UrdfModel | None = None) -> None:
        self.server = server
        api = server.scene
        self.layers = {name: api.add_frame(f"/overlays/{name}", show_axes=False)
                       for name in ("paths", "ellipsoids", "ghosts")}
        self.layers["ghosts"].visible = False
        self._ghost_model = ghost_model
        self._ghosts: list[Ghost] = []
        self._handles: dict[str, list] = {}
        self.labels: dict[str, viser.LabelHandle] = {}
        sphere = trimesh.creation.icosphere(subdivisions=2)
        self._sphere = (np.asarray(sphere.vertices, dtype=np.float32), np.asarray(sphere.faces, dtype=np.uint32))
        self._base = None
        self.preview = None
        self.preview_label = None

    def set_bases(self, base_left: np.ndarray, base_right: np.ndarray) -> None:
        self._base = (base_left, base_right)

    # -------------------------------------------------------------------------------------------- motions
    def add(self, motion: Motion, drawing: Drawing, view: View) -> None:
        """Draw one motion as `view` says (colour, visibility): its book path and its velocity ellipsoids."""
        self.remove(motion.label)
        api, color = self.server.scene, np.array(view.color, dtype=np.uint8)
        pts, centres = drawing.book_points, drawing.centres
        segs = np.stack([pts[:-1], pts[1:]], axis=1)
        wxyz, scales = ellipsoid_instances(drawing.E)
        n = len(centres)
        with self.server.atomic():
            line = api.add_line_segments(f"/overlays/paths/{motion.label}", segs, color, thickness=PATH_THICKNESS,
                                         visible=view.visible)
            ell = api.add_batched_meshes_simple(
                f"/overlays/ellipsoids/{motion.label}", self._sphere[0], self._sphere[1],
                batched_wxyzs=wxyz, batched_positions=np.asarray(centres, dtype=float),
                batched_scales=scales, batched_colors=np.tile(color, (n, 1)),
                batched_opacities=np.full(n, ELLIPSOID_OPACITY), opacity=ELLIPSOID_OPACITY, cast_shadow=False,
                receive_shadow=False, visible=view.visible)
            tag = api.add_label(f"/overlays/paths/{motion.label}_label", motion.label,
                                position=tuple(label_position(pts, len(self.labels))), anchor="bottom-left",
                                font_screen_scale=0.9, visible=view.visible)
        self._handles[motion.label] = [line, ell]
        self.labels[motion.label] = tag

    def show_preview(self, points: np.ndarray, color: tuple[int, int, int], text: str | None = None) -> None:
        """A path while the plan runs (book-centre points (K, 3)): the planner's best so far, then the raw path
        post-processing starts from; a thin line in the motion's colour with a label, replaced by the next one
        and by the finished motion (`clear_preview`)."""
        segs = np.stack([points[:-1], points[1:]], axis=1)
        api = self.server.scene
        with self.server.atomic():
            self.clear_preview()
            self.preview = api.add_line_segments(
                "/overlays/paths/_preview", segs, np.array(color, dtype=np.uint8), thickness=0.5 * PATH_THICKNESS)
            if text:
                self.preview_label = api.add_label("/overlays/paths/_preview_label", text,
                                                   position=tuple(points[len(points) // 2]), anchor="bottom-left",
                                                   font_screen_scale=0.9)

    def clear_preview(self) -> None:
        for name in ("preview", "preview_label"):
            h = getattr(self, name)
            if h is not None:
                h.remove()
                setattr(self, name, None)

    def set_visible(self, label: str, visible: bool) -> None:
        for h in self._handles.get(label, ()):
            h.visible = visible
        if label in self.labels:
            self.labels[label].visible = visible

    def remove(self, label: str) -> None:
        for h in self._handles.pop(label, ()):
            h.remove()
        tag = self.labels.pop(label, None)
        if tag is not None:
            tag.remove()

    def clear(self) -> None:
        for label in list(self._handles):
            self.remove(label)

    def handles(self, label: str) -> list:
        return list(self._handles.get(label, ()))

    def set_layer(self, name: str, visible: bool) -> None:
        self.layers[name].visible = visible

    # --------------------------------------------------------------------------------------------- ghosts
    def show_ghosts(self, timeline: Timeline | None, count: int, color: tuple[int, int, int] = (128, 128, 128),
                    book_size: tuple[float, float, float] | None = None) -> None:
        """Ghost arms carrying the book at `count` times evenly spread over `timeline` (None hides them), in
        `color`, fading along time: the earliest ghost is the faintest (`ghost_opacities`)."""
        if timeline is None or count <= 0 or self._ghost_model is None or self._base is None:
            for ghost in self._ghosts:
                ghost.frame.visible = False
            return
        count = min(count, MAX_GHOSTS)
        while len(self._ghosts) < count:
            self._ghosts.append(self._new_ghost(len(self._ghosts), book_size))
        idx = ghost_indices(timeline, count)
        opacities = ghost_opacities(count)
        model = self._ghost_model
        with model.lock, self.server.atomic():
            for k, ghost in enumerate(self._ghosts):
                ghost.frame.visible = k < count
                if k >= count:
                    continue
                q, book = timeline.q[idx[k]], timeline.book[idx[k]]
                ghost.left.update_cfg(model.cfg(q[:7]))
                ghost.right.update_cfg(model.cfg(q[7:]))
                for robot in (ghost.left, ghost.right):
                    for mesh in robot._meshes:
                        if hasattr(mesh, "color"):
                            mesh.color = color
                            mesh.opacity = float(opacities[k])
                ghost.book.position = book[:3, 3]
                ghost.book.wxyz = wxyz_of(book[:3, :3])
                ghost.book.color = color
                ghost.book.opacity = float(min(1.0, opacities[k] + GHOST_BOOK_EXTRA))
                ghost.opacity = float(opacities[k])

    def _new_ghost(self, k: int, book_size) -> Ghost:
        api, model = self.server.scene, self._ghost_model
        frame = api.add_frame(f"/overlays/ghosts/g{k}", show_axes=False)
        robots = []
        for side, base in zip(("left", "right"), self._base, strict=True):
            name = f"/overlays/ghosts/g{k}/{side}"
            api.add_frame(name, show_axes=False, position=base[:3, 3], wxyz=wxyz_of(base[:3, :3]))
            robots.append(ViserUrdf(self.server, model.urdf, root_node_name=name, load_meshes=False,
                                    load_collision_meshes=True,
                                    collision_mesh_color_override=(0.5, 0.5, 0.5, GHOST_OPACITY)))
        book = api.add_box(f"/overlays/ghosts/g{k}/book", color=(128, 128, 128),
                           dimensions=tuple(book_size) if book_size is not None else (0.17, 0.24, 0.03),
                           opacity=GHOST_OPACITY, cast_shadow=False, receive_shadow=False)
        return Ghost(frame, robots[0], robots[1], book, GHOST_OPACITY)


@dataclass
class Ghost:
    """One ghost: its frame (visibility), both arms (collision meshes) and the book it carries; `opacity` of its
    arms now."""

    frame: viser.FrameHandle
    left: ViserUrdf
    right: ViserUrdf
    book: viser.BoxHandle
    opacity: float


def ghost_indices(timeline: Timeline, count: int) -> np.ndarray:
    """Timeline sample indices (count,) of ghosts at times evenly spread inside the motion (ends excluded: the
    solid arms show those)."""
    times = timeline.duration * np.arange(1, count + 1) / (count + 1)
    return np.array([timeline.index(t) for t in times], dtype=int)


def ghost_opacities(count: int) -> np.ndarray:
    """Opacity (count,) of each ghost in time order, rising linearly from GHOST_OPACITY_FIRST to GHOST_OPACITY_LAST
    (a single ghost gets the last)."""
    if count <= 1:
        return np.full(max(count, 0), GHOST_OPACITY_LAST)
    return np.linspace(GHOST_OPACITY_FIRST, GHOST_OPACITY_LAST, count)
