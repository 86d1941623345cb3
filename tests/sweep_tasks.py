"""Tiny picklable tasks for the sweep tests (spawned workers import this module by name)."""

import os
import time
from pathlib import Path

GATE_FIRST = 6  # tasks from this one on wait for the gate file $SWEEP_GATE (when set) before they finish


def slow_square(x: int) -> dict:
    time.sleep(0.3)
    gate = os.environ.get("SWEEP_GATE")
    while gate and x >= GATE_FIRST and not Path(gate).exists():
        time.sleep(0.05)
    return {"x": x, "y": x * x}


def key(x: int) -> str:
    return f"task-{x}"


def square_but_three(x: int) -> dict:
    """slow_square's record, except that task 3 raises."""
    if x == 3:
        raise ValueError("task 3 fails")
    return {"x": x, "y": x * x}


def square_but_three_dies(x: int) -> dict:
    """slow_square's record, except that task 3 kills its worker process."""
    if x == 3:
        os._exit(3)
    return {"x": x, "y": x * x}


def pid_square(x: int) -> dict:
    """The square, and the process that computed it."""
    return {"x": x, "y": x * x, "pid": os.getpid()}
