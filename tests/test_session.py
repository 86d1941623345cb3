import dataclasses
import hashlib
import json
import os
import pathlib

import numpy as np
import pytest

from workbench import session as sm
from workbench.errors import SessionError, WorkbenchError
from workbench.scene import DEFAULT_SCENE, load_scene
from workbench.session import CSV_HEADER, MotionResult, Session, load_session, save_session


@pytest.fixture(scope="module")
def scene():
    return load_scene()


def make_session(scene_hash: str, seed: int = 0, name: str = "demo") -> Session:
    rng = np.random.default_rng(seed)
    q = rng.uniform(-2.8, 2.8, (50, 14))
    q[0, 0], q[1, 1], q[2, 2] = -0.0, 1e-300, 0.1  # values whose text form is easy to get wrong
    m = 120
    planned = MotionResult("planned", q, u=rng.uniform(-1, 1, (50, 8)),
                           lengths={"euclidean": 3.25, "kinetic": 1.0 / 3.0}, timings={"plan": 0.5})
    smoothed = MotionResult(
        "smoothed", rng.uniform(-2.8, 2.8, (40, 14)), lengths={"euclidean": 2.5, "kinetic": 0.75},
        timings={"smooth": 1.25, "retime": 0.125},
        trajectory_t=np.linspace(0.0, 1.19, m), trajectory_q=rng.normal(size=(m, 14)),
        trajectory_dq=rng.normal(size=(m, 14)), trajectory_ddq=rng.normal(size=(m, 14)) * 1e3,
    )
    return Session(
        scene_path=str(DEFAULT_SCENE), scene_hash=scene_hash, start="B", goal="T", representation="explicit",
        metric="kinetic", settings={"budget": 2.5, "planner": "grrt", "weights": [1, 2.5, None, True, [3, "x"]]},
        seed=seed, results=[planned, smoothed], name=name,
    )


