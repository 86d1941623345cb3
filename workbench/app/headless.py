"""Headless-browser helpers shared by the browser test and `python -m workbench.app.measure`: start the workbench
in a subprocess, launch Debian's Chromium through playwright (never `playwright install`), and drive the panel.

Software WebGL is slow on small machines; the server subprocess gets WORKBENCH_TEST_LIGHTING=1 (no shadows, no
environment map, an ambient light) unless told otherwise.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ("--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--ignore-gpu-blocklist", "--disable-dev-shm-usage")
REPO = Path(__file__).resolve().parents[2]


DEFAULT_FOV = 1.3089969389957472  # rad (75 deg): the vertical field of view of viser's camera unless changed
# `python -m workbench.app.server` with every plan request capped at {max_iterations} (the panel has no such
# field), so that a plan's outcome does not depend on how busy the machine is; with a gate file, a finished job's
# result is held back while the file is missing, so a test decides when a plan ends ("mid-plan" is then certain)
CAPPED_SERVER = """
import functools, os, sys
from pathlib import Path
import workbench.app.controller as controller
import workbench.app.worker as worker
controller.PlanRequest = functools.partial(controller.PlanRequest, max_iterations={max_iterations})
GATE = os.environ.get("WORKBENCH_TEST_GATE")
if GATE:
    class Gated:
        def __init__(self, job):
            self.job, self.result = job, None
        def __getattr__(self, name):
            return getattr(self.job, name)
        def poll(self):
            if self.result is None:
                self.result = self.job.poll()
            return self.result if Path(GATE).exists() else None
    take = worker.WorkerPool.take
    worker.WorkerPool.take = lambda pool, request, smooth=False: Gated(take(pool, request, smooth))
from workbench.app.server import main
sys.exit(main(sys.argv[1:]))
"""


def server_env(low_graphics: bool = True, **extra: str) -> dict[str, str]:
    """The environment of a workbench server subprocess: this repository on PYTHONPATH, unbuffered output,
    single-threaded BLAS, WORKBENCH_TEST_LIGHTING "1" (low graphics) or "0", and `extra`."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               PYTHONUNBUFFERED="1", OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
               WORKBENCH_TEST_LIGHTING="1" if low_graphics else "0")
    env.update(extra)
    return env


def spawn_server(args: list[str], cwd: Path, env: dict[str, str], log_path: Path,
                 timeout: float) -> subprocess.Popen:
    """`python ARGS` (a workbench server) in `cwd` with `env`, its output to `log_path`; returns once it printed its
    URL (`wait_ready`)."""
    log = open(log_path, "w+b")  # noqa: SIM115 - lives as long as the server
    proc = subprocess.Popen([sys.executable, *args], cwd=cwd, env=env, stdout=log, stderr=subprocess.STDOUT)
    return wait_ready(proc, log, timeout)


def start_capped_server(port: int, sessions: Path, max_iterations: int, timeout: float = 300.0,
                        gate: Path | None = None) -> subprocess.Popen:
    """The workbench server in a subprocess (low graphics) whose plans stop at `max_iterations`; its output goes to
    `sessions/server.log`. With `gate`, a plan's result is held back while that file does not exist. Returns once
    it printed its URL."""
    env = server_env(**({"WORKBENCH_TEST_GATE": str(gate)} if gate is not None else {}))
    code = CAPPED_SERVER.format(max_iterations=int(max_iterations))
    return spawn_server(["-c", code, "--port", str(port), "--sessions", str(sessions)], REPO, env,
                        Path(sessions) / "server.log", timeout)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(port: int, sessions_dir: Path, test_lighting: bool = True, timeout: float = 60.0,
                 log_path: Path | None = None) -> subprocess.Popen:
    """`python -m workbench.app.server --port PORT` in a subprocess; returns once it printed its URL."""
    return spawn_server(["-m", "workbench.app.server", "--port", str(port), "--sessions", str(sessions_dir)], REPO,
                        server_env(test_lighting), log_path or (Path(sessions_dir) / "server.log"), timeout)


def start_serve(port: int, workdir: Path, low_graphics: bool = True, timeout: float = 300.0) -> subprocess.Popen:
    """`workbench serve --port PORT` (the CLI, through `python -m workbench.cli`) on the shipped scene in `workdir`
    (its sessions/ and serve.log go there); returns once it printed its URL."""
    scene = REPO / "scenes" / "bimanual_shelf.toml"
    return spawn_server(["-m", "workbench.cli", "--scene", str(scene), "serve", "--port", str(port)], workdir,
                        server_env(low_graphics), workdir / "serve.log", timeout)


def wait_ready(proc: subprocess.Popen, log, timeout: float) -> subprocess.Popen:
    """Return `proc` (a workbench server writing to the binary file `log`, kept as `proc.log`) once it printed
    "workbench ready"; stop it and raise RuntimeError with its output when it exits or `timeout` (s, a safety net
    for a hung start-up) passes first."""
    proc.log = log
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        log.seek(0)
        if b"workbench ready" in log.read():
            return proc
        time.sleep(0.2)
    log.seek(0)
    text = log.read().decode(errors="replace")
    stop_server(proc)
    raise RuntimeError(f"the workbench did not start (exit code {proc.returncode}):\n{text}")


