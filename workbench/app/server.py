"""`workbench serve`: the interactive web workbench on a viser server.

`serve(scene_path, host, port)` binds to loopback unless another host is asked for (then it warns), prints the URL
and blocks. `build_app(server, ws)` builds the whole app on any server (tests use `port=0`) and returns the App,
whose callbacks can be driven from Python by setting handle values. Run as `python -m workbench.app.server`.

Low graphics (`--low-graphics`, or WORKBENCH_TEST_LIGHTING=1, or the Show tab's "Low graphics" box at any time)
selects lighting that software WebGL renders quickly (no shadows, no environment map, an ambient light): with the
default lighting, headless Chromium without a GPU draws about one frame every 3-4 s.

Cross-site websocket hijacking: a web page on any site can open `ws://127.0.0.1:8080` from the user's browser, and
loopback binding does not stop it. The browser always sends the page's Origin with the handshake, so the server
accepts a websocket only from its own origin (http://127.0.0.1:PORT, http://localhost:PORT, http://[::1]:PORT, and
http://HOST:PORT for the host it is bound to) and from origins named with `serve --allow-origin`; any other Origin
(`null` included) gets HTTP 403 before a byte of viser traffic. A handshake without Origin (not a browser: a local
program, which can do anything anyway) is accepted. viser 1.1.1 opens its server with
`websockets.asyncio.server.serve(..., process_request=viser_http_server)` inside its server thread; the one patch
point is `install_origin_guard()`, which wraps that `serve` so that viser's `process_request` is preceded by
`check_origin`. Call it before creating a ViserServer (`new_server` does).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import http
import math
import os
import signal
import sys
import threading
import time
import webbrowser
from collections.abc import Iterable
from pathlib import Path
from urllib.parse import urlsplit

from workbench.errors import WorkbenchError

from .scene_view import test_lighting_requested

# ------------------------------------------------------------------------------------------- origin check

_ALLOWED: dict[int, frozenset[str]] = {}  # bound port -> extra origins allowed on it (serve --allow-origin)
_BOUND_HOST: dict[int, str] = {}  # bound port -> the --host it was served on
_guard_lock = threading.Lock()
_LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")


def normalize_origin(origin: str) -> str:
    """`scheme://host[:port]` in lower case, as browsers send it; WorkbenchError for anything else."""
    parts = urlsplit(origin.strip())
    if parts.scheme not in ("http", "https") or not parts.hostname or parts.path not in ("", "/") \
            or parts.query or parts.fragment or parts.username or parts.password:
        raise WorkbenchError(f"--allow-origin {origin!r}: expected an origin such as http://myhost:8080 "
                             "(scheme, host and port only)")
    try:
        port = parts.port
    except ValueError:
        raise WorkbenchError(f"--allow-origin {origin!r}: bad port") from None
    host = parts.hostname.lower()
    host = f"[{host}]" if ":" in host else host
    return f"{parts.scheme}://{host}" + (f":{port}" if port is not None else "")


def own_origins(port: int, host: str | None = None) -> frozenset[str]:
    """The origins of the workbench's own page on `port`: loopback names, and `host` when it names one."""
    names = list(_LOOPBACK_NAMES)
    if host and host not in ("0.0.0.0", "::", ""):
        names.append(f"[{host}]" if ":" in host and not host.startswith("[") else host)
    return frozenset(f"http://{name.lower()}:{port}" for name in names)


def allowed_origins(port: int) -> frozenset[str]:
    """Every origin that may open a websocket to the viser server bound to `port`."""
    return own_origins(port, _BOUND_HOST.get(port)) | _ALLOWED.get(port, frozenset())


def allow_origins(port: int, origins: Iterable[str], host: str | None = None) -> frozenset[str]:
    """Also allow `origins` (normalized) on the server bound to `port`; return what is allowed now."""
    extra = frozenset(normalize_origin(o) for o in origins)
    with _guard_lock:
        _ALLOWED[port] = _ALLOWED.get(port, frozenset()) | extra
        if host is not None:
            _BOUND_HOST[port] = host
    return allowed_origins(port)


def check_origin(connection, request):
    """A 403 response for a websocket handshake whose Origin is not allowed on this port, else None."""
    if request.headers.get("Upgrade", "").lower() != "websocket":
        return None  # plain HTTP: viser serves its client's static files, which any page may load
    origin = request.headers.get("Origin")
    if origin is None:
        return None  # not a browser
    try:
        port = int(connection.local_address[1])
        allowed = origin.strip().lower().rstrip("/") in allowed_origins(port)
    except Exception:  # a torn-down socket or an odd header: refuse
        allowed = False
    if allowed:
        return None
    return connection.respond(http.HTTPStatus.FORBIDDEN,
                              f"websocket from origin {origin[:200]!r} refused: only the workbench's own page may "
                              "connect (start it with --allow-origin ORIGIN to allow another)\n")


