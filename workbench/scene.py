"""Scene files: load and validate `scenes/*.toml`.

A scene names the robot model (`panda`, the default, or `fr3`: the same kinematics and meshes, the FR3's limits), the
two arms (URDF from the installed `example-robot-data` wheel, base poses in the world frame),
the shelf (boxes, world frame), the book (size, mass, inertia about its centre, book frame), the grasp (each hand's
`panda_hand_tcp` pose in the book frame), the explicit chart's IK branch, and the compartments: any number (2 to 16)
of `[compartments.NAME]` tables, NAME a short identifier, each with the book's world pose there, its opening and its
resolved 14-joint configuration. `Scene.compartment_names` keeps the file's order; `Scene.problems` are the ordered
(start, goal) pairs to plan (the optional top-level `problems = ["A->B", ...]`, else every ordered pair). Units:
metres, radians, kilograms. Every problem with a file is reported as a `SceneError` naming the file, the key and what
is wrong.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from workbench.errors import SceneError
from workbench.files import atomic_write, read_bytes_capped

SCHEMA_VERSION = 1
# The shipped scene's (scenes/bimanual_shelf.toml) compartments and problems, for the tests and tables written for it;
# code that works on a loaded scene uses `Scene.compartment_names` and `Scene.problems`, which come from the file.
COMPARTMENTS = ("B", "M", "T")
PROBLEMS = tuple((a, b) for a in COMPARTMENTS for b in COMPARTMENTS if a != b)
COMPARTMENT_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,15}")  # a short identifier: letter, then letters/digits/_
MIN_COMPARTMENTS = 2
MAX_COMPARTMENTS = 16
DEFAULT_SCENE = Path(__file__).resolve().parent.parent / "scenes" / "bimanual_shelf.toml"
MAX_SCENE_BYTES = 1_000_000
MAX_URDF_BYTES = 5_000_000
MAX_COORDINATE = 10.0  # m: every position and size in a scene (a workbench stands in a room, not in 1e308 m)
PANDA_JOINTS = (*(f"panda_joint{i}" for i in range(1, 8)), "panda_finger_joint1", "panda_finger_joint2")
PANDA_LINKS = ("panda_link0", "panda_hand", "panda_hand_tcp")


def robots_dir() -> Path:
    """The `robots/` folder of the installed example-robot-data wheel."""
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError as exc:
        raise SceneError("the example-robot-data package is not installed: pip install example-robot-data") from exc
    path = Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))
    if not path.is_dir():
        raise SceneError(f"example-robot-data is installed but {path} is missing; reinstall the package")
    return path


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """Rotation matrix R = Rz(yaw) Ry(pitch) Rx(roll) of URDF roll-pitch-yaw angles (radians)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def pose_matrix(xyz: np.ndarray, rpy: np.ndarray) -> np.ndarray:
    """4x4 homogeneous transform from a translation (m) and URDF roll-pitch-yaw (rad)."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(rpy)
    T[:3, 3] = xyz
    return T


@dataclass(frozen=True)
class Box:
    """An axis-aligned box of the shelf: full side lengths `size` (m) centred at `xyz` in the world frame."""

    name: str
    size: np.ndarray
    xyz: np.ndarray


@dataclass(frozen=True)
class Compartment:
    """A shelf compartment: the book's world pose there and its resolved configuration q (14,) or None."""

    name: str
    book_pose: np.ndarray
    q: np.ndarray | None
    opening_lo: np.ndarray
    opening_hi: np.ndarray


