"""Measure the workbench in a real browser: `python -m workbench.app.measure --budget 3 [--json FILE]`.

`workbench serve` runs in a subprocess (low graphics through WORKBENCH_TEST_LIGHTING=1 unless `--full-lighting`);
Debian's Chromium (/usr/bin/chromium, never `playwright install`), headless through Playwright, opens it and
plans M->T explicit/Euclidean at the given budget. Reported, from the browser's side:

- `page_ready_s`: goto -> the Plan button and the 3D canvas are on the page;
- `first_path_s`: Plan click -> the panel's anytime note says a path is on screen (the planner's best so far,
  drawn while it plans, or the raw path before post-processing). The note is sent right after the path's line and
  label on the same websocket, so the path is in the browser's scene by then (viser's 3D labels are WebGL text,
  not DOM, so the note is what a page query can see);
- `final_motion_s`: Plan click -> the status line says Done (sent after the finished motion's overlays);
  both times on the page's own clock (`performance.now()` at the click and when a mutation first shows the text),
  so they do not wait for the round trips below (`timing` says "page clock"; "polled" if no mutation was seen, and
  then a time may be up to one round trip late);
- `round_trip_ms_median` (and max, count): typing a budget the panel refuses -> its refusal on the page, and back,
  while the plan runs (a browser -> server -> browser round trip through a callback);
- `playback_fps`: frames the page actually drew per second while the motion plays (requestAnimationFrame
  callbacks; three.js draws in them), and `playback_updates_per_s`: playback status updates that reached the page;
  `idle_fps` the same frame count before Play, for comparison.

Optionally (`--screenshot FILE`) a Chromium screenshot of 'Compare metrics' on B->T (docs/screenshot.png).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

CHROMIUM_ARGS = ("--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--disable-background-networking",
                 "--disable-dev-shm-usage", "--disable-extensions", "--disable-sync", "--no-first-run",
                 "--mute-audio", "--disable-default-apps")
PROBLEM = ("M", "T", "explicit", "euclidean")


def _log(what: str) -> None:
    print(f"[measure {time.strftime('%H:%M:%S')}] {what}", file=sys.stderr, flush=True)


def _round_trip(page, text: str, visible: bool, timeout_ms: float) -> float:
    """Type `text` into the budget field; seconds until its refusal is shown (`visible`) or gone."""
    from . import headless

    box = headless.field(page, "Budget (s)")
    alert = page.get_by_role("alert").filter(has_text="budget")
    t0 = time.perf_counter()
    box.fill(text)
    if visible:
        alert.first.wait_for(state="visible", timeout=timeout_ms)
    else:
        page.wait_for_function("() => !Array.from(document.querySelectorAll('[role=alert]'))"
                               ".some(e => e.textContent.includes('budget') && e.offsetParent !== null)",
                               timeout=timeout_ms)
    return time.perf_counter() - t0


FRAME_COUNTER = """() => { window.__frames = 0; const tick = () => { window.__frames++; requestAnimationFrame(tick); };
requestAnimationFrame(tick); }"""
STATUS_COUNTER = """() => { window.__updates = 0;
const el = Array.from(document.querySelectorAll('p, div')).filter(e => / t = [0-9.]+ \\/ /.test(e.textContent)).pop();
if (!el) return false; let last = el.textContent;
new MutationObserver(() => { if (el.textContent !== last) { last = el.textContent; window.__updates++; } })
  .observe(el, {subtree: true, childList: true, characterData: true}); return true; }"""

TEXT_MARKS = """(patterns) => { window.__marks = {}; window.__click = null;
document.addEventListener('click', () => { if (window.__click === null) window.__click = performance.now(); }, true);
const tests = Object.entries(patterns).map(([name, source]) => [name, new RegExp(source)]);
const test = (node) => { const el = node && (node.nodeType === 3 ? node.parentElement : node);
  if (!el || !el.textContent) return; const text = el.textContent.trim();
  for (const [name, re] of tests)
    if (!(name in window.__marks) && re.test(text)) window.__marks[name] = performance.now(); };
new MutationObserver((records) => { for (const r of records) { test(r.target); r.addedNodes.forEach(test); } })
  .observe(document.body, {subtree: true, childList: true, characterData: true}); }"""


def measure(budget: float = 3.0, seed: int = 0, low_graphics: bool = True, safety: float = 900.0,
            playback_seconds: float = 5.0, shots: Path | None = None) -> dict:
    """Run the measurement (see the module docstring); with `shots`, save screenshots of the Plan and Plots tabs
    there after measuring."""
    from playwright.sync_api import sync_playwright

    from . import headless

    work = Path(tempfile.mkdtemp(prefix="workbench-measure-"))
    port = headless.free_port()
    proc = headless.start_serve(port, work, low_graphics)
    start, goal, representation, metric = PROBLEM
    out: dict = {"budget_s": budget, "problem": f"{start}->{goal} {representation}/{metric}", "seed": seed,
                 "low_graphics": low_graphics, "chromium_args": list(CHROMIUM_ARGS)}
    try:
        with sync_playwright() as p:
            browser = headless.launch(p, CHROMIUM_ARGS)
            try:
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                page.set_default_timeout(safety * 1000)
                t0 = time.perf_counter()
                page.goto(f"http://127.0.0.1:{port}")
                page.get_by_role("button", name="Plan", exact=True).wait_for()
                page.locator("canvas").first.wait_for()
                out["page_ready_s"] = round(time.perf_counter() - t0, 3)
                _log(f"page ready in {out['page_ready_s']} s")
                headless.dismiss_toasts(page)
                for label, value in zip(("Start", "Goal", "Representation", "Metric"), PROBLEM, strict=True):
                    headless.choose(page, label, value)
                headless.set_number(page, "Seed", seed)
                headless.set_number(page, "Budget (s)", f"{budget:g}")
                page.wait_for_timeout(500)
                _log("problem set; Plan")
                live_text, done_text = "path on screen", rf"^(Done {start}→{goal}|Error:)"  # see the docstring
                live, done = page.get_by_text(re.compile(live_text)), page.get_by_text(re.compile(done_text))
                page.evaluate(TEXT_MARKS, {"live": live_text, "done": done_text})
                click = time.perf_counter()
                page.get_by_role("button", name="Plan", exact=True).click()
                trips: list[float] = []
                first = None
                while done.count() == 0 and time.perf_counter() - click < safety:
                    if first is None and live.count() > 0:
                        first = time.perf_counter() - click
                    bad = len(trips) % 2 == 0
                    trips.append(_round_trip(page, "abc" if bad else f"{budget:g}", bad, safety * 1000))
                    if first is None and live.count() > 0:
                        first = time.perf_counter() - click
                done_at = time.perf_counter() - click
                if len(trips) % 2 != 0:
                    trips.append(_round_trip(page, f"{budget:g}", False, safety * 1000))
                _log(f"plan done after {len(trips)} round trips; first path {first}")
                marks = page.evaluate("() => ({click: window.__click, ...window.__marks})")
                if marks.get("click") is not None and marks.get("done") is not None:
                    out["timing"] = "page clock"
                    done_at = (marks["done"] - marks["click"]) / 1000
                    first = None if marks.get("live") is None else (marks["live"] - marks["click"]) / 1000
                else:
                    out["timing"] = "polled"  # between round trips: at most one trip late
                out["final_motion_s"] = round(done_at, 3)
                out["first_path_s"] = None if first is None else round(first, 3)
                out["status"] = done.first.inner_text()[:200]
                out["round_trip_ms_median"] = round(1000 * statistics.median(trips), 1) if trips else None
                out["round_trip_ms_max"] = round(1000 * max(trips), 1) if trips else None
                out["round_trips"] = len(trips)
                page.get_by_role("tab", name="Playback").click()
                _log("playback")
                page.evaluate(FRAME_COUNTER)
                page.wait_for_timeout(300)
                f0, t1 = page.evaluate("window.__frames"), time.perf_counter()
                page.wait_for_timeout(playback_seconds * 1000)
                out["idle_fps"] = round((page.evaluate("window.__frames") - f0) / (time.perf_counter() - t1), 1)
                counting = page.evaluate(STATUS_COUNTER)
                page.get_by_role("radio", name="Play").or_(page.get_by_role("button", name="Play", exact=True)) \
                    .first.click()
                page.wait_for_timeout(500)
                f0, u0, t1 = page.evaluate("window.__frames"), page.evaluate("window.__updates"), time.perf_counter()
                page.wait_for_timeout(playback_seconds * 1000)
                f1, u1, t2 = page.evaluate("window.__frames"), page.evaluate("window.__updates"), time.perf_counter()
                out["playback_fps"] = round((f1 - f0) / (t2 - t1), 1)
                out["playback_updates_per_s"] = round((u1 - u0) / (t2 - t1), 1) if counting else None
                out["load_average_1min"] = round(os.getloadavg()[0], 2)
                if shots is not None:
                    shots.mkdir(parents=True, exist_ok=True)
                    page.get_by_role("button", name="Pause", exact=True).first.click()
                    for tab, name in (("Plan", "workbench-plan.png"), ("Plots", "workbench-plots.png")):
                        page.get_by_role("tab", name=tab).click()
                        page.wait_for_timeout(1500)
                        page.screenshot(path=str(shots / name), timeout=120_000)
            finally:
                browser.close()
    finally:
        headless.stop_server(proc)
    log = (work / "serve.log").read_text(errors="replace")
    out["server_tracebacks"] = log.count("Traceback")
    return out


def screenshot(path: Path, budget: float = 6.0, test_lighting: bool = True, seeds: tuple[int, ...] = (0, 1, 2)) -> None:
    """Compare metrics on B->T in Chromium; save the page to `path` once all three metrics have a motion (a seed
    whose run misses one within the budget is cleared and the next seed tried)."""
    from playwright.sync_api import sync_playwright

    from . import headless

    port = headless.free_port()
    sessions = Path(tempfile.mkdtemp()) / "sessions"
    sessions.mkdir()
    proc = headless.start_server(port, sessions, test_lighting=test_lighting)
    try:
        with sync_playwright() as p:
            browser = headless.launch(p)
            page = headless.open_workbench(browser, f"http://127.0.0.1:{port}", timeout=300)
            headless.choose(page, "Start", "B")
            headless.choose(page, "Goal", "T")
            headless.set_number(page, "Budget (s)", budget)
            rows = page.locator("table tbody tr").filter(has_text="B→T")
            for seed in seeds:
                headless.set_number(page, "Seed", seed)
                page.wait_for_timeout(500)
                page.get_by_role("button", name="Compare metrics").click()
                cancel = page.get_by_role("button", name="Cancel")
                cancel.and_(page.locator(":not([disabled])")).wait_for(timeout=60_000)  # the batch started
                cancel.and_(page.locator("[disabled]")).wait_for(timeout=900_000)  # ... and ended
                page.wait_for_timeout(1000)
                if rows.count() == 3:
                    break
                page.get_by_role("tab", name="Show").click()
                page.get_by_role("button", name="Clear results").click()
                page.get_by_role("tab", name="Plan").click()
            headless.dismiss_toasts(page)
            page.wait_for_timeout(3000)
            path.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(path), timeout=120_000)
            browser.close()
    finally:
        headless.stop_server(proc)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m workbench.app.measure", description=__doc__.split("\n")[0])
    parser.add_argument("--budget", type=float, default=3.0, help="the plan's budget in seconds (default 3)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="also write the figures here")
    parser.add_argument("--full-lighting", action="store_true",
                        help="default lighting (shadows, environment map) instead of low graphics")
    parser.add_argument("--screenshot", default=None, help="only save a Compare-metrics screenshot here")
    parser.add_argument("--shots", default=None, metavar="DIR",
                        help="after measuring, save screenshots of the Plan and Plots tabs in DIR")
    args = parser.parse_args(argv)
    if args.screenshot:
        screenshot(Path(args.screenshot), test_lighting=not args.full_lighting)
        print(f"wrote {args.screenshot}")
        return 0
    results = measure(args.budget, args.seed, low_graphics=not args.full_lighting,
                      shots=None if args.shots is None else Path(args.shots))
    text = json.dumps(results, indent=2)
    print(text)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
