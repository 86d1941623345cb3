"""Hostile inputs: scenes, sessions, exports, uploads and websocket messages that must give a clear error (exit 2,
no traceback), never a hang, a crash or a poisoned server.

Command-line cases run `python -m workbench.cli` in a subprocess with a time limit and an address-space limit, so
an unbounded read fails fast instead of taking the machine down; in-process cases run under an alarm.
"""

from __future__ import annotations

import asyncio
import io
import os
import resource
import struct
import subprocess
import sys
import zipfile
from pathlib import Path

import msgspec
import numpy as np
import pytest
import viser
import websockets
from limits import alarm

from workbench.app import sessions as app_export
from workbench.errors import SceneError, SessionError, UploadError, WorkbenchError
from workbench.files import atomic_write, commit_files, read_bytes_capped, read_text_capped
from workbench.scene import DEFAULT_SCENE, load_scene
from workbench.session import MotionResult, Session, save_session

CASE_SECONDS = 120
CLI_SECONDS = 90
CLI_MEMORY = 6 * 1024**3  # bytes of address space for a CLI subprocess
ROOT = Path(__file__).resolve().parents[1]
SCENE_TEXT = DEFAULT_SCENE.read_text()


@pytest.fixture(autouse=True)
def time_limit():
    with alarm(CASE_SECONDS):
        yield


def _limits():
    resource.setrlimit(resource.RLIMIT_AS, (CLI_MEMORY, CLI_MEMORY))


