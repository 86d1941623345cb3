"""Export and load sessions; viser recordings and self-contained HTML replays; the replay server.

An export of session `<name>` writes, into `sessions/<name>/`:

- the session files (`workbench.session.save_session`: `<name>.json`, `<name>.npz`, trajectory CSVs);
- `<name>.viser`: a recording made by replaying every motion into a private loopback viser server through its scene
  serializer (static scene and overlays, then each motion's timeline at RECORD_FPS);
- `<name>.html`: the same recording as one self-contained HTML file (`StateSerializer.as_html()`), which opens
  from disk;

and returns the folder as a ZIP for the browser download. `read_upload` accepts that ZIP back (member names are
checked; nothing is extracted outside a fresh folder). `replay(session_json, host, port)` serves `static/`'s
viewer (viser's client build) and the session's recording with the standard library's http.server on loopback.
"""

from __future__ import annotations

import contextlib
import http.server
import io
import ipaddress
import os
import re
import shutil
import sys
import tempfile
import threading
import time
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

from workbench.errors import SessionError, UploadError, WorkbenchError
from workbench.files import atomic_write, read_bytes_capped
from workbench.session import check_name, load_session, save_session

from .motions import Motion, motions_of, session_of
from .overlays import Drawing, Overlays, prepare_drawing

RECORD_FPS = 30.0
PAUSE_BETWEEN = 0.6  # s of stillness between motions in a recording
STATIC_DIR = Path(__file__).resolve().parents[2] / "static"
MAX_UPLOAD_BYTES = 300 * 1024 * 1024  # the ZIP as uploaded (checked while it streams in: server.limit_uploads)
MAX_UNPACKED_BYTES = 256 * 1024 * 1024  # all members together, unpacked
MAX_UNPACK_RATIO = 50  # ... and at most this times the upload's size (plus UNPACK_SLACK): no zip bombs
UNPACK_SLACK = 16 * 1024 * 1024
MAX_RECORDING_BYTES = MAX_UNPACKED_BYTES  # what the replay server reads of a recording or the viewer page
MAX_MEMBERS = 4 + 64  # json, npz, viser, html and one trajectory CSV per result (session.MAX_RESULTS)
_PART = r"[A-Za-z0-9_-]{1,64}"
_MEMBER = re.compile(rf"{_PART}\.(json|npz|viser|html)|{_PART}\.{_PART}\.trajectory\.csv")
_ZIP_METHODS = {zipfile.ZIP_STORED: "stored", zipfile.ZIP_DEFLATED: "deflate"}


@dataclass
class ExportResult:
    json_path: Path
    viser_path: Path
    html_path: Path
    zip_name: str
    zip_bytes: bytes
    seconds: float


def default_sessions_dir() -> Path:
    return Path.cwd() / "sessions"


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _atomic_write(path: Path, data: bytes) -> None:
    atomic_write(path, data, SessionError)


# -------------------------------------------------------------------------------------------------- recording


def record(ws, model, motions: list[Motion], drawings: dict[str, Drawing], fps: float = RECORD_FPS,
           test_lighting: bool = False) -> tuple[bytes, str]:
    """(.viser bytes, self-contained HTML) of the scene with every visible motion's overlays, playing each one.
    `test_lighting`: the live app's cheap lighting (the recording keeps the lighting it was made with)."""
    import viser

    from .scene_view import SceneView

    shown = [m for m in motions if m.visible] or list(motions)
    with contextlib.redirect_stdout(io.StringIO()):  # viser prints a banner even with verbose=False
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        view = SceneView(server, ws.scene, model, test_lighting)
        view.mark_problem(shown[0].start, shown[0].goal)
        overlays = Overlays(server)
        for m in shown:
            overlays.add(m, drawings[m.label])
        first = drawings[shown[0].label].timeline
        view.show(first.q[0], first.book[0])
        serializers = [server.get_scene_serializer(), server.get_scene_serializer()]  # serialize() runs once each
        dt = 1.0 / fps
        for m in shown:
            tl = drawings[m.label].timeline
            for t in _frame_times(tl.duration, dt):
                i = tl.index(t)
                view.show(tl.q[i], tl.book[i])
                for s in serializers:
                    s.insert_sleep(dt)
            for s in serializers:
                s.insert_sleep(PAUSE_BETWEEN)
        data = serializers[0].serialize()
        html = serializers[1].as_html()
    finally:
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()
    return data, html


