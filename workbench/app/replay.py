"""Viser recordings of motions and their replay: `record` plays every motion into a private loopback viser server
through its scene serializer (static scene and overlays, then each motion's timeline at RECORD_FPS), giving the
`.viser` recording and one self-contained HTML file (`StateSerializer.as_html()`, which opens from disk);
`replay(session_json, host, port)` serves `static/`'s viewer (viser's client build) and the session's recording
with the standard library's http.server on loopback.
"""

from __future__ import annotations

import contextlib
import http.server
import io
import ipaddress
import sys
import threading
from pathlib import Path
from urllib.parse import quote

from workbench.errors import SessionError, WorkbenchError
from workbench.files import atomic_write, read_bytes_capped
from workbench.motion import Motion
from workbench.session import load_session, motions_from_session

from .motions import View
from .overlays import Drawing, Overlays, prepare_drawing
from .scene_view import test_lighting_requested

RECORD_FPS = 30.0
PAUSE_BETWEEN = 0.6  # s of stillness between motions in a recording
STATIC_DIR = Path(__file__).resolve().parents[2] / "static"
MAX_RECORDING_BYTES = 256 * 1024 * 1024  # what the replay server reads of a recording or the viewer page


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


# -------------------------------------------------------------------------------------------------- recording


def record(ws, model, motions: list[Motion], drawings: dict[str, Drawing], views: dict[str, View] | None = None,
           fps: float = RECORD_FPS, test_lighting: bool = False) -> tuple[bytes, str]:
    """(.viser bytes, self-contained HTML) of the scene with every visible motion's overlays (`views`; all of them
    without), playing each one. `test_lighting`: the live app's cheap lighting (the recording keeps the lighting it
    was made with)."""
    import viser

    from .scene_view import SceneView

    views = views or {m.label: View(m.metric) for m in motions}
    shown = [m for m in motions if views[m.label].visible] or list(motions)
    with contextlib.redirect_stdout(io.StringIO()):  # viser prints a banner even with verbose=False
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        view = SceneView(server, ws.scene, model, test_lighting)
        view.mark_problem(shown[0].start, shown[0].goal)
        overlays = Overlays(server)
        for m in shown:
            overlays.add(m, drawings[m.label], views[m.label])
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
    motions = motions_from_session(load_session(json_path, scene=ws.scene), ws)
    if not motions:
        raise SessionError(f"{json_path}: the session has no results to replay")
    drawings = {m.label: prepare_drawing(ws, m) for m in motions}
    views = {m.label: View(m.metric, shade=k) for k, m in enumerate(motions)}
    model = UrdfModel.load(ws.scene.urdf_path, ws.scene.finger_opening)
    data, _ = record(ws, model, motions, drawings, views, test_lighting=test_lighting_requested())
    atomic_write(viser_path, data, SessionError)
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
