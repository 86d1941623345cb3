"""Cross-site websocket hijacking: only the workbench's own origin (and --allow-origin ones) may open its websocket.

A page on any site can open ws://127.0.0.1:PORT from the user's browser; the browser then sends that page's Origin.
These tests play the browser with the `websockets` client. Every case runs under an alarm so nothing hangs.
"""

from __future__ import annotations

import asyncio
import os
import re
import subprocess
import sys
import time

import msgspec
import pytest
import viser
import websockets
from limits import alarm
from websockets.exceptions import InvalidStatus

from workbench.app.server import new_server, normalize_origin
from workbench.errors import WorkbenchError

SUBPROTOCOL = f"viser-v{viser.__version__}"
CASE_SECONDS = 60


@pytest.fixture(autouse=True)
def time_limit():
    with alarm(CASE_SECONDS):
        yield


async def _handshake(port: int, origin: str | None) -> str:
    """'accepted' (and one server message received) or 'refused <status>'."""
    try:
        async with websockets.connect(f"ws://127.0.0.1:{port}", origin=origin, subprotocols=[SUBPROTOCOL],
                                      open_timeout=10, max_size=None) as conn:
            await asyncio.wait_for(conn.recv(), timeout=10)
            return "accepted"
    except InvalidStatus as exc:
        return f"refused {exc.response.status_code}"


def handshake(port: int, origin: str | None) -> str:
    return asyncio.run(_handshake(port, origin))


@pytest.fixture
def server():
    s = new_server("127.0.0.1", 0, allow_origin=["https://Trusted.example:9443/"])
    s.gui.add_markdown("hello")
    yield s
    s.stop()


def test_foreign_origin_refused(server):
    port = server.get_port()
    assert handshake(port, "http://evil.example") == "refused 403"
    assert handshake(port, "null") == "refused 403"  # sandboxed iframes, file:// pages
    assert handshake(port, f"http://127.0.0.1:{port + 1}") == "refused 403"  # another local server's page
    assert handshake(port, f"http://evil.example:{port}") == "refused 403"  # DNS rebinding keeps the port
    assert not server.get_clients()


def test_own_and_named_origins_accepted(server):
    port = server.get_port()
    for origin in (f"http://127.0.0.1:{port}", f"http://localhost:{port}", f"http://LOCALHOST:{port}",
                   "https://trusted.example:9443", None):
        assert handshake(port, origin) == "accepted", origin


def test_refused_client_cannot_drive_the_gui(server):
    """The hijack itself: a foreign page sends a GUI update; it never reaches the handle."""
    port = server.get_port()
    button = server.gui.add_button("Plan")
    clicks = []
    button.on_click(lambda e: clicks.append(e))
    camera = {"type": "ViewerCameraMessage", "wxyz": (1.0, 0.0, 0.0, 0.0), "position": (1.0, 1.0, 1.0),
              "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 400, "image_width": 400,
              "look_at": (0.0, 0.0, 0.0), "up_direction": (0.0, 0.0, 1.0)}
    click = {"type": "GuiUpdateMessage", "uuid": button._impl.uuid, "updates": {"value": True}}

    async def attack(origin):
        async with websockets.connect(f"ws://127.0.0.1:{port}", origin=origin, subprotocols=[SUBPROTOCOL],
                                      open_timeout=10, max_size=None) as conn:
            await conn.send(msgspec.msgpack.encode(camera))
            await conn.send(msgspec.msgpack.encode(click))
            await asyncio.sleep(0.5)

    with pytest.raises(InvalidStatus):
        asyncio.run(attack("http://evil.example"))
    assert clicks == []
    asyncio.run(attack(f"http://127.0.0.1:{port}"))  # the same messages from the workbench's own page work
    deadline = time.monotonic() + 20
    while not clicks and time.monotonic() < deadline:
        time.sleep(0.05)
    assert len(clicks) == 1


def test_bad_allow_origin_is_an_error():
    for bad in ("evil.example", "javascript:alert(1)", "http://x.example/path", "http://u:p@x.example"):
        with pytest.raises(WorkbenchError, match="allow-origin"):
            normalize_origin(bad)
    assert normalize_origin("HTTP://Host.Example:8080/") == "http://host.example:8080"


def test_workbench_serve_refuses_foreign_origin(tmp_path):
    """The real command: `workbench serve --port 0 --allow-origin ...` in a subprocess."""
    env = {**os.environ, "WORKBENCH_TEST_LIGHTING": "1", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "workbench.cli", "serve", "--port", "0",
                             "--allow-origin", "http://trusted.example:8080"],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        port = None
        lines = []
        for line in proc.stdout:
            lines.append(line)
            if m := re.search(r"http://127\.0\.0\.1:(\d+)", line):
                port = int(m.group(1))
                break
        assert port, "".join(lines)
        assert handshake(port, "http://evil.example") == "refused 403"
        assert handshake(port, f"http://127.0.0.1:{port}") == "accepted"
        assert handshake(port, "http://trusted.example:8080") == "accepted"
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