def _frame_times(duration: float, dt: float):
    n = max(1, int(duration / dt))
    for k in range(n + 1):
        yield min(k * dt, duration)


# ---------------------------------------------------------------------------------------------------- export


def export_session(ws, model, motions: list[Motion], drawings: dict[str, Drawing], sessions_dir: Path, name: str,
                   problem: dict[str, str] | None = None, test_lighting: bool = False) -> ExportResult:
    """Save `motions` as session `name` under `sessions_dir/name/`, with its recording and HTML replay."""
    t0 = time.perf_counter()
    session = session_of(motions, ws.scene, name, problem)
    folder = Path(sessions_dir) / check_name(name)
    json_path = save_session(session, folder)
    try:
        data, html = record(ws, model, motions, drawings, test_lighting=test_lighting)
        viser_path, html_path = folder / f"{name}.viser", folder / f"{name}.html"
        _atomic_write(viser_path, data)
        _atomic_write(html_path, html.encode("utf-8"))
    except OSError as exc:
        raise SessionError(f"{folder}: cannot write the recording ({exc.strerror or exc})") from exc
    return ExportResult(json_path, viser_path, html_path, f"{name}.zip", bundle(folder, name),
                        time.perf_counter() - t0)


def bundle(folder: Path, name: str) -> bytes:
    """The session folder's files of session `name` as a ZIP (flat member names)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=3) as zf:
        for path in sorted(folder.iterdir()):
            if path.is_file() and path.name.startswith(f"{name}.") and _MEMBER.fullmatch(path.name):
                zf.write(path, arcname=path.name)
    return buf.getvalue()


def list_sessions(sessions_dir: Path) -> list[str]:
    """Names of saved sessions: folders `sessions_dir/<name>/` holding `<name>.json`."""
    root = Path(sessions_dir)
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if p.is_dir() and (p / f"{p.name}.json").is_file())


def session_json(sessions_dir: Path, name: str) -> Path:
    return Path(sessions_dir) / check_name(name) / f"{name}.json"


def load_motions(json_path: Path, ws) -> tuple[object, list[Motion]]:
    """(Session, its motions) of a saved session; SessionError for anything wrong, including another scene."""
    session = load_session(json_path, scene=ws.scene)
    return session, motions_of(session, chart=ws.explicit.chart)


def read_upload(filename: str, content: bytes, sessions_dir: Path) -> Path:
    """Unpack an uploaded session ZIP into a fresh folder under `sessions_dir/uploads/`; the JSON's path.

    Members are the files of one session (flat, or all inside one folder: a zipped session folder), stored or
    deflated, not encrypted; at most MAX_MEMBERS of them, unpacking to at most MAX_UNPACKED_BYTES together and to
    at most MAX_UNPACK_RATIO times the upload's size (plus UNPACK_SLACK) -- all checked on the archive's directory
    before anything is extracted, and again on the bytes actually unpacked. Members are unpacked into a hidden
    partial folder that is renamed into place when complete and removed on any failure. UploadError otherwise."""
    name = str(filename)[:120]
    if len(content) > MAX_UPLOAD_BYTES:
        raise UploadError(f"{name}: {len(content)} bytes; refusing uploads over {MAX_UPLOAD_BYTES}")
    if not zipfile.is_zipfile(io.BytesIO(content)):
        raise UploadError(f"{name}: not a ZIP archive; upload the .zip the workbench's Export downloads")
    budget = min(MAX_UNPACKED_BYTES, MAX_UNPACK_RATIO * len(content) + UNPACK_SLACK)
    try:
        with zipfile.ZipFile(io.BytesIO(content)) as zf:
            infos = [i for i in zf.infolist() if not i.is_dir()]
            if len(zf.infolist()) > MAX_MEMBERS + 1:
                raise UploadError(f"{name}: {len(zf.infolist())} members; a session has at most {MAX_MEMBERS}")
            members = _upload_members(name, infos)
            declared = sum(i.file_size for i in infos)
            if declared > budget:
                raise UploadError(f"{name}: unpacks to {declared} bytes, more than {budget} (at most "
                                  f"{MAX_UNPACKED_BYTES}, and at most {MAX_UNPACK_RATIO} x the upload's size); "
                                  "refusing it")
            session = next(m for m in members if m.endswith(".json"))[:-5]
            uploads = Path(sessions_dir) / "uploads"
            uploads.mkdir(parents=True, exist_ok=True)
            partial = Path(tempfile.mkdtemp(dir=uploads, prefix=f".{session}.", suffix=".partial"))
            try:
                _unpack(zf, infos, members, partial, budget, name)
                folder = _fresh_folder(uploads, session)
                os.rename(partial, folder)
            except BaseException:
                shutil.rmtree(partial, ignore_errors=True)
                raise
    except UploadError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, ValueError, RuntimeError,
            NotImplementedError, zlib.error) as exc:
        raise UploadError(f"{name}: cannot unpack ({type(exc).__name__}: {exc})") from None
    return folder / f"{session}.json"


def _upload_members(name: str, infos: list[zipfile.ZipInfo]) -> list[str]:
    """The members' file names (one optional common folder stripped), all checked; UploadError otherwise."""
    raw = [i.filename for i in infos]
    folders = {n.split("/", 1)[0] for n in raw if "/" in n}
    prefix = f"{next(iter(folders))}/" if len(folders) == 1 and all(n.count("/") == 1 for n in raw) else ""
    if prefix and not re.fullmatch(_PART, prefix[:-1]):
        prefix = ""
    members = [n[len(prefix):] for n in raw]
    bad = [n for n in members if not _MEMBER.fullmatch(n)]
    if bad or len(set(members)) != len(members) or not members:
        raise UploadError(f"{name}: unexpected members {(bad or raw)[:5]}; expected the files of one session "
                          "(NAME.json, NAME.npz, NAME.LABEL.trajectory.csv, NAME.viser, NAME.html)")
    jsons = [n for n in members if n.endswith(".json")]
    if len(jsons) != 1:
        raise UploadError(f"{name}: expected exactly one session .json, found {len(jsons)}")
    session = jsons[0][:-5]
    if any(not n.startswith(f"{session}.") for n in members):
        raise UploadError(f"{name}: every member must belong to session {session!r}")
    for info in infos:
        if info.flag_bits & 0x1:
            raise UploadError(f"{name}: member {info.filename} is encrypted; upload an unencrypted ZIP")
        if info.compress_type not in _ZIP_METHODS:
            raise UploadError(f"{name}: member {info.filename} uses compression method {info.compress_type}; "
                              f"the workbench reads {' and '.join(_ZIP_METHODS.values())} only")
    return members