def run_cli(*args, cwd=None, stdout=subprocess.PIPE):
    """(exit code, stdout, stderr) of the workbench command, killed after CLI_SECONDS."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "workbench.cli", *map(str, args)], cwd=cwd or ROOT, env=env,
                          stdout=stdout, stderr=subprocess.PIPE, text=True, timeout=CLI_SECONDS,
                          preexec_fn=_limits)
    return proc.returncode, proc.stdout, proc.stderr


def assert_clean_error(code, err, phrase=None):
    assert code == 2, err
    assert "Traceback" not in err and err.startswith("error: "), err
    if phrase is not None:
        assert phrase in err, err


# ------------------------------------------------------------------------------------------------------ files


def test_capped_reader_refuses_what_is_not_a_regular_file(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    link = tmp_path / "zero"
    link.symlink_to("/dev/zero")
    for path, kind in ((fifo, "FIFO"), (Path("/dev/zero"), "character device"), (link, "character device"),
                       (tmp_path, "folder")):
        with pytest.raises(WorkbenchError, match=f"not a file: it is an? {kind}"):
            read_bytes_capped(path, 100)
    big = tmp_path / "big"
    big.write_bytes(b"x" * 101)
    with pytest.raises(SceneError, match="refusing anything over 100"):
        read_bytes_capped(big, 100, "scene", SceneError)
    assert read_bytes_capped(big, 101) == b"x" * 101
    ok = tmp_path / "ok"
    ok.symlink_to(big)  # a symlink to a regular file is fine
    assert read_text_capped(ok, 1000) == "x" * 101
    (tmp_path / "latin").write_bytes(b"\xff")
    with pytest.raises(WorkbenchError, match="not UTF-8"):
        read_text_capped(tmp_path / "latin", 10)


def test_one_atomic_writer(tmp_path, monkeypatch):
    target = tmp_path / "a.txt"
    atomic_write(target, "one")
    atomic_write(target, b"two")
    assert target.read_text() == "two"
    real = os.replace

    def failing(src, dst):
        if Path(dst).name == "b.txt":
            raise OSError(28, "No space left on device", str(dst))
        return real(src, dst)

    monkeypatch.setattr(os, "replace", failing)
    with pytest.raises(WorkbenchError, match="No space left"):
        commit_files([(target, b"three"), (tmp_path / "b.txt", b"new")], "test")
    monkeypatch.undo()
    assert target.read_text() == "two"  # rolled back
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]  # no temp or backup files


def test_writers_share_the_one_implementation():
    import inspect

    from workbench import hardware, scene, session
    from workbench.app import replay, sessions

    for module in (hardware, scene, session, sessions, replay):
        source = inspect.getsource(module)
        assert "mkstemp" not in source and "os.replace" not in source, module.__name__


# ------------------------------------------------------------------------------------------------------ scenes


def _scene(tmp_path, text, name="scene.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


SCENE_CASES = {
    "400-digit integer": (SCENE_TEXT.replace("mass = 0.6", "mass = " + "9" * 400, 1), "book.mass"),
    "400-digit in a vector": (SCENE_TEXT.replace("base_xyz = [0.0, 0.36, 0.0]", "base_xyz = [" + "9" * 400
                                                 + ", 0.36, 0.0]", 1), "too large"),
    "5000-digit integer": (SCENE_TEXT.replace("mass = 0.6", "mass = " + "9" * 5000, 1), "cannot read a value"),
    "400-digit version": (SCENE_TEXT.replace("schema_version = 1", "schema_version = " + "9" * 400, 1),
                          "characters)"),
    "200k nested brackets": (SCENE_TEXT + "\nx = " + "[" * 200_000 + "]" * 200_000 + "\n", "nested too deeply"),
    "base at 1e308 m": (SCENE_TEXT.replace("base_xyz = [0.0, 0.36, 0.0]", "base_xyz = [1e308, 0.36, 0.0]", 1),
                        "must lie within"),
    "URDF of another robot": (SCENE_TEXT.replace('urdf = "panda_description/urdf/panda.urdf"',
                                                 'urdf = "ur_description/urdf/ur5_robot.urdf"', 1),
                              "not a Franka Panda URDF"),
}


@pytest.mark.parametrize("case", list(SCENE_CASES))
def test_hostile_scene_is_a_scene_error(tmp_path, case):
    text, phrase = SCENE_CASES[case]
    assert text != SCENE_TEXT
    with pytest.raises(SceneError, match=phrase.replace("(", r"\(").replace(")", r"\)")):
        load_scene(_scene(tmp_path, text))


def test_hostile_scenes_on_the_command_line(tmp_path):
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    link = tmp_path / "zero.toml"
    link.symlink_to("/dev/zero")
    cases = [("/dev/zero", "not a file"), (fifo, "not a file"), (link, "not a file"),
             (_scene(tmp_path, SCENE_CASES["200k nested brackets"][0], "nested.toml"), "nested too deeply"),
             (_scene(tmp_path, SCENE_CASES["base at 1e308 m"][0], "far.toml"), "must lie within"),
             (_scene(tmp_path, SCENE_CASES["URDF of another robot"][0], "ur.toml"), "not a Franka Panda URDF")]
    for scene, phrase in cases:
        code, _, err = run_cli("--scene", scene, "scene", "check")
        assert_clean_error(code, err, phrase)


# ------------------------------------------------------------------------------------------------------ sessions


@pytest.fixture(scope="module")
def chart_session(ws, tmp_path_factory):
    """A small explicit M->T session (two waypoints, no planning) and the same with a waypoint off the chart."""
    folder = tmp_path_factory.mktemp("sessions")
    scene = ws.scene
    q0, q1 = scene.compartments["M"].q, scene.compartments["T"].q
    u = np.array([ws.explicit.chart(q0), ws.explicit.chart(q1)])
    q = np.array([q0, q1])

    def session(name, u):
        return Session(scene_path=str(scene.path), scene_hash=scene.content_hash(), start="M", goal="T",
                       representation="explicit", metric="euclidean", name=name,
                       results=[MotionResult("planned", q=q, u=u, lengths={"euclidean": 1.0, "kinetic": 1.0})])

    off = u.copy()
    off[1, 0] = 10.0  # joint 1 of the left arm far beyond its range: outside the chart
    return {"good": save_session(session("chord", u), folder), "off": save_session(session("offchart", off), folder)}


def test_session_off_the_chart_is_an_error_for_every_command(chart_session, tmp_path):
    path = chart_session["off"]
    for args in (["validate", path], ["export", path, "--out", tmp_path / "out"], ["smooth", path]):
        code, _, err = run_cli(*args)
        assert_clean_error(code, err, "outside the explicit chart")


def test_sessions_and_exports_pointing_at_devices_or_fifos(chart_session, tmp_path):
    good = chart_session["good"]
    # a session JSON that is a symlink to /dev/zero, or a FIFO
    zero = tmp_path / "zero.json"
    zero.symlink_to("/dev/zero")
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    for path in (zero, fifo):
        for args in (["validate", path], ["export", path, "--out", tmp_path / "o"], ["smooth", path]):
            code, _, err = run_cli(*args)
            assert_clean_error(code, err, "not a file")
    # a session whose NPZ is a FIFO
    folder = tmp_path / "npzfifo"
    folder.mkdir()
    (folder / good.name).write_bytes(good.read_bytes())
    os.mkfifo(folder / good.with_suffix(".npz").name)
    code, _, err = run_cli("validate", folder / good.name)
    assert_clean_error(code, err, "not a file")
    # an export folder whose files point at /dev/zero (metadata.json too)
    export_dir = tmp_path / "export"
    export_dir.mkdir()
    for name in ("metadata.json",):
        (export_dir / name).symlink_to("/dev/zero")
    code, _, err = run_cli("validate", export_dir)
    assert_clean_error(code, err, "not a file")


def test_validated_export_with_device_members(ws, chart_session, tmp_path):
    """A real export whose CSV is replaced by a FIFO and whose NPZ by a /dev/zero link."""
    from workbench import hardware

    out = hardware.export_session(chart_session["good"], tmp_path / "out")
    (out / "left.csv").unlink()
    os.mkfifo(out / "left.csv")
    code, _, err = run_cli("validate", out)
    assert_clean_error(code, err, "left.csv: not a file")
    (out / "left.csv").unlink()
    (out / "left.csv").write_bytes((out / "right.csv").read_bytes())
    (out / "right.npz").unlink()
    (out / "right.npz").symlink_to("/dev/zero")
    code, _, err = run_cli("validate", out)
    assert_clean_error(code, err, "not a file")


def test_validate_into_a_closed_pipe(chart_session):
    """`workbench validate X | head -1`: no BrokenPipeError traceback, exit 2."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "workbench.cli", "validate", str(chart_session["good"])],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            preexec_fn=_limits)
    proc.stdout.close()  # the reader went away before anything was written
    try:
        err = proc.stderr.read().decode()
        code = proc.wait(timeout=CLI_SECONDS)
    finally:
        proc.kill()
    assert_clean_error(code, err, "broken pipe")


