"""Sessions: the record of one planning problem and its results, saved atomically, loaded without trust.

A session called `<name>` is stored in one folder as

- `<name>.json`: schema version, problem, solver settings, per-result lengths and timings, the NPZ's sha256;
- `<name>.npz`: every array, float64, written by `np.savez` (uncompressed) and read back with `allow_pickle=False`;
- `<name>.<label>.trajectory.csv` for each retimed result: header `t,q0..q13,dq0..dq13,ddq0..ddq13`, one row per
  sample, values printed so they parse back to the same float64.

Units: radians for q, u; seconds for t and timings; rad/s and rad/s² for dq and ddq.

Saving validates first (nothing is written that loading would refuse), writes every file to a temporary file in
the same folder (fsync), then renames them into place with the JSON last. If any step fails, the files it had
already replaced are restored from hard links (or copies) taken just before, so the previous session stays intact.
Loading reads data only: JSON with strict types, and NPZ members whose `.npy` headers are checked (float64, the
declared shapes, size limits) before any array is allocated; object arrays (pickles) are refused.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from workbench.errors import SessionError, WorkbenchError
from workbench.files import commit_files, read_bytes_capped
from workbench.geometry.names import MEASURES, METRICS, REPRESENTATIONS, metrics_for
from workbench.scene import Scene

if TYPE_CHECKING:
    from workbench.motion import Motion

SCHEMA_VERSION = 1
LENGTH_KEYS = MEASURES
MIN_ROWS = 2
MAX_ROWS = 100_000  # waypoints of a path q (N, 14)
MAX_SAMPLES = 600_000  # samples of a retimed trajectory: ten minutes at 1 kHz
MAX_RESULTS = 64
MAX_JSON_BYTES = 10 * 1024 * 1024
MAX_NPZ_BYTES = 500 * 1024 * 1024
MAX_SETTINGS_DEPTH = 8
ARRAY_FIELDS = ("q", "u", "trajectory_t", "trajectory_q", "trajectory_dq", "trajectory_ddq")
TRAJECTORY_FIELDS = ARRAY_FIELDS[2:]
CSV_HEADER = ",".join(["t"] + [f"{p}{i}" for p in ("q", "dq", "ddq") for i in range(14)])

_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")
_COMPARTMENT = re.compile(r"[A-Za-z0-9_]{1,32}")  # a compartment's name in its scene
_SHA256 = re.compile(r"[0-9a-f]{64}")
_TOP_KEYS = {"schema_version", "name", "scene_path", "scene_hash", "start", "goal", "representation", "metric",
             "settings", "seed", "arrays", "results"}
_RESULT_KEYS = {"label", "rows", "chart", "samples", "lengths", "timings", "csv"}


@dataclass(eq=False)
class MotionResult:
    """One motion of a session. Equality compares arrays bit for bit (dtype, shape and bytes).

    q: (N, 14) path waypoints (rad), left arm 0-6 then right arm 7-13, 2 <= N <= MAX_ROWS.
    u: (N, 8) explicit chart parameters of the same waypoints (rad), or None.
    lengths: {"euclidean": L, "kinetic": L}, induced path lengths (>= 0).
    timings: seconds spent per stage, e.g. {"plan": 1.2}.
    trajectory_t: (M,) strictly increasing sample times (s); trajectory_q, _dq, _ddq: (M, 14) joint positions (rad),
    velocities (rad/s), accelerations (rad/s²). All four or none.
    """

    label: str
    q: np.ndarray
    u: np.ndarray | None = None
    lengths: dict[str, float] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    trajectory_t: np.ndarray | None = None
    trajectory_q: np.ndarray | None = None
    trajectory_dq: np.ndarray | None = None
    trajectory_ddq: np.ndarray | None = None

    @property
    def has_trajectory(self) -> bool:
        """Whether a retimed trajectory is attached."""
        return self.trajectory_t is not None

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays that are present, by field name."""
        return {f: getattr(self, f) for f in ARRAY_FIELDS if getattr(self, f) is not None}

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MotionResult):
            return NotImplemented
        mine, theirs = self.arrays(), other.arrays()
        return (
            (self.label, self.lengths, self.timings) == (other.label, other.lengths, other.timings)
            and mine.keys() == theirs.keys()
            and all(_same_array(mine[k], theirs[k]) for k in mine)
        )