@dataclass(frozen=True)
class Scene:
    """A validated scene. Poses are 4x4 world transforms; `q` vectors are left arm 0-6 then right arm 7-13."""

    path: Path
    name: str
    robot_model: str
    urdf_path: Path
    finger_opening: float
    base_left: np.ndarray
    base_right: np.ndarray
    book_size: np.ndarray
    book_mass: float
    book_inertia: np.ndarray
    tcp_left_in_book: np.ndarray
    tcp_right_in_book: np.ndarray
    branch_shoulder: int
    branch_wrist: int
    singularity_margin: float
    collision_margin: float
    self_collision_margin: float
    shelf: tuple[Box, ...]
    compartments: dict[str, Compartment] = field(default_factory=dict)
    problem_pairs: tuple[tuple[str, str], ...] | None = None

    @property
    def compartment_names(self) -> tuple[str, ...]:
        """The compartments' names in the order the file lists them (at least two)."""
        return tuple(self.compartments)

    @property
    def problems(self) -> tuple[tuple[str, str], ...]:
        """The scene's planning problems, ordered (start, goal) compartment pairs with start != goal: the file's
        top-level `problems = ["A->B", ...]` when it has one, else every ordered pair in file order (n (n - 1))."""
        if self.problem_pairs is not None:
            return self.problem_pairs
        names = self.compartment_names
        return tuple((a, b) for a in names for b in names if a != b)

    @property
    def grasp(self) -> np.ndarray:
        """Grasp transform X_grasp = TCP_L^-1 TCP_R (4x4): the right hand's TCP pose in the left hand's TCP frame."""
        return np.linalg.inv(self.tcp_left_in_book) @ self.tcp_right_in_book

    def content_hash(self) -> str:
        """SHA-256 of the scene file's bytes (for sessions that must refer to exactly this scene)."""
        import hashlib

        return hashlib.sha256(read_bytes_capped(self.path, MAX_SCENE_BYTES, "scene", SceneError)).hexdigest()


class _Reader:
    """Typed access to a parsed TOML table with errors that name the file and the dotted key."""

    def __init__(self, path: Path, data: dict[str, Any], prefix: str = "") -> None:
        self.path, self.data, self.prefix = path, data, prefix

    def fail(self, key: str, problem: str) -> SceneError:
        return SceneError(f"{self.path}: key '{self.prefix}{key}': {problem}")

    def shown(self, value: object) -> str:
        """`value` for an error message, cut to 80 characters (a 400-digit integer stays readable)."""
        text = repr(value)
        return text if len(text) <= 80 else f"{text[:60]}... ({len(text)} characters)"

    def table(self, key: str) -> _Reader:
        value = self.data.get(key)
        if value is None:
            raise self.fail(key, "missing table")
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a table, got {type(value).__name__}")
        return _Reader(self.path, value, f"{self.prefix}{key}.")

    def has(self, key: str) -> bool:
        return key in self.data

    def string(self, key: str, choices: tuple[str, ...] | None = None, default: str | None = None) -> str:
        if key not in self.data and default is not None:
            return default
        value = self.data.get(key)
        if not isinstance(value, str):
            raise self.fail(key, "missing" if value is None else f"expected a string, got {self.shown(value)}")
        if choices is not None and value not in choices:
            raise self.fail(key, f"must be one of {', '.join(choices)}, got {self.shown(value)}")
        return value

    def number(self, key: str, lo: float = -math.inf, hi: float = math.inf, default: float | None = None) -> float:
        if key not in self.data and default is not None:
            return default
        value = self.data.get(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, "missing" if value is None else f"expected a number, got {self.shown(value)}")
        try:
            value = float(value)
        except OverflowError:
            raise self.fail(key, f"must be a finite number in [{lo}, {hi}], got {self.shown(value)}") from None
        if not math.isfinite(value) or not lo <= value <= hi:
            raise self.fail(key, f"must be a finite number in [{lo}, {hi}], got {value}")
        return value

    def sign(self, key: str) -> int:
        value = self.data.get(key)
        if value not in (-1, 1) or isinstance(value, bool):
            raise self.fail(key, f"must be +1 or -1, got {self.shown(value)}")
        return int(value)

    def vector(self, key: str, n: int, positive: bool = False, default: list[float] | None = None,
               bound: float | None = None) -> np.ndarray:
        """`n` finite numbers; with `bound`, each of magnitude at most `bound`."""
        if key not in self.data and default is not None:
            return np.array(default, dtype=float)
        value = self.data.get(key)
        if not isinstance(value, list):
            raise self.fail(key, "missing" if value is None else f"expected a list of {n} numbers, got "
                                 f"{self.shown(value)}")
        if len(value) != n:
            raise self.fail(key, f"expected {n} numbers, got {len(value)}")
        if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
            raise self.fail(key, f"expected {n} numbers, got {self.shown(value)}")
        try:
            arr = np.array([float(v) for v in value], dtype=float)
        except OverflowError:
            raise self.fail(key, f"a number is too large for a float: {self.shown(value)}") from None
        if not np.all(np.isfinite(arr)):
            raise self.fail(key, "contains a non-finite number")
        if positive and np.any(arr <= 0):
            raise self.fail(key, "every entry must be positive")
        if bound is not None and np.any(np.abs(arr) > bound):
            raise self.fail(key, f"every entry must lie within [-{bound:g}, {bound:g}] (m or rad), got "
                                 f"{self.shown(value)}")
        return arr

    def unknown(self, allowed: set[str]) -> None:
        extra = sorted(set(self.data) - allowed)
        if extra:
            raise self.fail(extra[0], f"unknown key (allowed: {', '.join(sorted(allowed))})")