# ------------------------------------------------------------------------------------------------------ uploads


def _zip(members: dict[str, bytes], method=zipfile.ZIP_DEFLATED) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=method) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return buf.getvalue()


def _session_members(json_path: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in json_path.parent.iterdir()
            if p.name.startswith(f"{json_path.stem}.") and p.is_file()}


def _patch_headers(data: bytes, flag_or: int = 0, method: int | None = None) -> bytes:
    """Set flag bits / the compression method in every local and central header of a ZIP."""
    raw = bytearray(data)
    for sig, flag_at, method_at in ((b"PK\x03\x04", 6, 8), (b"PK\x01\x02", 8, 10)):
        at = raw.find(sig)
        while at != -1:
            flags = struct.unpack_from("<H", raw, at + flag_at)[0]
            struct.pack_into("<H", raw, at + flag_at, flags | flag_or)
            if method is not None:
                struct.pack_into("<H", raw, at + method_at, method)
            at = raw.find(sig, at + 4)
    return bytes(raw)


def test_upload_round_trip_keeps_trajectory_csvs(ws, tmp_path):
    from workbench import hardware
    from workbench.geometry.paths import dense_configurations
    from workbench.timing import retime

    scene = ws.scene
    q0, q1 = scene.compartments["M"].q, scene.compartments["T"].q
    u = np.array([ws.explicit.chart(q0), ws.explicit.chart(q1)])
    traj = retime(dense_configurations(ws.explicit, u), ws.robot.limits)
    session = Session(scene_path=str(scene.path), scene_hash=scene.content_hash(), start="M", goal="T",
                      representation="explicit", metric="euclidean", name="timed",
                      results=[MotionResult("planned", q=np.array([q0, q1]), u=u,
                                            lengths={"euclidean": 1.0, "kinetic": 1.0}, trajectory_t=traj.t,
                                            trajectory_q=traj.q, trajectory_dq=traj.dq, trajectory_ddq=traj.ddq)])
    folder = tmp_path / "sessions" / "timed"
    path = save_session(session, folder)
    assert (folder / "timed.planned.trajectory.csv").is_file()
    data = app_export.bundle(folder, "timed")
    assert "timed.planned.trajectory.csv" in zipfile.ZipFile(io.BytesIO(data)).namelist()
    loaded = app_export.read_upload("timed.zip", data, tmp_path / "sessions")
    assert (loaded.parent / "timed.planned.trajectory.csv").read_bytes() == \
        (folder / "timed.planned.trajectory.csv").read_bytes()
    # a zipped session folder (members inside timed/, with its folder entry) is accepted too
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("timed/", b"")
        for name, content in _session_members(path).items():
            zf.writestr(f"timed/{name}", content)
    again = app_export.read_upload("folder.zip", buf.getvalue(), tmp_path / "sessions")
    assert again != loaded and again.is_file()
    assert hardware.validate(again).samples == len(traj.t)