def stop_server(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
    with contextlib.suppress(Exception):
        proc.log.close()


def launch(playwright, args: tuple[str, ...] = CHROMIUM_ARGS):
    """Debian's Chromium, headless, with software WebGL (`args`: its command-line switches)."""
    if not Path(CHROMIUM).exists():
        raise FileNotFoundError(f"{CHROMIUM} not found: install Debian's chromium (apt-get install -y chromium); "
                                "the browser tests use it instead of `playwright install`")
    return playwright.chromium.launch(executable_path=CHROMIUM, args=list(args), headless=True)


def open_workbench(browser, url: str, width: int = 1280, height: int = 800, timeout: float = 90.0):
    page = browser.new_page(viewport={"width": width, "height": height})
    page.goto(url)
    page.get_by_role("button", name="Plan", exact=True).wait_for(timeout=timeout * 1000)
    return page


def choose(page, label: str, option: str) -> None:
    """Pick `option` in the Mantine combobox labelled `label`."""
    page.get_by_label(label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()


def field(page, label: str):
    """The input of the panel row labelled `label`. viser 1.1.1 points a text field's <label> at no element (the
    input gets Mantine's own id), so when `get_by_label` finds nothing, the input is taken from the innermost
    row that holds the label's text."""
    by_label = page.get_by_label(label, exact=True)
    if by_label.count() > 0:
        return by_label
    row = page.locator("div.mantine-Flex-root").filter(has=page.get_by_text(label, exact=True)).last
    return row.locator("input").first


def set_number(page, label: str, value: float | str) -> None:
    """Type `value` into the field labelled `label` (a number or a text field) and press Enter."""
    box = field(page, label)
    box.fill(str(value))
    box.press("Enter")


def dismiss_toasts(page) -> None:
    """Hide the client's notifications (e.g. 'Software WebGL rendering detected') so screenshots show the scene.
    A style rule, not clicks: with software WebGL a click on a close button can take seconds."""
    page.add_style_tag(content=".mantine-Notifications-root, .mantine-Notification-root { display: none !important; }")


def project(point: np.ndarray, position: np.ndarray, look_at: np.ndarray, box: dict, fov: float = DEFAULT_FOV,
            up: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> tuple[float, float]:
    """Page pixel (x, y) of a world point (3,) m seen by a perspective camera at `position` looking at `look_at`
    with vertical field of view `fov` (rad), on a canvas whose page box is `box` (x, y, width, height in px)."""
    pos = np.asarray(position, dtype=float)
    f = np.asarray(look_at, dtype=float) - pos
    f /= np.linalg.norm(f)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = np.asarray(point, dtype=float) - pos
    x, y, z = d @ r, d @ u, d @ f
    t = np.tan(fov / 2)
    nx, ny = x / (z * t * box["width"] / box["height"]), y / (z * t)
    return float(box["x"] + (nx + 1) / 2 * box["width"]), float(box["y"] + (1 - ny) / 2 * box["height"])


def camera_preset(page, name: str) -> None:
    """Press a camera preset (Show tab) and give the view a moment to move there."""
    page.get_by_role("tab", name="Show").click()
    page.get_by_role("button", name=name, exact=True).first.click()
    page.wait_for_timeout(1500)


def drag_gizmo_arrow(page, origin: np.ndarray, axis: np.ndarray, pixels: float, scale: float, preset: str = "Front",
                     steps: int = 10) -> None:
    """Drag the transform gizmo at world `origin` (3,) by its arrow along world `axis` (3,), a signed unit axis (the
    gizmo's own axes are the book's, here aligned with the world's), over `pixels` px on screen; the camera
    must be at `preset` (`scene_view.CAMERA_PRESETS`, viser's default field of view). `scale` is the gizmo's."""
    from .scene_view import CAMERA_PRESETS

    position, look_at = (np.array(v, dtype=float) for v in CAMERA_PRESETS[preset])
    box = page.locator("canvas").first.bounding_box()
    axis = np.asarray(axis, dtype=float)
    arrow = np.abs(axis)  # the gizmo draws arrows along its positive axes only: grab that one ...
    grab = project(origin + 0.7 * scale * arrow, position, look_at, box)
    tip = project(origin + scale * arrow, position, look_at, box)
    base = project(origin, position, look_at, box)
    direction = np.subtract(tip, base) * np.sign(axis.sum())  # ... and move along or against it
    direction = direction / max(float(np.linalg.norm(direction)), 1e-9)
    page.mouse.move(*grab)
    page.mouse.down()
    for k in range(1, steps + 1):
        page.mouse.move(grab[0] + direction[0] * pixels * k / steps, grab[1] + direction[1] * pixels * k / steps)
        page.wait_for_timeout(40)
    page.mouse.up()
