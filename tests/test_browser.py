"""The workbench in a real browser: `python -m workbench.app.server` in a subprocess, Debian's Chromium driven by
playwright (no `playwright install`). Fails, never skips, when Chromium or playwright is missing (CI installs
chromium with apt)."""

from __future__ import annotations

import io
import re
import subprocess
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from workbench.app import headless
from workbench.app.motions import METRIC_COLORS
from workbench.app.replay import replay

# B->T explicit/kinetic, seed 0: solved (at 4000 too, not at 3000 since the explicit steering range is 1.2 rad)
MAX_ITERATIONS = 6000
SAFETY_BUDGET = 600  # the panel's budget: a safety net, the plan ends at MAX_ITERATIONS


def _start_capped_server(port: int, sessions: Path) -> subprocess.Popen:
    return headless.start_capped_server(port, sessions, MAX_ITERATIONS)


def test_plan_in_the_browser(tmp_path):
    if not Path(headless.CHROMIUM).exists():
        pytest.fail(f"{headless.CHROMIUM} is missing: apt-get install -y chromium (the browser test needs Debian's "
                    "Chromium; it does not use `playwright install`)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.fail("the playwright Python package is missing: pip install playwright (the browser comes from apt)")
    from PIL import Image

    port = headless.free_port()
    sessions = tmp_path / "sessions"
    sessions.mkdir()
    server = _start_capped_server(port, sessions)
    try:
        with sync_playwright() as p:
            browser = headless.launch(p)
            try:
                page = headless.open_workbench(browser, f"http://127.0.0.1:{port}", timeout=300)
                page.set_default_timeout(300_000)  # a safety net: software WebGL on a busy machine is slow
                headless.choose(page, "Start", "B")
                headless.choose(page, "Goal", "T")
                headless.choose(page, "Representation", "explicit")
                headless.choose(page, "Metric", "kinetic")
                _set_number(page, "Budget (s)", SAFETY_BUDGET)
                _set_number(page, "Seed", 0)
                page.wait_for_timeout(300)
                before = _canvas_pixels(page, Image)
                page.get_by_role("button", name="Plan", exact=True).click()
                finished = page.get_by_text(re.compile(r"^(Done B→T explicit/kinetic|Error:)"))
                finished.wait_for(timeout=SAFETY_BUDGET * 1000)
                assert finished.inner_text().startswith("Done"), f"planning failed: {finished.inner_text()}"
                row = page.locator("table tbody tr").first
                row.get_by_text("B→T exp").wait_for(timeout=10_000)
                text = row.inner_text()
                assert "kinetic" in text and "B→T exp" in text
                canvas = _wait_for_path(page, Image, DRAWN)  # the kinetic (green) path is drawn
                shot = tmp_path / "workbench.png"
                page.screenshot(path=str(shot))

                # export: the session is saved under sessions/ and offered as a download
                page.get_by_role("tab", name="Session").click()
                page.get_by_role("button", name="Export", exact=True).click()
                link = page.locator("a[download$='.zip']").first  # viser offers the file in a notification
                link.wait_for(timeout=180_000)
                with page.expect_download(timeout=60_000) as download:
                    link.click()
                zipped = tmp_path / download.value.suggested_filename
                download.value.save_as(zipped)
                assert zipped.suffix == ".zip"
                name = zipped.stem
                json_path = sessions / name / f"{name}.json"
                assert json_path.is_file(), f"the export did not save {json_path}"
                with zipfile.ZipFile(zipped) as zf:
                    assert {f"{name}.json", f"{name}.npz", f"{name}.viser"} <= set(zf.namelist())

                # the replay viewer (static/ + stdlib http.server) plays the export's recording
                page.close()  # one software-rendered WebGL page at a time
                httpd = replay(str(json_path), "127.0.0.1", 0, block=False)
                try:
                    viewer = browser.new_page(viewport={"width": 960, "height": 640})
                    viewer.set_default_timeout(300_000)
                    viewer.goto(httpd.url)
                    viewer.locator("canvas").first.wait_for(timeout=60_000)
                    replayed = _wait_for_path(viewer, Image, DRAWN_REPLAY)
                finally:
                    httpd.shutdown()
                    httpd.server_close()
            finally:
                browser.close()
    finally:
        headless.stop_server(server)
    assert shot.stat().st_size > 10_000
    r, g, b = METRIC_COLORS["kinetic"]
    assert g - max(r, b) > 60  # the path is green: what _path_pixels counts
    assert _path_pixels(before) == 0, "green is on the scene before any plan: the path check below cannot work"
    for what, pixels, drawn in (("workbench", canvas, DRAWN), ("replay", replayed, DRAWN_REPLAY)):
        grey = pixels.mean(axis=2)
        assert grey.std() > 10.0, f"the {what} canvas looks blank (pixel std {grey.std():.1f})"
        assert len(np.unique(grey.round())) > 50, f"the {what} canvas has almost no distinct grey levels"
        assert _path_pixels(pixels) >= drawn, f"no kinetic-energy path drawn on the {what} canvas"


# The kinetic-energy motion's line and velocity ellipsoids are green (METRIC_COLORS["kinetic"]); nothing else in the
# 3D scene is (white arms, grey grid, brown shelf, red book), except the axes gizmo in the bottom-left corner and
# the panel's icons, both cut away. Measured on B->T explicit/kinetic seed 1: 0 such pixels before Plan, 995 after,
# 157 in the replay viewer (where the moving arms hide part of the path).
DRAWN, DRAWN_REPLAY = 400, 60


def _path_pixels(rgb: np.ndarray) -> int:
    """Green-dominant pixels (G above both R and B by 20) of a screenshot, outside the workbench panel (the right
    420 px of a 1280 px page) and the axes gizmo (bottom-left 100 px square)."""
    h, w, _ = rgb.shape
    green = rgb[..., 1] - np.maximum(rgb[..., 0], rgb[..., 2]) > 20.0
    green[h - 100:, :100] = False
    if w >= 1280:
        green[:, w - 420:] = False
    return int(green.sum())


def _set_number(page, label: str, value) -> None:
    """Type `value` into the panel row labelled `label` and press Enter. The row, not `get_by_label`: on a busy
    machine the panel re-renders between headless.field's count() and its fill(), and the label lookup it took then
    never resolves again (measured with two CPU hogs)."""
    row = page.locator("div.mantine-Flex-root").filter(has=page.get_by_text(label, exact=True)).last
    box = row.locator("input").first
    box.fill(str(value))
    box.press("Enter")


def _wait_for_path(page, Image, drawn: int, safety: float = 120.0) -> np.ndarray:
    """The canvas once the path covers `drawn` pixels (or the last try after `safety` s, a safety net: the test's
    assertions then say what is missing); a replay's recording plays, so a later frame may show more of it."""
    end = time.monotonic() + safety
    while True:
        rgb = _canvas_pixels(page, Image)
        if _path_pixels(rgb) >= drawn or time.monotonic() > end:
            return rgb
        page.wait_for_timeout(500)


def _canvas_pixels(page, Image) -> np.ndarray:
    """RGB (H, W, 3) of the 3D canvas, cut from a page screenshot (an element screenshot waits for the canvas to stop
    changing, which a playing recording never does)."""
    box = page.locator("canvas").first.bounding_box()
    clip = box if box and box["width"] > 10 and box["height"] > 10 else None
    png = page.screenshot(clip=clip, timeout=120_000)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)