def load_scene(path: str | os.PathLike[str] | None = None) -> Scene:
    """Load and validate a scene file (default: `scenes/bimanual_shelf.toml`)."""
    path = Path(path) if path is not None else DEFAULT_SCENE
    raw = read_bytes_capped(path, MAX_SCENE_BYTES, "scene", SceneError)
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise SceneError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{path}: TOML syntax error: {exc}") from exc
    except RecursionError:
        raise SceneError(f"{path}: arrays or tables nested too deeply to be a scene file") from None
    except ValueError as exc:  # e.g. an integer of more than 4,300 digits
        raise SceneError(f"{path}: cannot read a value: {str(exc)[:160]}") from None
    return _parse(path, data)


def check_panda_urdf(path: Path, where: _Reader) -> None:
    """Refuse a URDF that is not a Franka Panda's (the kinematics, the analytic IK and the limits are the Panda's)."""
    import xml.etree.ElementTree as ET

    raw = read_bytes_capped(path, MAX_URDF_BYTES, "URDF", SceneError)
    try:
        root = ET.fromstring(raw)
    except (ET.ParseError, RecursionError, ValueError) as exc:
        raise where.fail("urdf", f"{path} is not readable XML ({exc})") from None
    joints = {j.get("name") for j in root.iter("joint")}
    links = {link.get("name") for link in root.iter("link")}
    missing = [j for j in PANDA_JOINTS if j not in joints] + [k for k in PANDA_LINKS if k not in links]
    if root.tag != "robot" or missing:
        absent = ", ".join(missing[:5]) or "robot"
        raise where.fail("urdf", f"{path.name} is not a Franka Panda URDF (missing {absent}); the workbench's "
                                 "kinematics and IK are the Panda's: use panda_description/urdf/panda.urdf")


