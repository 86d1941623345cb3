"""`workbench serve`: the interactive web workbench on a viser server.

`serve(scene_path, host, port)` binds to loopback unless another host is asked for (then it warns), prints the URL
and blocks. `build_app(server, ws)` builds the whole app on any server (tests use `port=0`) and returns the App,
whose callbacks can be driven from Python by setting handle values. Run as `python -m workbench.app.server`.

WORKBENCH_TEST_LIGHTING=1 selects lighting that software WebGL renders quickly (no shadows, no environment map,
an ambient light).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
import webbrowser
from pathlib import Path

from workbench.errors import WorkbenchError

TEST_LIGHTING_ENV = "WORKBENCH_TEST_LIGHTING"


def test_lighting_requested() -> bool:
    return os.environ.get(TEST_LIGHTING_ENV, "") not in ("", "0", "false", "no")


def build_app(server, ws, sessions_dir: str | os.PathLike[str] | None = None, test_lighting: bool | None = None,
              **kw):
    """Build scene, panel, overlays and playback on `server` for workspace `ws`; return the App."""
    from .controller import App

    lighting = test_lighting_requested() if test_lighting is None else test_lighting
    return App(server, ws, sessions_dir=None if sessions_dir is None else Path(sessions_dir),
               test_lighting=lighting, **kw)


def serve(scene_path: str | None = None, host: str = "127.0.0.1", port: int = 8080, open_browser: bool = False,
          sessions_dir: str | None = None) -> None:
    """Serve the workbench on host:port until interrupted (Ctrl+C)."""
    import viser

    from workbench.context import Workspace

    from .export import is_loopback

    t0 = time.perf_counter()
    if not is_loopback(host):
        print(f"warning: serving on {host}, not loopback: anyone who can reach this machine can control the "
              "workbench and write files under sessions/; use --host 127.0.0.1 to keep it local",
              file=sys.stderr, flush=True)
    ws = Workspace.load(scene_path)
    server = viser.ViserServer(host=host, port=port, label="workbench", verbose=False)
    try:
        app = build_app(server, ws, sessions_dir=sessions_dir)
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
    args = parser.parse_args(argv)
    try:
        serve(args.scene, args.host, args.port, open_browser=args.open, sessions_dir=args.sessions)
    except WorkbenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