@pytest.fixture
def members(chart_session):
    return _session_members(chart_session["good"])


def _no_partial(sessions: Path) -> None:
    uploads = sessions / "uploads"
    assert not uploads.exists() or not list(uploads.iterdir()), list(uploads.iterdir())


@pytest.mark.parametrize("case", ["zip bomb", "total unpacked cap", "member count", "encrypted", "deflate64",
                                  "lying size", "over the upload cap", "foreign member", "traversal"])
def test_hostile_upload_is_refused_and_leaves_nothing(members, tmp_path, monkeypatch, case):
    sessions = tmp_path / "sessions"
    name = next(n for n in members if n.endswith(".json"))[:-5]
    if case == "zip bomb":
        data = _zip({**members, f"{name}.html": b"\0" * (40 * 1024 * 1024)})  # ~40 KB unpacking to 40 MB
        assert len(data) < 1024 * 1024 and len(data) * app_export.MAX_UNPACK_RATIO + app_export.UNPACK_SLACK < 40e6
        phrase = "unpacks to"
    elif case == "total unpacked cap":
        monkeypatch.setattr(app_export, "MAX_UNPACKED_BYTES", 1000)
        data, phrase = _zip(members), "unpacks to"
    elif case == "member count":
        data = _zip({**members, **{f"{name}.r{i}.trajectory.csv": b"" for i in range(1000)}})
        phrase = "members"
    elif case == "encrypted":
        data, phrase = _patch_headers(_zip(members), flag_or=0x1), "encrypted"
    elif case == "deflate64":
        data, phrase = _patch_headers(_zip(members), method=9), "compression method 9"
    elif case == "lying size":
        # the NPZ declares 10 bytes in its headers but unpacks to more: caught while unpacking
        raw = bytearray(_zip(members, zipfile.ZIP_STORED))
        npz = f"{name}.npz".encode()
        for sig, size_at in ((b"PK\x03\x04", 22), (b"PK\x01\x02", 24)):
            at = raw.find(sig)
            while at != -1:
                nlen_at = 26 if sig == b"PK\x03\x04" else 28
                nlen = struct.unpack_from("<H", raw, at + nlen_at)[0]
                start = at + (30 if sig == b"PK\x03\x04" else 46)
                if bytes(raw[start:start + nlen]) == npz:
                    struct.pack_into("<I", raw, at + size_at, 10)
                at = raw.find(sig, at + 4)
        data, phrase = bytes(raw), "cannot unpack"
    elif case == "over the upload cap":
        monkeypatch.setattr(app_export, "MAX_UPLOAD_BYTES", 1000)
        data, phrase = _zip(members), "refusing uploads over 1000"
    elif case == "foreign member":
        data, phrase = _zip({**members, "evil.sh": b"rm -rf /"}), "unexpected members"
    else:
        data, phrase = _zip({**members, f"../{name}.viser": b"x"}), "unexpected members"
    with pytest.raises(UploadError) as info:
        app_export.read_upload("up.zip", data, sessions)
    assert phrase in str(info.value), str(info.value)
    assert isinstance(info.value, SessionError)
    _no_partial(sessions)


# ------------------------------------------------------------------------------------------------------ websocket


@pytest.fixture(scope="module")
def app_server(ws, tmp_path_factory):
    from workbench.app.server import build_app, new_server

    server = new_server("127.0.0.1", 0)
    app = build_app(server, ws, sessions_dir=tmp_path_factory.mktemp("app-sessions"), test_lighting=True)
    yield server, app
    app.close()
    server.stop()


CAMERA = {"type": "ViewerCameraMessage", "wxyz": (1.0, 0.0, 0.0, 0.0), "position": (1.0, 1.0, 1.0), "fov": 1.0,
          "near": 0.01, "far": 100.0, "image_height": 400, "image_width": 400, "look_at": (0.0, 0.0, 0.0),
          "up_direction": (0.0, 0.0, 1.0)}


def _send(port: int, messages: list[dict], settle: float = 1.0) -> None:
    async def go():
        async with websockets.connect(f"ws://127.0.0.1:{port}", origin=f"http://127.0.0.1:{port}",
                                      subprotocols=[f"viser-v{viser.__version__}"], open_timeout=20,
                                      max_size=None) as conn:
            await conn.send(msgspec.msgpack.encode(CAMERA))
            for m in messages:
                await conn.send(msgspec.msgpack.encode(m))
            await asyncio.sleep(settle)

    asyncio.run(go())