@dataclass
class Session:
    """The record of one problem and its results.

    scene_path: the scene file as the user gave it; scene_hash: sha256 hex of its bytes (`Scene.content_hash()`).
    start, goal: distinct compartments of the scene (their names). representation: "explicit" | "implicit".
    metric: "flat" (explicit only) | "euclidean" | "kinetic". settings: solver settings, JSON scalars and lists
    only (str keys).
    seed: the run's seed, 0 <= seed < 2**64. name: file stem, 1-64 characters of A-Z a-z 0-9 _ -.
    """

    scene_path: str
    scene_hash: str
    start: str
    goal: str
    representation: str
    metric: str
    settings: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    results: list[MotionResult] = field(default_factory=list)
    name: str = "session"
    schema_version: int = SCHEMA_VERSION


def check_name(name: object, what: str = "session name") -> str:
    """Return `name` if it is a safe file-name part (1-64 of A-Z a-z 0-9 _ -), else raise SessionError."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise SessionError(f"{what} must be 1-64 characters from A-Z a-z 0-9 _ - (no dots, slashes or spaces), "
                           f"got {name!r}")
    return name


# ---------------------------------------------------------------------------------------------------- validation


def _fail(where: str, key: str, problem: str) -> SessionError:
    return SessionError(f"{where}: {key}: {problem}")


def _same_array(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: object) -> bool:
    if not (_is_int(value) or isinstance(value, float)):
        return False
    try:
        return bool(np.isfinite(float(value)))
    except OverflowError:  # an integer beyond float range
        return False


def _int(value: object, where: str, key: str, lo: int, hi: int) -> int:
    if not _is_int(value) or not lo <= value <= hi:
        raise _fail(where, key, f"expected an integer in [{lo}, {hi}], got {value!r}")
    return value


def _choice(value: object, choices: tuple[str, ...], where: str, key: str) -> None:
    if not isinstance(value, str) or value not in choices:
        raise _fail(where, key, f"must be one of {', '.join(choices)}, got {value!r}")


def _label(value: object, where: str, key: str) -> str:
    try:
        return check_name(value, "label")
    except SessionError as exc:
        raise _fail(where, key, str(exc)) from None


def _numbers(value: object, where: str, key: str, required: tuple[str, ...] | None = None) -> None:
    if not isinstance(value, dict):
        raise _fail(where, key, f"expected an object of numbers, got {type(value).__name__}")
    if required is not None and set(value) != set(required):
        raise _fail(where, key, f"expected exactly the keys {', '.join(required)}, got {sorted(map(str, value))}")
    for k, v in value.items():
        if not isinstance(k, str) or not k:
            raise _fail(where, key, f"keys must be non-empty strings, got {k!r}")
        if not _is_number(v) or v < 0:
            raise _fail(where, f"{key}.{k}", f"expected a finite number >= 0, got {v!r}")


def _json_value(value: object, where: str, key: str, depth: int = 0) -> None:
    if value is None or isinstance(value, (bool, int, str)):
        return
    if isinstance(value, float):
        if not np.isfinite(value):
            raise _fail(where, key, f"must be finite, got {value!r}")
        return
    if isinstance(value, list) and depth < MAX_SETTINGS_DEPTH:
        for i, item in enumerate(value):
            _json_value(item, where, f"{key}[{i}]", depth + 1)
        return
    raise _fail(where, key, f"settings hold JSON scalars and lists (at most {MAX_SETTINGS_DEPTH} deep) only, "
                            f"got {type(value).__name__}")


def _array(a: object, where: str, key: str, width: int | None, rows: int | None, max_rows: int = MAX_ROWS) -> int:
    """Check a float64 array of shape (rows,) or (rows, width); with rows None, MIN_ROWS <= rows <= max_rows."""
    if not isinstance(a, np.ndarray):
        raise _fail(where, key, f"expected a numpy array, got {type(a).__name__}")
    if a.dtype != np.float64:
        raise _fail(where, key, f"expected dtype float64, got {a.dtype}")
    want = "(M,)" if width is None else f"(N, {width})"
    if a.ndim != (1 if width is None else 2) or (width is not None and a.shape[1] != width):
        raise _fail(where, key, f"expected shape {want}, got {a.shape}")
    n = a.shape[0]
    if rows is not None and n != rows:
        raise _fail(where, key, f"has {n} rows, expected {rows} to match the rest of the result")
    if rows is None and not MIN_ROWS <= n <= max_rows:
        raise _fail(where, key, f"has {n} rows; allowed {MIN_ROWS} to {max_rows}")
    bad = ~np.isfinite(a)
    if bad.any():
        raise _fail(where, key, f"contains NaN or infinity (first at row {int(np.argwhere(bad)[0][0])})")
    return n


def _check_metadata(s: Session, where: str) -> None:
    if not _is_int(s.schema_version) or s.schema_version != SCHEMA_VERSION:
        raise _fail(where, "schema_version", f"this workbench reads version {SCHEMA_VERSION}, got {s.schema_version!r}")
    try:
        check_name(s.name)
    except SessionError as exc:
        raise _fail(where, "name", str(exc)) from None
    if not isinstance(s.scene_path, str) or not s.scene_path or "\x00" in s.scene_path or len(s.scene_path) > 4096:
        raise _fail(where, "scene_path", f"expected a non-empty path string, got {s.scene_path!r}")
    if not isinstance(s.scene_hash, str) or not _SHA256.fullmatch(s.scene_hash):
        raise _fail(where, "scene_hash", f"expected 64 lowercase hex digits (sha256), got {s.scene_hash!r}")
    for key, value in (("start", s.start), ("goal", s.goal)):
        if not _is_compartment_name(value):
            raise _fail(where, key, f"expected a compartment's name (1-32 of A-Z a-z 0-9 _), got {value!r}")
    if s.start == s.goal:
        raise _fail(where, "goal", f"must differ from start, both are {s.start!r}")
    _choice(s.representation, REPRESENTATIONS, where, "representation")
    _choice(s.metric, METRICS, where, "metric")
    if s.metric not in metrics_for(s.representation):
        raise _fail(where, "metric", f"{s.metric!r} is not a metric of the {s.representation} representation "
                    "('flat' is the identity in chart parameters u; it needs representation 'explicit')")
    if not isinstance(s.settings, dict):
        raise _fail(where, "settings", f"expected an object, got {type(s.settings).__name__}")
    for k, v in s.settings.items():
        if not isinstance(k, str) or not k:
            raise _fail(where, "settings", f"keys must be non-empty strings, got {k!r}")
        _json_value(v, where, f"settings.{k}")
    _int(s.seed, where, "seed", 0, 2**64 - 1)
    if not isinstance(s.results, list) or len(s.results) > MAX_RESULTS:
        raise _fail(where, "results", f"expected a list of at most {MAX_RESULTS} results")


def _check_result(r: MotionResult, where: str, key: str) -> None:
    _label(r.label, where, f"{key}.label")
    n = _array(r.q, where, f"{key}.q", 14, None)
    if r.u is not None:
        _array(r.u, where, f"{key}.u", 8, n)
    _numbers(r.lengths, where, f"{key}.lengths", LENGTH_KEYS)
    _numbers(r.timings, where, f"{key}.timings")
    trajectory = [getattr(r, f) for f in TRAJECTORY_FIELDS]
    if all(a is None for a in trajectory):
        return
    if any(a is None for a in trajectory):
        raise _fail(where, key, "trajectory_t, trajectory_q, trajectory_dq and trajectory_ddq go together")
    m = _array(r.trajectory_t, where, f"{key}.trajectory_t", None, None, MAX_SAMPLES)
    for f in TRAJECTORY_FIELDS[1:]:
        _array(getattr(r, f), where, f"{key}.{f}", 14, m)
    if np.any(np.diff(r.trajectory_t) <= 0):
        raise _fail(where, f"{key}.trajectory_t", "sample times must be strictly increasing")


def _check_session(s: Session, where: str) -> None:
    _check_metadata(s, where)
    labels: set[str] = set()
    for i, r in enumerate(s.results):
        if not isinstance(r, MotionResult):
            raise _fail(where, f"results[{i}]", f"expected a MotionResult, got {type(r).__name__}")
        _check_result(r, where, f"results[{i}]")
        if r.label in labels:
            raise _fail(where, f"results[{i}].label", f"duplicate label {r.label!r}")
        labels.add(r.label)


# ---------------------------------------------------------------------------------------------------------- save


def save_session(session: Session, directory: str | os.PathLike[str]) -> Path:
    """Validate `session` and write it to `directory` (created if missing); return the JSON's path.

    Writes `<name>.json`, `<name>.npz` and one `<name>.<label>.trajectory.csv` per retimed result, and removes
    trajectory CSVs of this name whose result is gone. All or nothing: on failure the previous files are intact.
    """
    where = f"session {session.name!r}"
    _check_session(session, where)
    folder = Path(directory)
    name = session.name
    arrays: dict[str, np.ndarray] = {}
    csvs: dict[Path, bytes] = {}
    entries = []
    for i, r in enumerate(session.results):
        arrays.update({f"r{i}_{f}": np.ascontiguousarray(a) for f, a in r.arrays().items()})
        csv = None
        if r.has_trajectory:
            data = _csv_bytes(r)
            csv_path = folder / f"{name}.{r.label}.trajectory.csv"
            csvs[csv_path] = data
            csv = {"file": csv_path.name, "sha256": hashlib.sha256(data).hexdigest()}
        entries.append({
            "label": r.label, "rows": len(r.q), "chart": r.u is not None,
            "samples": len(r.trajectory_t) if r.has_trajectory else None,
            "lengths": {k: float(v) for k, v in r.lengths.items()},
            "timings": {k: float(v) for k, v in r.timings.items()}, "csv": csv,
        })
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    npz = buffer.getvalue()
    if len(npz) > MAX_NPZ_BYTES:
        raise SessionError(f"{where}: arrays take {len(npz)} bytes; sessions are limited to {MAX_NPZ_BYTES}")
    doc = {
        "schema_version": session.schema_version, "name": name, "scene_path": session.scene_path,
        "scene_hash": session.scene_hash, "start": session.start, "goal": session.goal,
        "representation": session.representation, "metric": session.metric, "settings": session.settings,
        "seed": session.seed,
        "arrays": {"file": f"{name}.npz", "sha256": hashlib.sha256(npz).hexdigest(), "bytes": len(npz)},
        "results": entries,
    }
    text = (json.dumps(doc, indent=2, allow_nan=False) + "\n").encode("utf-8")
    if len(text) > MAX_JSON_BYTES:
        raise SessionError(f"{where}: the JSON would take {len(text)} bytes; the limit is {MAX_JSON_BYTES}")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        stale = [p for p in folder.glob(f"{name}.*.trajectory.csv")
                 if p not in csvs and _NAME.fullmatch(p.name.split(".")[1]) and p.name.count(".") == 3]
    except OSError as exc:
        raise SessionError(f"{where}: cannot use folder {folder}: {exc.strerror or exc}") from exc
    plan: list[tuple[Path, bytes | None]] = [(folder / f"{name}.npz", npz), *csvs.items()]
    plan += [(p, None) for p in stale] + [(folder / f"{name}.json", text)]
    _commit(plan, where)
    return folder / f"{name}.json"


def _csv_bytes(r: MotionResult) -> bytes:
    """The trajectory as CSV (M + 1 lines); `repr` prints the shortest decimal that parses back bit-exactly."""
    data = np.column_stack([r.trajectory_t, r.trajectory_q, r.trajectory_dq, r.trajectory_ddq])
    lines = [CSV_HEADER, *(",".join(map(repr, row)) for row in data.tolist())]
    return ("\n".join(lines) + "\n").encode("ascii")


def _commit(plan: list[tuple[Path, bytes | None]], where: str) -> None:
    """`files.commit_files` raising SessionError: all or nothing, the previous files intact on failure."""
    commit_files(plan, where, SessionError)


# ---------------------------------------------------------------------------------------------------------- load


def load_session(json_path: str | os.PathLike[str], scene: Scene | None = None) -> Session:
    """Load and validate a session; with `scene`, also require that it is the scene the session was planned on.

    Raises SessionError naming the file and the problem for anything it cannot trust. Never executes code.
    """
    path = Path(json_path)
    where = str(path)
    doc = _read_json(path)
    session, entries, expected = _parse_document(doc, where)
    npz_path = path.parent / f"{session.name}.npz"
    raw = _read_bounded(npz_path, MAX_NPZ_BYTES, "NPZ")
    if hashlib.sha256(raw).hexdigest() != doc["arrays"]["sha256"]:
        raise SessionError(f"{npz_path}: sha256 does not match the one recorded in {path}; the arrays were changed "
                           "or belong to another save")
    arrays = _read_npz(raw, expected, str(npz_path))
    for i, entry in enumerate(entries):
        fields = {f: arrays.get(f"r{i}_{f}") for f in ARRAY_FIELDS}
        session.results.append(MotionResult(label=entry["label"], lengths=entry["lengths"],
                                            timings=entry["timings"], **fields))
    _check_session(session, where)
    for r in session.results:
        r.lengths = {k: float(v) for k, v in r.lengths.items()}
        r.timings = {k: float(v) for k, v in r.timings.items()}
    if scene is not None:
        try:
            actual = scene.content_hash()
        except OSError as exc:
            raise SessionError(f"{where}: cannot read scene file {scene.path} to check it: {exc.strerror}") from exc
        if actual != session.scene_hash:
            raise SessionError(f"{where}: the scene changed since this session was saved: {scene.path} has sha256 "
                               f"{actual[:12]}..., the session was planned on {session.scene_hash[:12]}... "
                               f"({session.scene_path}); load the original scene file or plan again")
        for key in ("start", "goal"):
            if getattr(session, key) not in scene.compartments:
                raise SessionError(f"{where}: {key} {getattr(session, key)!r} is not a compartment of {scene.path} "
                                   f"({', '.join(scene.compartments)})")
    return session


def _read_bounded(path: Path, limit: int, what: str) -> bytes:
    """The bytes of a regular file of at most `limit` bytes (`files.read_bytes_capped`, raising SessionError)."""
    return read_bytes_capped(path, limit, what, SessionError)


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"duplicate key {k!r}")
        out[k] = v
    return out


def _no_constant(name: str) -> None:
    raise ValueError(f"{name} is not a number JSON allows")


def _read_json(path: Path) -> dict[str, Any]:
    raw = _read_bounded(path, MAX_JSON_BYTES, "session")
    try:
        doc = json.loads(raw.decode("utf-8"), object_pairs_hook=_unique_keys, parse_constant=_no_constant)
    except UnicodeDecodeError as exc:
        raise SessionError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except (ValueError, RecursionError) as exc:
        raise SessionError(f"{path}: not valid JSON (truncated or corrupt?): {exc}") from None
    if not isinstance(doc, dict):
        raise SessionError(f"{path}: expected a JSON object at the top level, got {type(doc).__name__}")
    return doc


def _keys(obj: object, keys: set[str], where: str, key: str) -> dict[str, Any]:
    if not isinstance(obj, dict):
        raise _fail(where, key, f"expected an object, got {type(obj).__name__}")
    if missing := sorted(keys - obj.keys()):
        raise _fail(where, key, f"missing {', '.join(missing)}")
    if extra := sorted(obj.keys() - keys):
        raise _fail(where, key, f"unknown {', '.join(extra)} (allowed: {', '.join(sorted(keys))})")
    return obj


def _parse_document(doc: dict[str, Any], where: str) -> tuple[Session, list[dict[str, Any]], dict[str, tuple]]:
    """The session's metadata (results still empty), the result entries, and the NPZ shapes they declare."""
    if "schema_version" not in doc:
        raise _fail(where, "schema_version", "missing (is this a workbench session file?)")
    version = doc["schema_version"]
    if not _is_int(version) or version != SCHEMA_VERSION:
        raise _fail(where, "schema_version", f"this workbench reads version {SCHEMA_VERSION}, got {version!r}")
    _keys(doc, _TOP_KEYS, where, "top level")
    meta = {k: doc[k] for k in _TOP_KEYS - {"arrays", "results"}}
    session = Session(**meta)
    _check_metadata(session, where)
    arrays = _keys(doc["arrays"], {"file", "sha256", "bytes"}, where, "arrays")
    if arrays["file"] != f"{session.name}.npz":
        raise _fail(where, "arrays.file", f"must be {session.name}.npz (same folder), got {arrays['file']!r}")
    if not isinstance(arrays["sha256"], str) or not _SHA256.fullmatch(arrays["sha256"]):
        raise _fail(where, "arrays.sha256", f"expected 64 lowercase hex digits, got {arrays['sha256']!r}")
    _int(arrays["bytes"], where, "arrays.bytes", 0, MAX_NPZ_BYTES)
    entries = doc["results"]
    if not isinstance(entries, list) or len(entries) > MAX_RESULTS:
        raise _fail(where, "results", f"expected a list of at most {MAX_RESULTS} results")
    expected: dict[str, tuple] = {}
    for i, entry in enumerate(entries):
        key = f"results[{i}]"
        _keys(entry, _RESULT_KEYS, where, key)
        label = _label(entry["label"], where, f"{key}.label")
        n = _int(entry["rows"], where, f"{key}.rows", MIN_ROWS, MAX_ROWS)
        if not isinstance(entry["chart"], bool):
            raise _fail(where, f"{key}.chart", f"expected true or false, got {entry['chart']!r}")
        expected[f"r{i}_q"] = (n, 14)
        if entry["chart"]:
            expected[f"r{i}_u"] = (n, 8)
        if (entry["samples"] is None) != (entry["csv"] is None):
            raise _fail(where, key, "samples and csv must both be null or both be set")
        if entry["samples"] is not None:
            m = _int(entry["samples"], where, f"{key}.samples", MIN_ROWS, MAX_SAMPLES)
            expected.update({f"r{i}_trajectory_t": (m,), **{f"r{i}_{f}": (m, 14) for f in TRAJECTORY_FIELDS[1:]}})
            csv = _keys(entry["csv"], {"file", "sha256"}, where, f"{key}.csv")
            if csv["file"] != f"{session.name}.{label}.trajectory.csv":
                raise _fail(where, f"{key}.csv.file", f"must be {session.name}.{label}.trajectory.csv, "
                                                      f"got {csv['file']!r}")
            if not isinstance(csv["sha256"], str) or not _SHA256.fullmatch(csv["sha256"]):
                raise _fail(where, f"{key}.csv.sha256", f"expected 64 lowercase hex digits, got {csv['sha256']!r}")
    return session, entries, expected