def install_origin_guard() -> None:
    """Make every ViserServer created from now on run `check_origin` before its own request handling.

    Idempotent. It wraps `websockets.asyncio.server.serve` for calls that pass viser's `process_request` (defined
    in `viser.infra._infra`); any other caller of `serve` is untouched."""
    import websockets.asyncio.server as ws_server

    with _guard_lock:
        if getattr(ws_server.serve, "_workbench_origin_guard", False):
            return
        original = ws_server.serve

        @functools.wraps(original)
        def serve(*args, **kwargs):
            inner = kwargs.get("process_request")
            if inner is not None and getattr(inner, "__module__", "") == "viser.infra._infra":
                def process_request(connection, request, _inner=inner):
                    refused = check_origin(connection, request)
                    return refused if refused is not None else _inner(connection, request)

                kwargs["process_request"] = process_request
            return original(*args, **kwargs)

        serve._workbench_origin_guard = True
        ws_server.serve = serve


def new_server(host: str = "127.0.0.1", port: int = 0, allow_origin: Iterable[str] = (), **kw):
    """A ViserServer whose websocket accepts only its own origin and `allow_origin` (see the module docstring)."""
    import viser

    extra = [normalize_origin(o) for o in allow_origin]  # refuse a bad --allow-origin before binding
    install_origin_guard()
    server = viser.ViserServer(host=host, port=port, verbose=False, **kw)
    allow_origins(server.get_port(), extra, host=host)
    return server


# ------------------------------------------------------------------------------------------- message guards

MAX_TEXT_CHARS = 256
MAX_TRANSFERS = 4  # uploads in flight at once, over all browsers (one per browser)