def _coloured(rgb: np.ndarray, color: tuple[int, int, int]) -> int:
    """Pixels of a screenshot (H, W, 3) whose dominant channel is that of `color` (green or red) by 60 levels,
    outside the panel (the right 420 px of a 1280 px page) and the axes gizmo (bottom-left 100 px square)."""
    h, w, _ = rgb.shape
    c = int(np.argmax(color))
    others = [k for k in range(3) if k != c]
    mask = rgb[..., c] - np.maximum(rgb[..., others[0]], rgb[..., others[1]]) > 60.0
    mask[h - 100:, :100] = False
    if w >= 1280:
        mask[:, w - 420:] = False
    return int(mask.sum())


def test_drag_the_goal_in_the_browser(tmp_path):
    """A real mouse drag of the gizmo's z arrow in Chromium: the server resolves the dragged goal and the book turns
    from green (the top compartment's pose: reachable) to red (lifted out of reach), with the reason in the panel."""
    from PIL import Image
    from playwright.sync_api import sync_playwright

    from workbench.app.goals import CUSTOM
    from workbench.app.scene_view import GIZMO_SCALE, REACHABLE_COLOR, UNREACHABLE_COLOR
    from workbench.scene import load_scene

    top = load_scene().compartments["T"].book_pose
    port = headless.free_port()
    sessions = tmp_path / "sessions"
    sessions.mkdir()
    server = headless.start_server(port, sessions)
    try:
        with sync_playwright() as p:
            browser = headless.launch(p)
            try:
                page = headless.open_workbench(browser, f"http://127.0.0.1:{port}", timeout=120)
                page.set_default_timeout(120_000)  # a safety net: software WebGL on a busy machine is slow
                headless.dismiss_toasts(page)
                headless.choose(page, "Goal", CUSTOM)
                page.get_by_text("reachable and collision-free").first.wait_for()
                headless.camera_preset(page, "Front")
                green = _canvas_pixels(page, Image)
                headless.drag_gizmo_arrow(page, top[:3, 3], np.array([0.0, 0.0, 1.0]), 80.0, GIZMO_SCALE)
                page.get_by_role("tab", name="Plan").click()  # the verdict is shown under the Goal control
                reason = page.get_by_role("alert").filter(has_text="out of the left arm's reach").filter(
                    has_text="tilt")  # the verdict under Goal (the refusal beside it names no coordinates)
                reason.first.wait_for()
                page.wait_for_timeout(1000)  # the book's new colour is sent with the verdict
                red = _canvas_pixels(page, Image)
                text = reason.first.inner_text()
            finally:
                browser.close()
    finally:
        headless.stop_server(server)
    log = (sessions / "server.log").read_text(errors="replace")
    assert "Traceback" not in log, log
    z = float(re.search(r"z (\d+\.\d+) m", text).group(1))
    assert z > top[2, 3] + 0.05, f"the drag did not lift the goal: {text}"  # the browser's drag reached the server
    assert _coloured(green, REACHABLE_COLOR) > _coloured(red, REACHABLE_COLOR) + 300, "no green book before the drag"
    assert _coloured(red, UNREACHABLE_COLOR) > _coloured(green, UNREACHABLE_COLOR) + 300, "no red book after it"