def _read_npz(raw: bytes, expected: dict[str, tuple], where: str) -> dict[str, np.ndarray]:
    """Arrays of an NPZ held in memory: exactly the `expected` members, float64 and of the expected shapes."""
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as zf:
            names = zf.namelist()
            if len(set(names)) != len(names) or not all(n.endswith(".npy") for n in names):
                raise SessionError(f"{where}: unexpected or duplicate members in the archive: {names[:10]}")
            present = {n[:-4] for n in names}
            if missing := sorted(expected.keys() - present):
                raise SessionError(f"{where}: missing array(s) {', '.join(missing)}")
            if extra := sorted(present - expected.keys()):
                raise SessionError(f"{where}: unexpected array(s) {', '.join(extra[:10])}")
            for key, shape in expected.items():
                with zf.open(f"{key}.npy") as fh:
                    version = np.lib.format.read_magic(fh)
                    if version == (1, 0):
                        actual, _, dtype = np.lib.format.read_array_header_1_0(fh)
                    elif version == (2, 0):
                        actual, _, dtype = np.lib.format.read_array_header_2_0(fh)
                    else:
                        raise SessionError(f"{where}: array {key}: unsupported .npy format version {version}")
                if dtype.hasobject:
                    raise SessionError(f"{where}: array {key} holds Python objects (pickled data); refusing it")
                if dtype != np.float64:
                    raise SessionError(f"{where}: array {key} has dtype {dtype}, expected float64")
                if tuple(actual) != shape:
                    raise SessionError(f"{where}: array {key} has shape {tuple(actual)}, the session declares {shape}")
        with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
            return {key: np.ascontiguousarray(npz[key]) for key in expected}
    except SessionError:
        raise
    except Exception as exc:  # a hostile archive can make zipfile, zlib or numpy raise almost anything
        raise SessionError(f"{where}: corrupt NPZ archive ({type(exc).__name__}: {exc})") from None