@pytest.mark.parametrize("uuid_of, value", [
    ("start", "Z"), ("goal", 7), ("metric", "evil"), ("budget", 1e308), ("budget", -1.0), ("budget", ["x"]),
    ("seed", 2.5), ("smoothing", "yes"), ("session_name", "x" * 10_000), ("play_motion", "../../etc"),
])
def test_bad_websocket_value_is_refused_for_its_sender_only(app_server, chart_session, uuid_of, value):
    server, app = app_server
    handle = getattr(app.panel, uuid_of)
    before = handle.value
    refusals = len(app.refusals)
    _send(server.get_port(), [{"type": "GuiUpdateMessage", "uuid": handle._impl.uuid, "updates": {"value": value}}])
    assert handle.value == before
    assert len(app.refusals) == refusals + 1, app.refusals
    # nothing is poisoned: the shared state still works for everyone
    assert app.panel.start.value in ("B", "M", "T")
    app.show_endpoints()
    assert app.load_path(chart_session["good"]), app.notifications[-1]


def test_websocket_may_not_set_other_properties(app_server):
    server, app = app_server
    app.panel.cancel_button.disabled = True
    options = app.panel.start.options
    _send(server.get_port(), [{"type": "GuiUpdateMessage", "uuid": app.panel.start._impl.uuid,
                               "updates": {"options": ["Z"], "value": "Z"}},
                              {"type": "GuiUpdateMessage", "uuid": app.panel.cancel_button._impl.uuid,
                               "updates": {"disabled": False}}])
    assert app.panel.start.options == options and "Z" not in options and app.panel.cancel_button.disabled


def test_disabled_control_takes_no_input(app_server):
    server, app = app_server
    assert app.panel.cancel_button.disabled  # nothing runs
    refusals = len(app.refusals)
    _send(server.get_port(), [{"type": "GuiUpdateMessage", "uuid": app.panel.cancel_button._impl.uuid,
                               "updates": {"value": True}}])
    assert len(app.refusals) == refusals + 1 and "disabled" in app.refusals[-1]
    assert not any(n[1] == "nothing is running" for n in app.notifications[-3:])  # the click never ran


def test_good_websocket_value_still_applies(app_server):
    server, app = app_server
    target = "M" if app.panel.goal.value != "M" else "B"
    _send(server.get_port(), [{"type": "GuiUpdateMessage", "uuid": app.panel.goal._impl.uuid,
                               "updates": {"value": target}}])
    assert app.panel.goal.value == target


def test_oversized_upload_is_refused_while_streaming(app_server):
    server, app = app_server
    refusals = len(app.refusals)
    up = app.panel.upload._impl.uuid
    _send(server.get_port(), [
        {"type": "FileTransferStartUpload", "source_component_uuid": up, "transfer_uuid": "t1",
         "filename": "huge.zip", "mime_type": "application/zip", "part_count": 400,
         "size_bytes": 400 * 1024 * 1024},
        # declares 10 bytes, then sends far more in its parts
        {"type": "FileTransferStartUpload", "source_component_uuid": up, "transfer_uuid": "t2",
         "filename": "liar.zip", "mime_type": "application/zip", "part_count": 2, "size_bytes": 10},
        {"type": "FileTransferPart", "source_component_uuid": up, "transfer_uuid": "t2", "part_index": 0,
         "content": b"x" * (1024 * 1024)},
    ])
    assert len(app.refusals) == refusals + 2, app.refusals
    assert "huge.zip" in app.refusals[-2] and "liar.zip" in app.refusals[-1]
    assert not server.gui._current_file_upload_states


# ------------------------------------------------------------------------------------------- silently wrong scenes


def _compartment_edit(text: str, compartment: str, key: str, value: str) -> str:
    i = text.index(f"[compartments.{compartment}]")
    j = text.index(f"{key} =", i)
    k = text.index("\n", j)
    return text[:j] + f"{key} = {value}" + text[k:]


