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

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ("--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--ignore-gpu-blocklist", "--disable-dev-shm-usage")
REPO = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(port: int, sessions_dir: Path, test_lighting: bool = True, timeout: float = 60.0,
                 log_path: Path | None = None) -> subprocess.Popen:
    """`python -m workbench.app.server --port PORT` in a subprocess; returns once it printed its URL."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               PYTHONUNBUFFERED="1", OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    if test_lighting:
        env["WORKBENCH_TEST_LIGHTING"] = "1"
    log = open(log_path or (Path(sessions_dir) / "server.log"), "w+b")  # noqa: SIM115 - lives as long as the server
    proc = subprocess.Popen([sys.executable, "-m", "workbench.app.server", "--port", str(port), "--sessions",
                             str(sessions_dir)], cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    return wait_ready(proc, log, timeout)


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


def launch(playwright):
    """Debian's Chromium, headless, with software WebGL."""
    if not Path(CHROMIUM).exists():
        raise FileNotFoundError(f"{CHROMIUM} not found: install Debian's chromium (apt-get install -y chromium); "
                                "the browser tests use it instead of `playwright install`")
    return playwright.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS), headless=True)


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