MOTION_ROWS_VERSION = 1  # settings["motion_rows_version"]: the layout of settings["motions"]


def _is_compartment_name(value: object) -> bool:
    return isinstance(value, str) and _COMPARTMENT.fullmatch(value) is not None


def session_from_motions(motions: list[Motion], scene: Scene, name: str = "session") -> Session:
    """A session holding `motions` (`workbench.motion.Motion`, successful, between named compartments). The
    top-level problem and settings are the first motion's request; each motion's own problem travels in
    `settings["motions"]` as `[label, start, goal, representation, metric, smoothed, budget, seed]` (sessions hold
    JSON scalars and lists only), so motions of different problems share one session."""
    if not motions:
        raise SessionError("nothing to save: plan a motion first")
    labels = [m.label for m in motions]
    if len(set(labels)) != len(labels):
        raise SessionError(f"motion labels must be unique in a session, got {labels}")
    for m in motions:
        if not m.success:
            raise SessionError(f"motion {m.label} has no path ({m.message}); only successful motions are saved")
        if not (_is_compartment_name(m.request.start) and _is_compartment_name(m.request.goal)):
            raise SessionError(f"motion {m.label} starts or ends at a configuration or book pose, not a compartment "
                               "of the scene; a session stores motions between named compartments (add the pose "
                               "to the scene as a compartment and run `workbench scene resolve`)")
    req = motions[0].request
    rows = [[m.label, m.request.start, m.request.goal, m.representation, m.metric, bool(m.smoothed),
             float(m.request.budget), int(m.request.seed)] for m in motions]
    settings = {"budget": float(req.budget), "postprocess": bool(req.postprocess), "restarts": int(req.restarts),
                "iterations": int(motions[0].iterations), "motion_rows_version": MOTION_ROWS_VERSION,
                "motions": rows}
    if req.max_iterations is not None:
        settings["max_iterations"] = int(req.max_iterations)
    return Session(scene_path=str(scene.path), scene_hash=scene.content_hash(), start=req.start, goal=req.goal,
                   representation=req.representation, metric=req.metric, settings=settings, seed=int(req.seed),
                   results=[result_of(m) for m in motions], name=check_name(name))


