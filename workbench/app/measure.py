"""Measure the workbench's responsiveness: `python -m workbench.app.measure [--json FILE]`.

An in-process app on a loopback server and a fake browser (a websocket client speaking viser's wire format,
version-fragile by nature) measure, from the client's side:

- GUI round trip: time slider change -> playback status text, idle and while a 10 s plan runs in its worker;
- Plan click -> first book path drawn (the raw planner path, previewed before post-processing; explicit Euclidean,
  M->T) for two budgets, with the warm worker ready (8 s after the previous plan), and the final motion's time;
- playback frames per second sent by the server (target 30) and the most `render()` calls per second.

Optionally (`--screenshot FILE`) a Chromium screenshot of 'Compare metrics' on B->T (docs/screenshot.png).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import queue
import statistics
import tempfile
import threading
import time
from pathlib import Path


class FakeBrowser:
    """A websocket client that counts as a connected browser and records every message it receives."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.inbox: queue.Queue = queue.Queue()
        self._outbox: asyncio.Queue | None = None
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._stop = False
        threading.Thread(target=self._run, daemon=True).start()
        if not self._ready.wait(30):
            raise RuntimeError("fake browser did not connect")

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        self._loop.run_until_complete(self._main())

    async def _main(self) -> None:
        import msgspec
        import viser
        import websockets
        import zstandard

        dec = zstandard.ZstdDecompressor()
        self._outbox = asyncio.Queue()
        async with websockets.connect(f"ws://127.0.0.1:{self.port}", subprotocols=[f"viser-v{viser.__version__}"],
                                      max_size=None) as ws:
            await ws.send(msgspec.msgpack.encode({
                "type": "ViewerCameraMessage", "wxyz": (1.0, 0.0, 0.0, 0.0), "position": (2.0, -2.0, 1.5),
                "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 800, "image_width": 1280,
                "look_at": (0.4, 0.0, 0.5), "up_direction": (0.0, 0.0, 1.0)}))
            self._ready.set()

            async def sender():
                while True:
                    msg = await self._outbox.get()
                    await ws.send(msgspec.msgpack.encode(msg))

            task = asyncio.create_task(sender())
            try:
                while not self._stop:
                    try:
                        raw = await asyncio.wait_for(ws.recv(), timeout=0.5)
                    except TimeoutError:
                        continue
                    except websockets.ConnectionClosed:
                        break
                    now = time.perf_counter()
                    n = int.from_bytes(raw[8:16], "little")
                    inner = msgspec.msgpack.decode(dec.decompress(raw[16:16 + n]))
                    for m in inner["messages"]:
                        self.inbox.put((now, m))
            finally:
                task.cancel()

    def send(self, message: dict) -> float:
        t = time.perf_counter()
        self._loop.call_soon_threadsafe(self._outbox.put_nowait, message)
        return t

    def set_value(self, handle, value) -> float:
        return self.send({"type": "GuiUpdateMessage", "uuid": handle._impl.uuid, "updates": {"value": value}})

    def wait_for(self, predicate, timeout: float = 30.0) -> float | None:
        """Arrival time of the first received message satisfying predicate(msg), or None."""
        end = time.perf_counter() + timeout
        while time.perf_counter() < end:
            try:
                t, m = self.inbox.get(timeout=0.05)
            except queue.Empty:
                continue
            if predicate(m):
                return t
        return None

    def drain(self) -> list:
        out = []
        while True:
            try:
                out.append(self.inbox.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        self._stop = True


def _status_update(uuid: str, needle: str):
    def pred(m) -> bool:
        return (m.get("type") == "GuiUpdateMessage" and m.get("uuid") == uuid
                and needle in str(m.get("updates", {}).get("_markdown", "")))
    return pred


_TRIP = [0]


def _round_trips(app, fb: FakeBrowser, n: int, gap: float = 0.2) -> list[float]:
    out = []
    duration = app.playback.timeline.duration
    for _ in range(n):
        _TRIP[0] += 1
        k = _TRIP[0]
        value = round((0.05 + 0.9 * ((k * 0.37) % 1.0)) * duration, 2)
        fb.drain()
        t0 = fb.set_value(app.panel.time, value)
        t1 = fb.wait_for(_status_update(app.panel.play_status._impl.uuid, f"t = {value:.2f}"), timeout=10)
        if t1 is not None:
            out.append(1000.0 * (t1 - t0))
        time.sleep(gap)
    return out


def _summary(xs: list[float]) -> dict:
    xs = sorted(xs)
    return {"n": len(xs), "median": round(statistics.median(xs), 1), "p95": round(xs[int(0.95 * (len(xs) - 1))], 1),
            "max": round(xs[-1], 1)} if xs else {"n": 0}


def _click_to_path(app, fb: FakeBrowser, budget: float) -> float | None:
    p = app.panel
    p.start.value, p.goal.value, p.representation.value, p.metric.value = "M", "T", "explicit", "euclidean"
    p.budget.value = budget
    time.sleep(8.0)  # a user's think time: the warm worker has finished starting up
    fb.drain()
    t0 = fb.set_value(p.plan_button, True)
    t1 = fb.wait_for(lambda m: str(m.get("name", "")).startswith("/overlays/paths/"), timeout=budget + 120)
    app.wait_idle(60)
    return None if t1 is None else t1 - t0


def measure(plan_seconds: float = 10.0) -> dict:
    import viser

    from workbench.context import Workspace

    from .server import build_app

    ws = Workspace.load()
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    app = build_app(server, ws, sessions_dir=Path(tempfile.mkdtemp()) / "sessions")
    fb = FakeBrowser(server.get_port())
    time.sleep(1.0)
    results: dict = {}
    try:
        for b in (1.5, 5.0):
            total = _click_to_path(app, fb, b)
            t = app.motions[-1].timings
            # the first path drawn is the raw planner path, sent before post-processing: only planning precedes it
            results[f"click_to_first_path_budget_{b:g}s"] = {
                "total_s": round(total or -1.0, 2), "plan": round(t.get("plan", 0.0), 2),
                "setup_ipc_draw_s": round((total or 0.0) - t.get("plan", 0.0), 2),
                "then_postprocess_s": round(t.get("postprocess", 0.0), 2),
                "then_retime_s": round(t.get("retime", 0.0), 2),
                "click_to_final_path_s": round(app.measurements.get("click_to_first_final_path_s", -1.0), 2)}
        results["round_trip_idle_ms"] = _summary(_round_trips(app, fb, 20))
        p = app.panel
        p.start.value, p.goal.value, p.metric.value, p.budget.value = "B", "T", "kinetic", plan_seconds
        fb.set_value(p.plan_button, True)
        end = time.monotonic() + 30
        while app.runner.jobs_started < 3 and time.monotonic() < end:
            time.sleep(0.05)
        started = time.monotonic()
        trips, stages = [], set()
        while time.monotonic() - started < plan_seconds + 1.0 and app.runner.busy:
            job = app.runner.job
            stage = job.progress.stage if job is not None else "none"
            if stage == "planning":
                stages.add(stage)
                trips += _round_trips(app, fb, 1)
            else:
                time.sleep(0.05)
        results["round_trip_while_planning_ms"] = _summary(trips)
        app.wait_idle(120)
        m = app.motions[-1]
        results["last_plan_timings_s"] = {k: round(v, 2) for k, v in m.timings.items()}
        # playback
        app.select_playback(app.motions[-1].label)
        pb = app.playback
        pb.loop = True
        fb.drain()
        f0, t0 = pb.frames, time.perf_counter()
        pb.play()
        time.sleep(5.0)
        pb.pause()
        sent = (pb.frames - f0) / (time.perf_counter() - t0)
        got = [t for t, m in fb.drain() if m.get("type") == "SetPositionMessage" and m.get("name") == "/book"]
        client_fps = (len(got) - 1) / (got[-1] - got[0]) if len(got) > 1 else 0.0
        tl = pb.timeline
        k, t0 = 300, time.perf_counter()
        for i in range(k):
            pb.render(tl.duration * i / k)
        results["playback"] = {"target_fps": pb.fps, "server_fps": round(sent, 1), "client_fps": round(client_fps, 1),
                               "max_render_fps": round(k / (time.perf_counter() - t0), 1)}
    finally:
        fb.close()
        app.close()
        server.stop()
    return results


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


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m workbench.app.measure", description=__doc__.split("\n")[0])
    parser.add_argument("--plan-seconds", type=float, default=10.0)
    parser.add_argument("--json", default=None)
    parser.add_argument("--screenshot", default=None, help="also save a Compare-metrics screenshot here")
    parser.add_argument("--full-lighting", action="store_true", help="screenshot with shadows and environment map")
    args = parser.parse_args()
    if args.screenshot:
        screenshot(Path(args.screenshot), test_lighting=not args.full_lighting)
        print(f"wrote {args.screenshot}")
        return
    results = measure(args.plan_seconds)
    text = json.dumps(results, indent=2)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")


if __name__ == "__main__":
    main()