WRONG_SCENES = {
    "book moved 3 m, q kept": (_compartment_edit(SCENE_TEXT, "T", "book_xyz", "[0.42, 0.0, 3.91]"),
                               "compartment T: its stored q holds the book 3000.0 mm"),
    "book turned 1.5 rad, q kept": (_compartment_edit(SCENE_TEXT, "M", "book_rpy", "[0.0, 0.0, 1.5]"),
                                    "compartment M: its stored q holds the book 0.0 mm and 85.94 degrees"),
    "both robots 5 m up": (SCENE_TEXT.replace("base_xyz = [0.0, 0.36, 0.0]", "base_xyz = [0.0, 0.36, 5.0]")
                           .replace("base_xyz = [0.0, -0.36, 0.0]", "base_xyz = [0.0, -0.36, 5.0]"),
                           "compartment B: its stored q holds the book 5000.0 mm"),
    "box through a base link": (SCENE_TEXT.replace("[[shelf.boxes]]", '[[shelf.boxes]]\nname = "plinth"\n'
                                                   'size = [0.3, 0.3, 0.1]\nxyz = [0.0, -0.36, -0.04]\n\n'
                                                   "[[shelf.boxes]]", 1),
                                "shelf box 'plinth' intersects the right robot's base link"),
}


@pytest.mark.parametrize("case", list(WRONG_SCENES))
def test_silently_wrong_scene_is_refused_by_every_command(tmp_path, case):
    text, phrase = WRONG_SCENES[case]
    assert text != SCENE_TEXT
    scene = _scene(tmp_path, text)
    for args in (["scene", "check"], ["plan", "--start", "M", "--goal", "T", "--budget", "600",
                                      "--max-iterations", "100000"]):
        code, _, err = run_cli("--scene", scene, *args)
        assert_clean_error(code, err, phrase)
        if "stored q" in phrase:
            assert "workbench scene resolve" in err


def test_scene_checks_pass_on_the_shipped_scenes(ws):
    from workbench.workspace import Workspace, check_scene

    check_scene(ws)
    check_scene(Workspace.load(ROOT / "scenes" / "bimanual_shelf_fr3.toml"))


# ------------------------------------------------------------------------------------------- plan --out, smooth


@pytest.mark.parametrize("out, phrase", [("my plan.json", "1-64 characters"), ("result.txt", "ending in .json"),
                                         ("existing.json", "already exists")])
def test_plan_out_is_checked_before_planning(tmp_path, out, phrase):
    (tmp_path / "existing.json").write_text("{}")
    # a plan that would run for minutes: the refusal must come first (the subprocess limit would stop it otherwise)
    code, _, err = run_cli("plan", "--start", "M", "--goal", "T", "--budget", "600", "--max-iterations", "1000000",
                           "--out", tmp_path / out, cwd=tmp_path)
    assert_clean_error(code, err, phrase)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["existing.json"]


def test_plan_out_force_allows_overwriting(tmp_path):
    from workbench.cli import _session_target

    (tmp_path / "existing.json").write_text("{}")
    assert _session_target(str(tmp_path / "existing.json"), force=True) == tmp_path / "existing.json"


def test_smooth_does_not_save_a_colliding_result(ws, tmp_path, monkeypatch, capsys):
    """The straight chord M->T collides; a smoother that returns its seed must not have it saved as 'smoothed'."""
    from types import SimpleNamespace

    from workbench.cli import main as cli
    from workbench.smoothing import scp

    scene = ws.scene
    q0, q1 = scene.compartments["M"].q, scene.compartments["T"].q
    u = ws.explicit.chart(q0) + np.linspace(0, 1, 30)[:, None] * (ws.explicit.chart(q1) - ws.explicit.chart(q0))
    q, ok = ws.explicit.phi_batch(u)
    assert ok.all() and not ws.contact.valid_batch(q).all()  # the chord is in contact somewhere
    session = Session(scene_path=str(scene.path), scene_hash=scene.content_hash(), start="M", goal="T",
                      representation="explicit", metric="euclidean", name="chord",
                      results=[MotionResult("planned", q=q, u=u, lengths={"euclidean": 1.0, "kinetic": 1.0})])
    path = save_session(session, tmp_path)
    before = path.read_bytes()
    monkeypatch.setattr(scp, "smooth", lambda ws, rep, p, objective: SimpleNamespace(
        path=np.asarray(p), solve_time=0.0, status="seed", message="no iterate passed the dense check",
        iterations=0, objective=1.0))
    assert cli(["smooth", str(path)]) == 2
    err = capsys.readouterr().err
    assert "fails the independent re-check" in err and "collision" in err and "nothing was saved" in err, err
    assert path.read_bytes() == before