def result_of(motion: Motion) -> MotionResult:
    """A motion's stored form: its configurations, its planning points when they are not the configurations
    (chart parameters u), lengths, timings and the trajectory's arrays."""
    t = motion.trajectory
    path = np.asarray(motion.path, dtype=np.float64)
    return MotionResult(
        label=check_name(motion.label, "motion label"), q=np.ascontiguousarray(motion.q, dtype=np.float64),
        u=np.ascontiguousarray(path) if path.shape[1:] != (14,) else None,
        lengths={k: float(motion.lengths[k]) for k in LENGTH_KEYS},
        timings={k: float(v) for k, v in motion.timings.items()},
        **({} if t is None else {"trajectory_t": np.ascontiguousarray(t.t), "trajectory_q": np.ascontiguousarray(t.q),
                                 "trajectory_dq": np.ascontiguousarray(t.dq),
                                 "trajectory_ddq": np.ascontiguousarray(t.ddq)}))


def with_motion(session: Session, motion: Motion) -> Session:
    """`session` with `motion` added as a result, replacing the result of the same label (and its problem row)."""
    existing = session.settings.get("motions")
    rows = [r for r in existing if isinstance(r, list) and r and r[0] != motion.label] \
        if isinstance(existing, list) else []
    if "motions" in session.settings:
        rows.append([motion.label, motion.request.start, motion.request.goal, motion.representation, motion.metric,
                     bool(motion.smoothed), float(motion.request.budget), int(motion.request.seed)])
        session.settings = {**session.settings, "motions": rows}
    session.results = [r for r in session.results if r.label != motion.label] + [result_of(motion)]
    return session