def _parse(path: Path, data: dict[str, Any]) -> Scene:
    top = _Reader(path, data)
    top.unknown({"schema_version", "name", "robot", "arms", "book", "grasp", "chart", "collision", "shelf",
                 "compartments", "problems"})
    version = top.data.get("schema_version")
    if version != SCHEMA_VERSION:
        raise top.fail("schema_version", f"this workbench reads version {SCHEMA_VERSION}, got {top.shown(version)}")
    name = top.string("name")

    robot = top.table("robot")
    robot.unknown({"model", "urdf", "finger_opening"})
    model = robot.string("model", ("panda", "fr3"), default="panda")
    urdf_rel = robot.string("urdf", default="panda_description/urdf/panda.urdf")
    if Path(urdf_rel).is_absolute() or ".." in Path(urdf_rel).parts:
        raise robot.fail("urdf", "must be a path inside example-robot-data's robots/ folder (no absolute path, no ..)")
    urdf_path = robots_dir() / urdf_rel
    if not urdf_path.is_file():
        raise robot.fail("urdf", f"no such file in example-robot-data: {urdf_rel}")
    check_panda_urdf(urdf_path, robot)
    finger = robot.number("finger_opening", 0.0, 0.04)

    arms = top.table("arms")
    arms.unknown({"left", "right"})
    bases = []
    for side in ("left", "right"):
        arm = arms.table(side)
        arm.unknown({"base_xyz", "base_rpy"})
        bases.append(pose_matrix(arm.vector("base_xyz", 3, bound=MAX_COORDINATE),
                                 arm.vector("base_rpy", 3, default=[0.0, 0.0, 0.0], bound=2 * math.pi)))

    book = top.table("book")
    book.unknown({"size", "mass", "inertia"})
    size = book.vector("size", 3, positive=True, bound=MAX_COORDINATE)
    mass = book.number("mass", 1e-6, 100.0)
    inertia = book.vector("inertia", 3, positive=True, bound=1e3)
    a, b, c = inertia
    if a + b < c or a + c < b or b + c < a:
        raise book.fail("inertia", "principal moments violate the triangle inequality (not a physical body)")

    grasp = top.table("grasp")
    grasp.unknown({"left_tcp_xyz", "left_tcp_rpy", "right_tcp_xyz", "right_tcp_rpy"})
    tcp = {}
    for side in ("left", "right"):
        xyz = grasp.vector(f"{side}_tcp_xyz", 3, bound=MAX_COORDINATE)
        if np.any(np.abs(xyz) > size / 2 + 1e-9):
            raise grasp.fail(f"{side}_tcp_xyz", f"the hand's TCP must lie on the book (half size {size / 2})")
        tcp[side] = pose_matrix(xyz, grasp.vector(f"{side}_tcp_rpy", 3, bound=2 * math.pi))
    if np.linalg.norm(tcp["left"][:3, 3] - tcp["right"][:3, 3]) < 0.05:
        raise grasp.fail("right_tcp_xyz", "the two hands' TCPs are closer than 5 cm")

    chart = top.table("chart")
    chart.unknown({"leader", "shoulder_sign", "wrist_sign", "singularity_margin"})
    chart.string("leader", ("left",), default="left")
    shoulder, wrist = chart.sign("shoulder_sign"), chart.sign("wrist_sign")
    sing = chart.number("singularity_margin", 0.0, 0.5)

    collision = top.table("collision")
    collision.unknown({"margin", "self_margin"})
    margin = collision.number("margin", 0.0, 0.1)
    self_margin = collision.number("self_margin", 0.0, 0.2, default=0.0)

    shelf = top.table("shelf")
    shelf.unknown({"boxes"})
    raw_boxes = shelf.data.get("boxes")
    if not isinstance(raw_boxes, list) or not raw_boxes:
        raise shelf.fail("boxes", "expected a non-empty array of tables [[shelf.boxes]]")
    boxes = []
    for i, entry in enumerate(raw_boxes):
        if not isinstance(entry, dict):
            raise shelf.fail(f"boxes[{i}]", "expected a table")
        r = _Reader(path, entry, f"shelf.boxes[{i}].")
        r.unknown({"name", "size", "xyz"})
        boxes.append(Box(r.string("name"), r.vector("size", 3, positive=True, bound=MAX_COORDINATE),
                         r.vector("xyz", 3, bound=MAX_COORDINATE)))
    names = [b.name for b in boxes]
    if len(set(names)) != len(names):
        raise shelf.fail("boxes", "box names must be unique")

    comps = top.table("compartments")
    if len(comps.data) < MIN_COMPARTMENTS or len(comps.data) > MAX_COMPARTMENTS:
        raise top.fail("compartments", f"a scene names {MIN_COMPARTMENTS} to {MAX_COMPARTMENTS} compartments as "
                                       f"[compartments.NAME] tables, got {len(comps.data)}")
    compartments = {}
    for cname in comps.data:  # file order (TOML tables keep it)
        if not COMPARTMENT_NAME.fullmatch(cname):
            raise comps.fail(cname, "a compartment name is a short identifier: a letter, then up to 15 letters, "
                                    "digits or underscores (e.g. B, top_left)")
        comp = comps.table(cname)
        comp.unknown({"book_xyz", "book_rpy", "q", "opening_lo", "opening_hi"})
        pose = pose_matrix(comp.vector("book_xyz", 3, bound=MAX_COORDINATE),
                           comp.vector("book_rpy", 3, bound=2 * math.pi))
        q = comp.vector("q", 14, bound=2 * math.pi) if comp.has("q") else None
        lo, hi = comp.vector("opening_lo", 3, bound=MAX_COORDINATE), comp.vector("opening_hi", 3, bound=MAX_COORDINATE)
        if np.any(hi <= lo):
            raise comp.fail("opening_hi", "must exceed opening_lo on every axis")
        compartments[cname] = Compartment(cname, pose, q, lo, hi)
    problems = _problems(top, tuple(compartments)) if top.has("problems") else None

    return Scene(
        path=path, name=name, robot_model=model, urdf_path=urdf_path, finger_opening=finger,
        base_left=bases[0], base_right=bases[1], book_size=size, book_mass=mass, book_inertia=inertia,
        tcp_left_in_book=tcp["left"], tcp_right_in_book=tcp["right"], branch_shoulder=shoulder,
        branch_wrist=wrist, singularity_margin=sing, collision_margin=margin, self_collision_margin=self_margin,
        shelf=tuple(boxes),
        compartments=compartments, problem_pairs=problems,
    )


