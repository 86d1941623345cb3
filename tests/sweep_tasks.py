"""Tiny picklable tasks for the sweep tests (spawned workers import this module by name)."""

import time


def slow_square(x: int) -> dict:
    time.sleep(0.3)
    return {"x": x, "y": x * x}


def key(x: int) -> str:
    return f"task-{x}"