def _motion_rows(session: Session) -> dict[str, list]:
    rows = session.settings.get("motions")
    out: dict[str, list] = {}
    if not isinstance(rows, list):
        return out
    for row in rows:
        ok = (isinstance(row, list) and len(row) == 8 and isinstance(row[0], str) and _is_compartment_name(row[1])
              and _is_compartment_name(row[2]) and row[1] != row[2] and row[3] in REPRESENTATIONS
              and row[4] in metrics_for(row[3]) and isinstance(row[5], bool)
              and _is_number(row[6]) and _is_int(row[7]) and 0 <= row[7] < 2**64)
        if ok:
            out[row[0]] = row
    return out


def motions_from_session(session: Session, ws) -> list[Motion]:
    """The motions of a loaded session as `workbench.motion.Motion` records (their requests rebuilt from each
    result's row in `settings["motions"]`, or the session's own problem); an explicit result saved without chart
    parameters gets them from the chart of its configurations. SessionError if a result cannot be restored."""
    from workbench.motion import Motion
    from workbench.planning.request import PlanRequest
    from workbench.timing import Trajectory

    rows = _motion_rows(session)
    budget = session.settings.get("budget", 10.0)
    budget = float(budget) if _is_number(budget) and 0 < float(budget) <= 3600 else 10.0
    out = []
    for r in session.results:
        row = rows.get(r.label) or [r.label, session.start, session.goal, session.representation, session.metric,
                                    r.label == "smoothed", budget, int(session.seed)]
        _, start, goal, representation, metric, smoothed, row_budget, seed = row
        request = PlanRequest(start, goal, representation, metric, min(max(float(row_budget), 1e-3), 3600.0),
                              int(seed), scene_path=session.scene_path)
        try:
            path = ws.manifold(representation).path_from_stored(r.q, r.u)
        except WorkbenchError as exc:
            raise SessionError(f"result {r.label}: its configurations are outside the chart ({exc})") from None
        traj = None if not r.has_trajectory else Trajectory(r.trajectory_t, r.trajectory_q, r.trajectory_dq,
                                                              r.trajectory_ddq, float(r.trajectory_t[-1]))
        out.append(Motion(request, True, "loaded", path, r.q, dict(r.lengths), dict(r.timings), label=r.label,
                          trajectory=traj, smoothed=bool(smoothed)))
    return out