def snapshot(folder: pathlib.Path) -> dict[str, bytes]:
    """Every file under `folder` (hidden ones too) with its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def saved(tmp_path, scene):
    """A saved session in tmp_path/s: (session, json path)."""
    original = make_session(scene.content_hash())
    return original, save_session(original, tmp_path / "s")


def test_round_trip_is_exact(saved, scene):
    original, path = saved
    assert sorted(p.name for p in path.parent.iterdir()) == ["demo.json", "demo.npz", "demo.smoothed.trajectory.csv"]
    loaded = load_session(path, scene=scene)
    assert loaded == original
    for a, b in zip(original.results, loaded.results, strict=True):
        assert a.arrays().keys() == b.arrays().keys()
        for key, arr in a.arrays().items():
            assert b.arrays()[key].dtype == np.float64 and b.arrays()[key].tobytes() == arr.tobytes(), key
    assert loaded.settings == original.settings and isinstance(loaded.seed, int)

    lines = (path.parent / "demo.smoothed.trajectory.csv").read_text().splitlines()
    assert lines[0] == CSV_HEADER
    assert lines[0].split(",")[:3] == ["t", "q0", "q1"] and lines[0].split(",")[-1] == "ddq13"
    assert len(lines) == 121 and len(CSV_HEADER.split(",")) == 43
    r = original.results[1]
    table = np.loadtxt(path.parent / "demo.smoothed.trajectory.csv", delimiter=",", skiprows=1)
    expected = np.column_stack([r.trajectory_t, r.trajectory_q, r.trajectory_dq, r.trajectory_ddq])
    assert table.tobytes() == expected.tobytes()


def test_json_holds_metadata_only(saved):
    _, path = saved
    doc = json.loads(path.read_text())
    assert doc["schema_version"] == 1
    assert set(doc["results"][0]) == {"label", "rows", "chart", "samples", "lengths", "timings", "csv"}
    assert doc["results"][1]["csv"]["file"] == "demo.smoothed.trajectory.csv"
    with np.load(path.parent / "demo.npz", allow_pickle=False) as npz:
        assert sorted(npz.files) == sorted(["r0_q", "r0_u", "r1_q", "r1_trajectory_t", "r1_trajectory_q",
                                            "r1_trajectory_dq", "r1_trajectory_ddq"])


def test_session_without_results_round_trips(tmp_path, scene):
    empty = dataclasses.replace(make_session(scene.content_hash()), results=[], metric="flat")
    assert load_session(save_session(empty, tmp_path)) == empty


# ---- hostile files: each must give SessionError naming the file and leave every file byte-identical


def edit_json(path: pathlib.Path, change) -> None:
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc))


def rewrite_npz(path: pathlib.Path, **changes) -> None:
    """Replace arrays of the session's NPZ (pickling allowed, as an attacker would) and re-record its hash."""
    npz_path = path.with_suffix(".npz")
    with np.load(npz_path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays.update(changes)
    np.savez(npz_path, **arrays)
    data = npz_path.read_bytes()
    edit_json(path, lambda d: d["arrays"].update(sha256=hashlib.sha256(data).hexdigest(), bytes=len(data)))


def nan_array(path):
    q = np.zeros((50, 14))
    q[7, 3] = np.nan
    rewrite_npz(path, r0_q=q)


def set_key(*keys, value):
    def change(doc):
        target = doc
        for k in keys[:-1]:
            target = target[k]
        target[keys[-1]] = value
    return lambda path: edit_json(path, change)


class Touch:
    """Unpickling this would create a file: proof that loading executes nothing."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return pathlib.Path.touch, (pathlib.Path(self.marker),)


def object_array(path):
    bad = np.empty((50, 14), dtype=object)
    bad[:] = Touch(path.parent / "PWNED")
    rewrite_npz(path, r0_q=bad)


def flip_npz_byte(path):
    npz = path.with_suffix(".npz")
    data = bytearray(npz.read_bytes())
    data[len(data) // 2] ^= 0xFF
    npz.write_bytes(bytes(data))


def declared_and_actual_huge(path):
    rewrite_npz(path, r0_q=np.zeros((200_001, 14)), r0_u=np.zeros((200_001, 8)))
    set_key("results", 0, "rows", value=200_001)(path)


def junk_npz(path):
    path.with_suffix(".npz").write_bytes(b"junk")
    edit_json(path, lambda d: d["arrays"].update(sha256=hashlib.sha256(b"junk").hexdigest()))


def with_trajectory_t(t):
    def apply(path):
        rewrite_npz(path, r1_trajectory_t=t)
    return apply


HOSTILE = [
    ("truncated json", lambda p: p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2]), "not valid JSON"),
    ("empty json", lambda p: p.write_bytes(b""), "not valid JSON"),
    ("not utf-8", lambda p: p.write_bytes(b"\xff\xfe{}"), "UTF-8"),
    ("not an object", lambda p: p.write_text("[1, 2, 3]"), "JSON object"),
    ("duplicate key", lambda p: p.write_text(p.read_text().replace('"goal": "T"', '"goal": "T", "goal": "M"')),
     "duplicate key"),
    ("NaN literal", lambda p: p.write_text(p.read_text().replace('"euclidean": 3.25', '"euclidean": NaN')),
     "NaN"),
    ("start is a number", set_key("start", value=5), "start"),
    ("not a compartment name", set_key("goal", value="T/../x"), "goal"),
    ("same start and goal", set_key("goal", value="B"), "goal"),
    ("unknown representation", set_key("representation", value="polar"), "representation"),
    ("unknown metric", set_key("metric", value="riemann"), "metric"),
    ("flat with implicit", lambda p: (set_key("representation", value="implicit")(p),
                                      set_key("metric", value="flat")(p)), "metric"),
    ("seed is a string", set_key("seed", value="7"), "seed"),
    ("seed is a bool", set_key("seed", value=True), "seed"),
    ("settings is a list", set_key("settings", value=[1]), "settings"),
    ("settings holds an object", set_key("settings", "budget", value={"a": 1}), "settings.budget"),
    ("length is a string", set_key("results", 0, "lengths", "kinetic", value="long"), "lengths.kinetic"),
    ("length missing", lambda p: edit_json(p, lambda d: d["results"][0]["lengths"].pop("kinetic")), "lengths"),
    ("negative timing", set_key("results", 0, "timings", "plan", value=-1.0), "timings.plan"),
    ("bad scene hash", set_key("scene_hash", value="abc"), "scene_hash"),
    ("wrong schema version", set_key("schema_version", value=2), "schema_version"),
    ("schema version as string", set_key("schema_version", value="1"), "schema_version"),
    ("missing schema version", lambda p: edit_json(p, lambda d: d.pop("schema_version")), "schema_version"),
    ("missing field", lambda p: edit_json(p, lambda d: d.pop("metric")), "missing metric"),
    ("unknown field", set_key("command", value="rm -rf /"), "unknown command"),
    ("name with ../", set_key("name", value="../demo"), "name"),
    ("name with slash", set_key("name", value="s/demo"), "name"),
    ("npz path outside", set_key("arrays", "file", value="../demo.npz"), "arrays.file"),
    ("label with ../", set_key("results", 0, "label", value="../../etc"), "label"),
    ("csv path outside", set_key("results", 1, "csv", "file", value="/tmp/x.csv"), "csv.file"),
    ("declared rows huge", set_key("results", 0, "rows", value=200_001), "rows"),
    ("declared samples huge", set_key("results", 1, "samples", value=10**9), "samples"),
    ("declared and actual rows huge", declared_and_actual_huge, "rows"),
    ("actual rows huge", lambda p: rewrite_npz(p, r0_q=np.zeros((200_001, 14))), "shape"),
    ("u of wrong width", lambda p: rewrite_npz(p, r0_u=np.zeros((50, 7))), "r0_u"),
    ("trajectory lengths disagree", lambda p: rewrite_npz(p, r1_trajectory_dq=np.zeros((119, 14))),
     "r1_trajectory_dq"),
    ("time not increasing", with_trajectory_t(np.zeros(120)), "strictly increasing"),
    ("NaN in array", nan_array, "NaN"),
    ("inf in trajectory", with_trajectory_t(np.full(120, np.inf)), "NaN or infinity"),
    ("integer array", lambda p: rewrite_npz(p, r0_q=np.zeros((50, 14), dtype=np.int64)), "float64"),
    ("object array", object_array, "Python objects"),
    ("extra array", lambda p: rewrite_npz(p, extra=np.zeros(3)), "unexpected array"),
    ("npz hash mismatch", flip_npz_byte, "sha256"),
    ("npz missing", lambda p: p.with_suffix(".npz").unlink(), "not found"),
    ("npz not a zip", junk_npz, "corrupt NPZ"),
]


@pytest.mark.parametrize(("case", "mutate", "phrase"), HOSTILE, ids=[h[0] for h in HOSTILE])
def test_hostile_session_is_refused(saved, case, mutate, phrase):
    _, path = saved
    mutate(path)
    before = snapshot(path.parent)
    with pytest.raises(SessionError) as info:
        load_session(path)
    message = str(info.value)
    assert phrase in message, message
    assert str(path.parent) in message, message
    assert snapshot(path.parent) == before
    assert not (path.parent / "PWNED").exists()
    assert isinstance(info.value, WorkbenchError)


def test_missing_and_oversized_files(tmp_path, saved, monkeypatch):
    with pytest.raises(SessionError, match="not found"):
        load_session(tmp_path / "absent.json")
    with pytest.raises(SessionError, match="not a file"):
        load_session(tmp_path)
    _, path = saved
    monkeypatch.setattr(sm, "MAX_JSON_BYTES", 100)
    with pytest.raises(SessionError, match="refusing anything over 100"):
        load_session(path)
    monkeypatch.setattr(sm, "MAX_JSON_BYTES", 10**7)
    monkeypatch.setattr(sm, "MAX_NPZ_BYTES", 1000)
    with pytest.raises(SessionError, match=r"arrays\.bytes: expected an integer in \[0, 1000\]"):
        load_session(path)
    set_key("arrays", "bytes", value=10)(path)  # lie about the size: the file itself is measured too
    with pytest.raises(SessionError, match=r"demo\.npz: NPZ file is \d+ bytes; refusing anything over 1000"):
        load_session(path)


def test_scene_change_is_detected(saved, scene, tmp_path):
    _, path = saved
    copy = tmp_path / "changed.toml"
    copy.write_text(DEFAULT_SCENE.read_text().replace("mass = 0.6", "mass = 0.7"))
    changed = load_scene(copy)
    before = snapshot(path.parent)
    with pytest.raises(SessionError, match="scene changed"):
        load_session(path, scene=changed)
    assert snapshot(path.parent) == before
    assert load_session(path, scene=scene).scene_hash == scene.content_hash()


def test_a_compartment_the_scene_lacks_is_refused(saved, scene):
    _, path = saved
    set_key("goal", value="X")(path)  # a well-formed name, but not a compartment of the scene
    load_session(path)  # without a scene there is nothing to check it against
    with pytest.raises(SessionError, match=r"goal 'X' is not a compartment of .*\(B, M, T\)"):
        load_session(path, scene=scene)


# ---- hostile sessions: save refuses them and leaves the previous files alone


def bad_q(q):
    return lambda s: dataclasses.replace(s, results=[dataclasses.replace(s.results[0], q=q)])


BAD_SESSIONS = [
    ("name with ../", lambda s: dataclasses.replace(s, name="../demo"), "name"),
    ("name with slash", lambda s: dataclasses.replace(s, name="a/b"), "name"),
    ("name with dot", lambda s: dataclasses.replace(s, name="a.b"), "name"),
    ("empty name", lambda s: dataclasses.replace(s, name=""), "name"),
    ("name too long", lambda s: dataclasses.replace(s, name="x" * 65), "name"),
    ("start is a number", lambda s: dataclasses.replace(s, start=5), "start"),
    ("flat with implicit", lambda s: dataclasses.replace(s, representation="implicit", metric="flat"), "metric"),
    ("wrong schema version", lambda s: dataclasses.replace(s, schema_version=2), "schema_version"),
    ("tuple in settings", lambda s: dataclasses.replace(s, settings={"a": (1, 2)}), "settings.a"),
    ("NaN in settings", lambda s: dataclasses.replace(s, settings={"a": [float("nan")]}), "settings.a[0]"),
    ("NaN in q", bad_q(np.full((50, 14), np.nan)), "NaN"),
    ("too many rows", bad_q(np.zeros((200_001, 14))), "rows"),
    ("one row", bad_q(np.zeros((1, 14))), "rows"),
    ("float32 q", bad_q(np.zeros((50, 14), dtype=np.float32)), "float64"),
    ("list q", bad_q([[0.0] * 14] * 50), "numpy array"),
    ("duplicate labels", lambda s: dataclasses.replace(s, results=[s.results[0], s.results[0]]), "duplicate"),
    ("half a trajectory", lambda s: dataclasses.replace(
        s, results=[dataclasses.replace(s.results[1], trajectory_ddq=None)]), "go together"),
    ("label with slash", lambda s: dataclasses.replace(
        s, results=[dataclasses.replace(s.results[1], label="a/b")]), "label"),
]


@pytest.mark.parametrize(("case", "spoil", "phrase"), BAD_SESSIONS, ids=[b[0] for b in BAD_SESSIONS])
def test_invalid_session_is_not_saved(saved, tmp_path, case, spoil, phrase):
    original, path = saved
    before = snapshot(tmp_path)
    with pytest.raises(SessionError, match="session") as info:
        save_session(spoil(original), path.parent)
    assert phrase in str(info.value), str(info.value)
    assert snapshot(tmp_path) == before


def changed_session(scene_hash: str) -> Session:
    """Differs from make_session in every file: new arrays, 'smoothed' loses its trajectory, 'retimed' gains one."""
    other = make_session(scene_hash, seed=1)
    traj = other.results[1]
    smoothed = dataclasses.replace(traj, trajectory_t=None, trajectory_q=None, trajectory_dq=None,
                                   trajectory_ddq=None)
    return dataclasses.replace(other, results=[other.results[0], smoothed, dataclasses.replace(traj, label="retimed")])


def test_resave_replaces_and_removes_stale_csv(saved, scene):
    _, path = saved
    other = changed_session(scene.content_hash())
    save_session(other, path.parent)
    assert sorted(p.name for p in path.parent.iterdir()) == ["demo.json", "demo.npz", "demo.retimed.trajectory.csv"]
    assert load_session(path) == other


@pytest.mark.parametrize("failing_call", [1, 2, 3])
def test_failed_save_leaves_previous_session_intact(saved, scene, monkeypatch, failing_call):
    original, path = saved
    before = snapshot(path.parent)
    real_replace, calls = os.replace, []

    def flaky_replace(src, dst):
        calls.append(dst)
        if len(calls) == failing_call:
            raise OSError(28, "No space left on device", str(dst))
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", flaky_replace)
    with pytest.raises(SessionError, match="No space left on device"):
        save_session(changed_session(scene.content_hash()), path.parent)
    monkeypatch.undo()
    assert snapshot(path.parent) == before  # no temp or backup files left either
    assert load_session(path) == original


def test_failed_first_save_leaves_nothing(tmp_path, scene, monkeypatch):
    def broken_replace(src, dst):
        raise OSError(13, "Permission denied", str(dst))

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(SessionError, match="Permission denied"):
        save_session(make_session(scene.content_hash()), tmp_path)
    assert snapshot(tmp_path) == {}


def test_failed_temp_write_leaves_previous_session_intact(saved, scene, monkeypatch):
    original, path = saved
    before = snapshot(path.parent)
    real_fsync, calls = os.fsync, []

    def flaky_fsync(fd):
        calls.append(fd)
        if len(calls) == 2:
            raise OSError(5, "Input/output error")
        return real_fsync(fd)

    monkeypatch.setattr(os, "fsync", flaky_fsync)
    with pytest.raises(SessionError, match="Input/output error"):
        save_session(changed_session(scene.content_hash()), path.parent)
    monkeypatch.undo()
    assert snapshot(path.parent) == before
    assert load_session(path) == original