def refusal(handle, updates: dict) -> str | None:
    """Why a browser's GUI update `updates` for `handle` is refused, or None when it may be applied.

    A browser only sets an input's value: any other property (disabled, options, min, ...) is refused; a value
    must have the input's type and lie in its options or range."""
    import viser

    label = getattr(handle, "label", "?")
    if set(updates) != {"value"}:
        return f"{label}: a browser may set only an input's value, not {', '.join(sorted(map(str, updates)))}"
    value = updates["value"]
    if getattr(handle, "disabled", False):
        return f"{label} is disabled and takes no input now"
    if isinstance(handle, viser.GuiButtonHandle):
        return None
    if isinstance(handle, (viser.GuiDropdownHandle, viser.GuiButtonGroupHandle)):
        if not isinstance(value, str) or value not in tuple(handle.options):
            return f"{label}: {str(value)[:40]!r} is not one of {', '.join(map(str, handle.options))}"
        return None
    if isinstance(handle, viser.GuiCheckboxHandle):
        return None if isinstance(value, bool) else f"{label}: expected true or false, got {str(value)[:40]!r}"
    if isinstance(handle, viser.GuiTextHandle):
        if not isinstance(value, str) or len(value) > MAX_TEXT_CHARS:
            return f"{label}: expected text of at most {MAX_TEXT_CHARS} characters"
        return None
    if isinstance(handle, (viser.GuiNumberHandle, viser.GuiSliderHandle)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            return f"{label}: expected a finite number, got {str(value)[:40]!r}"
        lo, hi = handle.min, handle.max
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            return f"{label}: {value!r} is outside [{lo}, {hi}]"
        if isinstance(handle.value, int) and not float(value).is_integer():
            return f"{label}: expected a whole number, got {value!r}"
        return None
    return f"{label}: this control does not take values from the browser"


def install_message_guards(server, max_upload_bytes: int, on_refused=None) -> None:
    """Check what browsers send before viser applies it, so that one bad message is refused for its sender only.

    GUI updates (`refusal`) that fail are dropped, the sender's control is reset to the shared value and
    `on_refused(client_id, reason)` is called; file uploads that declare more than `max_upload_bytes`, or whose
    parts add up to more than they declared, are dropped while they stream in, before the parts pile up in
    memory. viser 1.1.1 registers `GuiApi._handle_gui_updates`, `_handle_file_transfer_start` and `_part` on the
    server's message registry (`WebsockMessageHandler`); each is replaced by a guard that calls it."""
    import viser
    from viser import _messages

    gui, registry = server.gui, server._websock_server

    def refuse(client_id, reason: str, resync=None) -> None:
        client = server.get_clients().get(client_id)
        if client is not None and resync is not None:
            uuid, value = resync
            with contextlib.suppress(Exception):
                client._websock_connection.queue_message(_messages.GuiUpdateMessage(uuid, {"value": value}))
        if on_refused is not None:
            on_refused(client_id, reason)

    original_update = gui._handle_gui_updates

    async def gui_updates(client_id, message) -> None:
        handle = gui._gui_input_handle_from_uuid.get(message.uuid)
        if handle is None:
            return
        reason = refusal(handle, dict(message.updates)) if isinstance(message.updates, dict) else "malformed"
        if reason is not None:
            current = None if isinstance(handle, viser.GuiButtonHandle) else handle.value
            refuse(client_id, reason, None if current is None else (message.uuid, current))
            return
        await original_update(client_id, message)

    original_start, original_part = gui._handle_file_transfer_start, gui._handle_file_transfer_part

    def transfer_start(client_id, message) -> None:
        size, parts = message.size_bytes, message.part_count
        name = str(message.filename)[:80]
        if not (isinstance(size, int) and isinstance(parts, int) and 0 <= size <= max_upload_bytes
                and 0 <= parts <= max(1, size)):
            refuse(client_id, f"upload {name!r} refused: {size} bytes declared; the limit is {max_upload_bytes}")
            return
        states = list(gui._current_file_upload_states.values())
        if any(st["client_id"] == client_id for st in states) or len(states) >= MAX_TRANSFERS:
            refuse(client_id, f"upload {name!r} refused: another upload is still in progress; wait for it")
            return
        original_start(client_id, message)

    def transfer_part(client_id, message) -> None:
        state = gui._current_file_upload_states.get(message.transfer_uuid)
        if state is None:
            return
        if state["client_id"] != client_id or \
                state["transferred_bytes"] + len(message.content) > state["total_bytes"]:
            gui._current_file_upload_states.pop(message.transfer_uuid, None)
            refuse(client_id, f"upload {state['filename'][:80]!r} refused: more bytes arrived than it declared")
            return
        original_part(client_id, message)

    for cls, old, new in ((_messages.GuiUpdateMessage, original_update, gui_updates),
                          (_messages.FileTransferStartUpload, original_start, transfer_start),
                          (_messages.FileTransferPart, original_part, transfer_part)):
        registry.unregister_handler(cls, old)
        registry.register_handler(cls, new)


def build_app(server, ws, sessions_dir: str | os.PathLike[str] | None = None, test_lighting: bool | None = None,
              **kw):
    """Build scene, panel, overlays and playback on `server` for workspace `ws`; return the App."""
    from .controller import App

    lighting = test_lighting_requested() if test_lighting is None else test_lighting
    return App(server, ws, sessions_dir=None if sessions_dir is None else Path(sessions_dir),
               test_lighting=lighting, **kw)


def serve(scene_path: str | None = None, host: str = "127.0.0.1", port: int = 8080, open_browser: bool = False,
          sessions_dir: str | None = None, allow_origin: Iterable[str] = (), low_graphics: bool | None = None) -> None:
    """Serve the workbench on host:port until interrupted (Ctrl+C); websockets only from its own origin and
    `allow_origin`. `low_graphics` (None: the WORKBENCH_TEST_LIGHTING variable decides) starts with the lighting
    that software WebGL draws quickly; the Show tab's "Low graphics" box switches it at any time."""
    from workbench.workspace import Workspace

    from .replay import is_loopback

    t0 = time.perf_counter()
    if not is_loopback(host):
        print(f"warning: serving on {host}, not loopback: anyone who can reach this machine can control the "
              "workbench and write files under sessions/; use --host 127.0.0.1 to keep it local (browsers may open "
              "its websocket only from http://HOST:PORT of the bound address and --allow-origin origins)",
              file=sys.stderr, flush=True)
    extra = [normalize_origin(o) for o in allow_origin]
    ws = Workspace.load(scene_path)
    server = new_server(host, port, extra, label="workbench")
    try:
        app = build_app(server, ws, sessions_dir=sessions_dir, test_lighting=low_graphics)
    except BaseException:
        server.stop()
        raise
    shown = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
    url = f"http://{shown}:{server.get_port()}"
    print(f"workbench ready in {time.perf_counter() - t0:.1f} s: {url}  (scene {ws.scene.path.name}; Ctrl+C stops)",
          flush=True)
    if open_browser:
        webbrowser.open(url)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # clean up workers on `kill` too
    try:
        while True:
            time.sleep(1.0)
    except (KeyboardInterrupt, SystemExit):
        pass
    finally:
        app.close()
        server.stop()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m workbench.app.server", description=__doc__.split("\n")[0])
    parser.add_argument("--scene", default=None, help="scene file (default scenes/bimanual_shelf.toml)")
    parser.add_argument("--host", default="127.0.0.1", help="interface to bind (default loopback only)")
    parser.add_argument("--port", type=int, default=8080)
    parser.add_argument("--sessions", default=None, help="folder for saved sessions (default ./sessions)")
    parser.add_argument("--open", action="store_true", help="open the browser")
    parser.add_argument("--allow-origin", action="append", default=[], metavar="ORIGIN",
                        help="also accept websockets from pages of this origin (e.g. http://myhost:8080); repeatable")
    parser.add_argument("--low-graphics", action="store_true", default=None,
                        help="no shadows, no environment map, an ambient light: for browsers without a GPU "
                             "(software WebGL); also WORKBENCH_TEST_LIGHTING=1, or the Show tab's Low graphics box")
    args = parser.parse_args(argv)
    try:
        serve(args.scene, args.host, args.port, open_browser=args.open, sessions_dir=args.sessions,
              allow_origin=args.allow_origin, low_graphics=args.low_graphics)
    except WorkbenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