def _unpack(zf: zipfile.ZipFile, infos: list[zipfile.ZipInfo], members: list[str], folder: Path, budget: int,
            name: str) -> None:
    """Extract `infos` as `members` into `folder`, counting the bytes actually unpacked against each member's
    declared size and against `budget`."""
    total = 0
    for info, member in zip(infos, members, strict=True):
        with zf.open(info) as src, open(folder / member, "xb") as dst:
            written = 0
            while chunk := src.read(1 << 20):
                written += len(chunk)
                total += len(chunk)
                if written > info.file_size or total > budget:
                    raise UploadError(f"{name}: member {info.filename} unpacks to more than it declares, or the "
                                      f"archive to more than {budget} bytes; refusing it")
                dst.write(chunk)


def _fresh_folder(uploads: Path, session: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for k in range(1000):
        folder = uploads / (f"{session}-{stamp}" if k == 0 else f"{session}-{stamp}-{k}")
        if not folder.exists():
            return folder
    raise UploadError(f"too many uploads of {session!r} in one second; try again")


# ---------------------------------------------------------------------------------------------------- replay


def client_index() -> Path:
    """The replay viewer: static/viser-client/index.html, or viser's own client build if that is missing."""
    built = STATIC_DIR / "viser-client" / "index.html"
    if built.is_file():
        return built
    import viser

    return Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"


def ensure_recording(json_path: Path) -> Path:
    """The session's `.viser` recording beside its JSON, recorded now if missing (needs its scene file)."""
    viser_path = json_path.with_suffix(".viser")
    if viser_path.is_file():
        read_bytes_capped(viser_path, MAX_RECORDING_BYTES, "recording", SessionError)  # readable, not a device
        return viser_path
    from workbench.workspace import Workspace

    from .scene_view import UrdfModel

    session = load_session(json_path)
    try:
        ws = Workspace.load(session.scene_path)
    except WorkbenchError as exc:
        raise SessionError(f"{json_path}: no recording beside it and its scene cannot be loaded ({exc}); export "
                           "it again from the workbench") from exc
    session, motions = load_motions(json_path, ws)
    if not motions:
        raise SessionError(f"{json_path}: the session has no results to replay")
    drawings = {m.label: prepare_drawing(ws, m) for m in motions}
    model = UrdfModel.load(ws.scene.urdf_path, ws.scene.finger_opening)
    from .server import test_lighting_requested

    data, _ = record(ws, model, motions, drawings, test_lighting=test_lighting_requested())
    _atomic_write(viser_path, data)
    return viser_path


class _ReplayHandler(http.server.BaseHTTPRequestHandler):
    index: Path
    recording: Path

    def do_GET(self) -> None:
        path = self.path.split("?", 1)[0]
        rec = f"/recordings/{self.recording.name}"
        if path == "/":
            self.send_response(302)
            self.send_header("Location", f"/viser-client/?playbackPath={quote(rec)}")
            self.end_headers()
        elif path in ("/viser-client/", "/viser-client/index.html"):
            self._send_file(self.index, "text/html; charset=utf-8")
        elif path == rec:
            self._send_file(self.recording, "application/octet-stream")
        else:
            self.send_error(404)

    def _send_file(self, path: Path, content_type: str) -> None:
        try:
            data = read_bytes_capped(path, MAX_RECORDING_BYTES, "replay", SessionError)
        except SessionError as exc:
            self.send_error(500, str(exc)[:200])
            return
        self._send(data, content_type)

    def _send(self, data: bytes, content_type: str) -> None:
        self.send_response(200)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(data)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(data)

    def log_message(self, format: str, *args) -> None:
        pass


def replay(session_json: str, host: str = "127.0.0.1", port: int = 8000, *, block: bool = True):
    """Serve the replay viewer for a saved session on `host:port` (loopback unless asked); print its URL.

    Blocks until interrupted when `block`; otherwise returns the running ThreadingHTTPServer (call shutdown())."""
    json_path = Path(session_json)
    load_session(json_path)  # refuse a bad session before serving anything
    recording = ensure_recording(json_path)
    if not is_loopback(host):
        print(f"warning: serving the replay on {host}, reachable from other machines", file=sys.stderr)
    handler = type("ReplayHandler", (_ReplayHandler,), {"index": client_index(), "recording": recording})
    try:
        httpd = http.server.ThreadingHTTPServer((host, port), handler)
    except OSError as exc:
        raise WorkbenchError(f"cannot listen on {host}:{port} ({exc.strerror or exc}); pick another --port") from exc
    httpd.daemon_threads = True
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    url = (f"http://{shown}:{httpd.server_address[1]}/viser-client/"
           f"?playbackPath={quote('/recordings/' + recording.name)}")
    print(f"replay of {json_path.name}: {url}", flush=True)
    if not block:
        threading.Thread(target=httpd.serve_forever, name="workbench-replay", daemon=True).start()
        httpd.url = url
        return httpd
    try:
        httpd.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        httpd.server_close()
    return None
