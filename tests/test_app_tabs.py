"""Many tabs, one server (issue 15), and Space to play. The workbench's model is one shared workspace (viser's
`server.gui` and `server.scene` are shared by every client; see `workbench.app.controller`): every tab shows the
same problem, results and playback. Two Chromium pages against one server: the first plans and plays back (Space on
the focused Play / Pause button); the second sees the first's choices and results, plans while the first plays
back, and the first closes mid-plan; the plan finishes in the second and the server log has no traceback. Plans
end at an iteration cap, and the second plan's result is held back (a gate file, `headless.start_capped_server`)
until the first tab has closed, so the close is mid-plan whatever the machine's speed; nothing asserts on time."""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest

from workbench.app import headless

# M->T explicit/Euclidean and B->T explicit/kinetic, seed 0: both solved (B->T at 4000 too, not at 3000 since the
# explicit steering range is 1.2 rad)
MAX_ITERATIONS = 6000
SAFETY_MS = 600_000  # waits are safety nets


def _set_text(page, label: str, value) -> None:
    row = page.locator("div.mantine-Flex-root").filter(has=page.get_by_text(label, exact=True)).last
    box = row.locator("input").first
    box.fill(str(value))
    box.press("Enter")


def _status_time(page) -> str:
    """The playback status line ('... t = 1.23 / 4.56 s, playing ...') as the page shows it."""
    return page.get_by_text(re.compile(r" t = [0-9.]+ / ")).first.inner_text()


def test_two_tabs_share_one_workspace_and_survive_a_close_mid_plan(tmp_path):
    if not Path(headless.CHROMIUM).exists():
        pytest.fail(f"{headless.CHROMIUM} is missing: apt-get install -y chromium")
    from playwright.sync_api import expect, sync_playwright

    port = headless.free_port()
    sessions = tmp_path / "sessions"
    sessions.mkdir()
    gate = tmp_path / "gate"  # while it is missing, a finished plan's result is held back: the plan still runs
    gate.touch()
    server = headless.start_capped_server(port, sessions, MAX_ITERATIONS, gate=gate)
    url = f"http://127.0.0.1:{port}"
    try:
        with sync_playwright() as p:
            browser = headless.launch(p)
            try:
                first = headless.open_workbench(browser, url, timeout=SAFETY_MS / 1000)
                first.set_default_timeout(SAFETY_MS)
                headless.dismiss_toasts(first)
                headless.choose(first, "Start", "M")
                _set_text(first, "Budget (s)", 600)
                first.get_by_role("button", name="Plan", exact=True).click()
                done = first.get_by_text(re.compile(r"^(Done M→T explicit/euclidean|Error:)"))
                done.wait_for()
                assert done.inner_text().startswith("Done"), done.inner_text()
                first.get_by_role("tab", name="Playback").click()
                # Space plays: the browser presses the focused Play / Pause button (viser 1.1.1 sends no key events)
                first.get_by_role("button", name="Play / Pause").focus()
                first.keyboard.press("Space")
                first.get_by_text(re.compile(r"playing")).first.wait_for()

                # the second tab sees the same workspace: the first tab's problem and its result
                second = headless.open_workbench(browser, url, timeout=SAFETY_MS / 1000)
                second.set_default_timeout(SAFETY_MS)
                headless.dismiss_toasts(second)
                assert second.get_by_label("Start", exact=True).input_value() == "M"
                second.locator("table tbody tr").filter(has_text="M→T exp").first.wait_for()

                # ... and plans while the first plays back; its choices show in the first tab too
                headless.choose(second, "Start", "B")
                headless.choose(second, "Metric", "kinetic")
                first.get_by_role("tab", name="Plan").click()
                expect(first.get_by_label("Start", exact=True)).to_have_value("B", timeout=SAFETY_MS)
                first.get_by_role("tab", name="Playback").click()
                # a new problem pauses the (shared) playback to show its start: the first tab plays again
                first.get_by_role("button", name="Play", exact=True).first.click()
                first.get_by_text(re.compile(r"playing")).first.wait_for()
                gate.unlink()
                second.get_by_role("button", name="Plan", exact=True).click()
                cancel = second.get_by_role("button", name="Cancel")
                cancel.and_(second.locator(":not([disabled])")).wait_for()  # the job runs
                before = _status_time(first)
                end = time.monotonic() + SAFETY_MS / 1000  # a safety net, not a bound
                while _status_time(first) == before:  # playback goes on in the first tab while the second plans
                    assert time.monotonic() < end, "the first tab's playback stopped while the second planned"
                    first.wait_for_timeout(200)
                first.close()  # mid-plan: the job is still running (held at the gate)
                assert cancel.is_enabled()
                gate.touch()

                finished = second.get_by_text(re.compile(r"^(Done B→T explicit/kinetic|Error:)"))
                finished.wait_for()
                assert finished.inner_text().startswith("Done"), finished.inner_text()
                rows = second.locator("table tbody tr")
                assert rows.filter(has_text="B→T exp").count() == 1 and rows.filter(has_text="M→T exp").count() == 1
                # the runner goes idle after showing the result: Plan is enabled again
                expect(second.get_by_role("button", name="Plan", exact=True)).to_be_enabled(timeout=SAFETY_MS)
            finally:
                browser.close()
    finally:
        headless.stop_server(server)
    log = (sessions / "server.log").read_text(errors="replace")
    assert "Traceback" not in log, log
