"""`workbench serve` as a user runs it: the real command in a subprocess, on a free port.

(`plan`, `smooth`, `validate`, `scene resolve`, `bench smoothing` and `bench scaling` are tested in test_cli.py;
the validator's rejections of a collision, a jerk beyond the limit and an end not at rest in test_hardware.py.)
Every wait is a safety net, not a performance bound."""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import subprocess
import sys
import urllib.request

import viser
import websockets

SAFETY_SECONDS = 300


def _start_serve(tmp_path, *args: str) -> tuple[subprocess.Popen, int, list[str]]:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "workbench.cli", "serve", "--port", "0", *args], cwd=tmp_path,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    for line in proc.stdout:
        lines.append(line)
        if m := re.search(r"workbench ready in [0-9.]+ s: http://127\.0\.0\.1:(\d+)", line):
            return proc, int(m.group(1)), lines
    proc.wait(SAFETY_SECONDS)
    raise AssertionError(f"serve exited ({proc.returncode}) before it was ready:\n{''.join(lines)}")


async def _open_websocket(port: int) -> bool:
    async with websockets.connect(f"ws://127.0.0.1:{port}", origin=f"http://127.0.0.1:{port}",
                                  subprotocols=[f"viser-v{viser.__version__}"], open_timeout=SAFETY_SECONDS,
                                  max_size=None) as conn:
        return len(await asyncio.wait_for(conn.recv(), timeout=SAFETY_SECONDS)) > 0


def test_serve_serves_the_workbench_on_loopback_and_stops_on_sigterm(tmp_path):
    proc, port, lines = _start_serve(tmp_path, "--low-graphics")
    try:
        assert "warning" not in "".join(lines)  # loopback by default: no exposure warning
        page = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=SAFETY_SECONDS).read()
        assert b"<html" in page[:4000].lower()
        assert asyncio.run(_open_websocket(port))  # the page's own origin gets the workbench's messages
        assert proc.poll() is None  # still serving
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(SAFETY_SECONDS) == 0  # a clean stop: workers and the server closed, exit status 0
        rest = proc.stdout.read()
        assert "Traceback" not in rest, rest
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_serve_with_a_bad_scene_is_a_clean_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("schema_version = 1\nname = 3\n")
    done = subprocess.run([sys.executable, "-m", "workbench.cli", "--scene", str(bad), "serve", "--port", "0"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=SAFETY_SECONDS,
                          env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith("error: ") and str(bad) in done.stderr and "Traceback" not in done.stderr


def test_bench_first_solutions_reports_both_modes(tmp_path):
    out = tmp_path / "first.json"
    done = subprocess.run([sys.executable, "-m", "workbench.cli", "bench", "first-solutions", "--seeds", "1", "--json",
                           str(out)], capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr
    result = json.loads(out.read_text())
    for rep in ("explicit", "implicit"):
        for mode in ("compiled", "python"):
            r = result[rep][mode]
            assert r["cases"] == 6 and r["solved"] == 6 and r["median_iterations"] > 0
            assert f"| {rep} | {mode} | 6/6 |" in done.stdout
            # per problem: one seed each, so each problem's 95th percentile is its median (pooled they differ)
            assert list(r["per_problem"]) == result["problems"]
            assert r["max_p95_ratio_cpu"] == 1.0 and r["max_p95_ratio_iterations"] == 1.0