def _problems(top: _Reader, names: tuple[str, ...]) -> tuple[tuple[str, str], ...]:
    """The optional top-level `problems = ["A->B", ...]`: distinct ordered pairs of the file's compartments."""
    value = top.data["problems"]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise top.fail("problems", f'expected a non-empty list of "START->GOAL" strings, got {top.shown(value)}')
    out: list[tuple[str, str]] = []
    for text in value:
        a, sep, b = text.partition("->")
        a, b = a.strip(), b.strip()
        if not sep or a not in names or b not in names:
            raise top.fail("problems", f"{top.shown(text)} is not START->GOAL with both compartments among "
                                       f"{', '.join(names)}")
        if a == b:
            raise top.fail("problems", f"{top.shown(text)}: start and goal must be different compartments")
        if (a, b) in out:
            raise top.fail("problems", f"{top.shown(text)} is listed twice")
        out.append((a, b))
    return tuple(out)


def write_resolved(scene: Scene, configurations: dict[str, np.ndarray]) -> None:
    """Store resolved configurations q (14,) (rad) in the scene file, atomically, replacing each named compartment's
    `q` line (or adding one at the end of its `[compartments.NAME]` table); other lines are kept as they are."""
    lines = read_bytes_capped(scene.path, MAX_SCENE_BYTES, "scene", SceneError).decode("utf-8").splitlines()
    out: list[str] = []
    current: str | None = None
    header = 0  # index in `out` of the current table's header line
    pending = dict(configurations)

    def close() -> None:  # the table `current` ends: its q goes after its last key (before blank and comment lines)
        if current not in pending:
            return
        at = len(out)
        while at > header + 1 and (not out[at - 1].strip() or out[at - 1].lstrip().startswith("#")):
            at -= 1
        out.insert(at, _q_line(pending.pop(current)))

    for line in lines:
        stripped = line.strip()
        if stripped.startswith("["):
            close()
            current = None
            if stripped.startswith("[compartments.") and stripped.endswith("]"):
                current = stripped[len("[compartments."):-1].strip().strip("\"'")
                header = len(out)
        if current in configurations and re.match(r"q\s*=", stripped):
            continue
        out.append(line)
    close()
    if pending:
        raise SceneError(f"{scene.path}: no [compartments.NAME] table for {sorted(pending)}; add one per compartment")
    atomic_write_text(scene.path, "\n".join(out) + "\n")


def _q_line(q: np.ndarray) -> str:
    return "q = [" + ", ".join(f"{v:.17g}" for v in q) + "]"


def atomic_write_text(path: Path, text: str) -> None:
    """Write a text file atomically (`files.atomic_write`: temporary file, fsync, rename)."""
    atomic_write(path, text)
