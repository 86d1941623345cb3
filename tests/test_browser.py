"""The workbench in a real browser: `python -m workbench.app.server` in a subprocess, Debian's Chromium driven by
playwright (no `playwright install`). Fails, never skips, when Chromium or playwright is missing (CI installs
chromium with apt)."""

from __future__ import annotations

import io
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest

from workbench.app import headless
from workbench.app.export import replay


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
    server = headless.start_server(port, sessions)
    try:
        with sync_playwright() as p:
            browser = headless.launch(p)
            try:
                page = headless.open_workbench(browser, f"http://127.0.0.1:{port}")
                headless.choose(page, "Start", "B")
                headless.choose(page, "Goal", "T")
                headless.choose(page, "Representation", "explicit")
                headless.choose(page, "Metric", "kinetic")
                headless.set_number(page, "Budget (s)", 8)
                headless.set_number(page, "Seed", 1)
                page.wait_for_timeout(300)
                page.get_by_role("button", name="Plan", exact=True).click()
                finished = page.get_by_text(re.compile(r"^(Done B→T explicit/kinetic|Error:)"))
                finished.wait_for(timeout=240_000)
                assert finished.inner_text().startswith("Done"), f"planning failed: {finished.inner_text()}"
                row = page.locator("table tbody tr").first
                row.get_by_text("B→T exp").wait_for(timeout=10_000)
                text = row.inner_text()
                assert "kinetic" in text and "B→T exp" in text
                page.wait_for_timeout(1000)
                shot = tmp_path / "workbench.png"
                page.screenshot(path=str(shot))
                canvas = _canvas_pixels(page, Image)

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
                    viewer.goto(httpd.url)
                    viewer.locator("canvas").first.wait_for(timeout=60_000)
                    viewer.wait_for_timeout(4000)
                    replayed = _canvas_pixels(viewer, Image)
                finally:
                    httpd.shutdown()
                    httpd.server_close()
            finally:
                browser.close()
    finally:
        headless.stop_server(server)
    assert shot.stat().st_size > 10_000
    for what, pixels in (("workbench", canvas), ("replay", replayed)):
        assert pixels.std() > 10.0, f"the {what} canvas looks blank (pixel std {pixels.std():.1f})"
        assert len(np.unique(pixels.round())) > 50, f"the {what} canvas has almost no distinct grey levels"


def _canvas_pixels(page, Image) -> np.ndarray:
    """Grey levels of the 3D canvas, cut from a page screenshot (an element screenshot waits for the canvas to stop
    changing, which a playing recording never does)."""
    box = page.locator("canvas").first.bounding_box()
    clip = box if box and box["width"] > 10 and box["height"] > 10 else None
    png = page.screenshot(clip=clip, timeout=120_000)
    return np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float)
