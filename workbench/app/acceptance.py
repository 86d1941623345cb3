"""Issue 15's acceptance run in a real browser: `python -m workbench.app.acceptance --out docs/browser/ [--budget 3]`.

`workbench serve` runs in a subprocess (low graphics; the CLI, as `measure` starts it) and Debian's Chromium
(/usr/bin/chromium, never `playwright install`), headless through Playwright, drives it as a user would:

1. Goal 'pose (drag)': the gizmo appears on the book at the top compartment's pose, resolved (green);
2. a real mouse drag of the gizmo's y arrow moves the goal sideways: resolved again (green);
3. a drag of its z arrow lifts the book out of reach: red, the reason in words under the Goal control;
4. the same drag back down: green again;
5. Plan M -> that pose (explicit, Euclidean, `--budget` s): the planner's first path on screen;
6. the final motion on screen (Done);
7. the Plots tab: positions, velocities and accelerations against their limits (bottleneck named), the book's
   height and tilt;
8. a second tab opens and chooses Goal T (one shared workspace: the first tab's Goal is T too); the first plays the
   motion back (Space on the focused Play / Pause button) while the second plans M -> T (SECOND_TAB_BUDGET s);
9. the first tab closes mid-plan (`first_closed_mid_plan`: the second's Cancel was still enabled right after);
10. the second's plan finishes.

Each step saves a screenshot `NN-step.png` in the output folder (palette PNGs, small enough to commit) and
`acceptance.json` the figures: drag release -> verdict on the page (s), Plan -> first path and Plan -> Done (s,
from the click), the plot summaries, the second tab's plan outcome, and the tracebacks in the server's log (0).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SHOT_COLORS = 160  # palette size of the saved screenshots
SECOND_TAB_BUDGET = 20.0  # s: the second tab's plan, during which the first tab plays back and is closed


def _log(what: str) -> None:
    print(f"[acceptance {time.strftime('%H:%M:%S')}] {what}", file=sys.stderr, flush=True)


def _shot(page, folder: Path, name: str, shots: list[str]) -> None:
    """A screenshot of the page as a palette PNG `folder/name`."""
    import io

    from PIL import Image

    png = page.screenshot(timeout=120_000)
    image = Image.open(io.BytesIO(png)).convert("RGB").quantize(colors=SHOT_COLORS, method=Image.Quantize.MEDIANCUT)
    image.save(folder / name, optimize=True)
    shots.append(name)
    _log(f"saved {name}")


def _scroll_to(page, text: re.Pattern, attempts: int = 10) -> None:
    """Scroll the first element with `text` into view; the panel may redraw it meanwhile (the plots are rebuilt when
    the selected motion changes), so a detached element is looked up again, up to `attempts` times."""
    from playwright.sync_api import Error

    for attempt in range(attempts):
        try:
            page.get_by_text(text).first.scroll_into_view_if_needed()
            return
        except Error as exc:
            if "not attached" not in str(exc) or attempt == attempts - 1:
                raise
            page.wait_for_timeout(300)


def _verdict(page, before: str | None, safety_ms: float) -> tuple[str, bool]:
    """Wait until the dragged pose's verdict under Goal differs from `before` and is final (green or red); return
    (its text, reachable)."""
    page.get_by_role("tab", name="Plan").click()
    script = """b => { const e = Array.from(document.querySelectorAll('[role=status],[role=alert]'))
      .filter(x => x.textContent.includes('pose x ') && x.offsetParent !== null).pop();
      return e && !e.textContent.includes('resolving') && e.textContent !== b ? e.textContent : null; }"""
    handle = page.wait_for_function(script, arg=before or "", timeout=safety_ms)
    text = handle.json_value()
    return text, "reachable and collision-free" in text


def run(out: Path, budget: float = 3.0, safety: float = 900.0) -> dict:
    """The acceptance run (see the module docstring); screenshots and acceptance.json go to `out`."""
    from playwright.sync_api import sync_playwright

    from workbench.scene import load_scene

    from . import headless
    from .goals import CUSTOM
    from .scene_view import GIZMO_SCALE

    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="workbench-acceptance-"))
    port = headless.free_port()
    proc = headless.start_serve(port, work, low_graphics=True)
    url = f"http://127.0.0.1:{port}"
    safety_ms = safety * 1000
    shots: list[str] = []
    report: dict = {"budget_s": budget, "problem": "M->pose explicit/euclidean, then M->T in a second tab",
                    "screenshots": shots}
    pose = np.array(load_scene().compartments["T"].book_pose, dtype=float)
    try:
        with sync_playwright() as p:
            browser = headless.launch(p)
            try:
                first = headless.open_workbench(browser, url, timeout=safety)
                first.set_default_timeout(safety_ms)
                headless.dismiss_toasts(first)
                headless.choose(first, "Start", "M")
                headless.set_number(first, "Budget (s)", f"{budget:g}")
                headless.choose(first, "Goal", CUSTOM)
                text, ok = _verdict(first, None, safety_ms)
                report["verdicts"] = [text]
                headless.camera_preset(first, "Front")
                _shot(first, out, "01-goal-gizmo-resolved.png", shots)

                trips = []
                for name, axis, pixels in (("02-dragged-sideways.png", (0.0, 1.0, 0.0), 20.0),
                                           ("03-lifted-out-of-reach.png", (0.0, 0.0, 1.0), 80.0),
                                           ("04-back-down-reachable.png", (0.0, 0.0, -1.0), 80.0)):
                    headless.camera_preset(first, "Front")
                    origin = pose[:3, 3]
                    headless.drag_gizmo_arrow(first, origin, np.array(axis), pixels, GIZMO_SCALE)
                    released = time.perf_counter()
                    text, ok = _verdict(first, text, safety_ms)
                    trips.append(round(time.perf_counter() - released, 3))
                    report["verdicts"].append(text)
                    match = re.search(r"x (-?\d+\.\d+), y (-?\d+\.\d+), z (-?\d+\.\d+) m", text)
                    pose[:3, 3] = [float(v) for v in match.groups()]  # where the gizmo is now (rounded to 1 mm)
                    _log(f"{name}: {text}")
                    _shot(first, out, name, shots)
                report["drag_release_to_verdict_s"] = trips
                if not ok:
                    raise RuntimeError(f"the last drag did not end on a reachable pose: {text}")

                live = first.get_by_text(re.compile("path on screen"))
                done = first.get_by_text(re.compile(r"^(Done M→pose|Error:)"))
                click = time.perf_counter()
                first.get_by_role("button", name="Plan", exact=True).click()
                live.first.wait_for(timeout=safety_ms)
                report["first_path_s"] = round(time.perf_counter() - click, 3)
                _shot(first, out, "05-first-path-while-planning.png", shots)
                done.first.wait_for(timeout=safety_ms)
                report["final_motion_s"] = round(time.perf_counter() - click, 3)
                status = first.get_by_text(re.compile(r"^(Done|Error)")).first
                report["status"] = status.locator("..").inner_text()[:300]
                first.wait_for_timeout(1500)
                _shot(first, out, "06-final-motion.png", shots)

                first.get_by_role("tab", name="Plots").click()
                note = first.get_by_text(re.compile("velocity bottleneck")).first
                note.wait_for(timeout=safety_ms)
                report["plots_note"] = note.locator("..").inner_text()[:800]
                _scroll_to(first, re.compile(r"^Left arm velocity"))
                first.wait_for_timeout(1000)
                _shot(first, out, "07-plots-against-limits.png", shots)

                second = headless.open_workbench(browser, url, timeout=safety)
                second.set_default_timeout(safety_ms)
                headless.dismiss_toasts(second)
                headless.choose(second, "Goal", "T")  # shared: the first tab's Goal is T now too
                # a plan long enough that the first tab's screenshot (software WebGL, seconds) and close fall inside it
                headless.set_number(second, "Budget (s)", f"{SECOND_TAB_BUDGET:g}")
                first.get_by_role("tab", name="Playback").click()  # a new problem paused the shared playback
                first.get_by_role("button", name="Play / Pause").focus()
                first.keyboard.press("Space")  # Space on the focused Play / Pause button
                first.get_by_text(re.compile("playing")).first.wait_for(timeout=safety_ms)
                second.get_by_role("button", name="Plan", exact=True).click()
                cancel = second.get_by_role("button", name="Cancel")
                cancel.and_(second.locator(":not([disabled])")).wait_for(timeout=safety_ms)
                _shot(first, out, "08-first-plays-while-second-plans.png", shots)
                first.close()
                report["first_closed_mid_plan"] = cancel.is_enabled()
                _shot(second, out, "09-second-plans-after-first-closed.png", shots)
                finished = second.get_by_text(re.compile(r"^(Done M→T|Error:)")).first
                finished.wait_for(timeout=safety_ms)
                report["second_tab_status"] = finished.locator("..").inner_text()[:300]
                second.wait_for_timeout(1500)
                _shot(second, out, "10-second-done.png", shots)
            finally:
                browser.close()
    finally:
        headless.stop_server(proc)
    log = (work / "serve.log").read_text(errors="replace")
    report["server_tracebacks"] = log.count("Traceback")
    report["load_average_1min"] = round(os.getloadavg()[0], 2)
    (out / "acceptance.json").write_text(json.dumps(report, indent=2, ensure_ascii=False) + "\n")
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m workbench.app.acceptance", description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="docs/browser", help="folder for the screenshots and acceptance.json")
    parser.add_argument("--budget", type=float, default=3.0, help="the plans' budget in seconds (default 3)")
    args = parser.parse_args(argv)
    report = run(Path(args.out), args.budget)
    print(json.dumps(report, indent=2, ensure_ascii=False))
    return 0 if report["server_tracebacks"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
