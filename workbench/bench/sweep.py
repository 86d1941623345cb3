"""Resumable parallel sweeps: tasks -> one JSON line each, on a local process pool or a Ray cluster.

Every finished task appends one line `{"key": ..., ...}` to `results.jsonl` (flushed and fsynced), so a rerun skips
the keys already there and an interruption loses only the tasks in flight; a torn last line (a crash mid-write) is
ignored and redone. The executors run the same picklable function: `local` uses a spawn process pool (default: all
cores; the tasks go to fresh pools in groups of TASKS_PER_WORKER per worker, so that a worker's start, imports and
compiled-kernel loads are paid once for several tasks and what one leaves behind is bounded), `ray` uses the same
function as a Ray remote task, so a cluster address (`ray.init(address=...)`, or RAY_ADDRESS) is the only change.
A task that raises loses only its own record: the sweep finishes and keeps every other task's, then raises a
WorkbenchError naming the tasks that raised (a rerun retries them).

Every record carries `code`, the `code_version` of the process that measured it. A rerun whose tasks have records
of other code (or of a version that named none) refuses to start unless told what to do with them (`other_code`):
keep them, or measure them again (their lines stay in the file, superseded by the new ones: the last line of a key
wins). So a sweep resumed after an edit never passes the old code's figures off as the new code's.
"""

from __future__ import annotations

import functools
import hashlib
import json
import multiprocessing as mp
import os
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from workbench.errors import WorkbenchError
from workbench.jobs import BLAS_THREAD_VARIABLES, die_with_parent

# BLAS thread counts for workers: one thread each, and the same floating-point results on every executor
SINGLE_THREAD_BLAS = dict.fromkeys(BLAS_THREAD_VARIABLES, "1")
TASKS_PER_WORKER = 8  # tasks a local worker process runs before a fresh one replaces it (bounds what one leaves behind)


@functools.cache
def code_version() -> str:
    """A digest (16 hex digits) of the workbench package's Python sources as this process finds them on disk: two
    processes share it exactly when they run the same code (any edit, committed or not, changes it)."""
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*.py") if "__pycache__" not in p.parts):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def measured(fn: Callable[[Any], dict], task: Any) -> dict:
    """fn's record of `task` with the `code_version` of the process that ran it (a worker imports what is on disk
    when it starts, which may not be what its parent imported)."""
    return {**fn(task), "code": code_version()}


OTHER_CODE = ("refuse", "keep", "remeasure")  # what `run_sweep` does with the records of other code


def resume_counts(path: Path) -> tuple[int, int]:
    """(records of this code, records of other code or of none named) already in a JSON-lines results file."""
    done = read_done(path)
    same = sum(r.get("code") == code_version() for r in done.values())
    return same, len(done) - same


def read_done(path: Path) -> dict[str, dict]:
    """Records already in a JSON-lines file, by key (torn or corrupt lines are skipped)."""
    done: dict[str, dict] = {}
    if not path.exists():
        return done
    with path.open("r", encoding="utf-8") as fh:
        for line in fh:
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(record, dict) and isinstance(record.get("key"), str):
                done[record["key"]] = record
    return done


def append_record(path: Path, record: dict) -> None:
    """Append one record as a line, flushed and fsynced (the line is the unit of durability)."""
    line = json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n"
    with path.open("a", encoding="utf-8") as fh:
        if fh.tell() > 0:
            _ensure_newline(path)
        fh.write(line)
        fh.flush()
        os.fsync(fh.fileno())


def _ensure_newline(path: Path) -> None:
    with path.open("rb") as fh:
        fh.seek(-1, os.SEEK_END)
        last = fh.read(1)
    if last != b"\n":  # a torn line from a crash: end it so the next record starts on its own line
        with path.open("a", encoding="utf-8") as fh:
            fh.write("\n")


def run_sweep(fn: Callable[[Any], dict], tasks: Iterable[Any], key: Callable[[Any], str], results: Path,
              workers: int | None = None, executor: str = "local",
              progress: Callable[[int, int, dict], None] | None = None,
              other_code: str = "refuse") -> dict[str, dict]:
    """Run `fn` on every task whose key is not yet in `results`; returns all records by key. When some task's
    record there was measured by other code (`code_version`), `other_code` says what to do: "refuse" (a
    WorkbenchError before anything runs), "keep" it, or "remeasure" the task. WorkbenchError, after every other
    task has finished and been recorded, when some task raised."""
    if other_code not in OTHER_CODE:
        raise WorkbenchError(f"other_code must be one of {', '.join(OTHER_CODE)}, not {other_code!r}")
    tasks = list(tasks)
    results.parent.mkdir(parents=True, exist_ok=True)
    done = read_done(results)
    current = code_version()
    stale = {key(t) for t in tasks if key(t) in done and done[key(t)].get("code") != current}
    if stale and other_code == "refuse":
        raise WorkbenchError(
            f"{results} already holds {len(stale)} of this sweep's records measured by other code than this "
            f"installation's ({current}), or by a version that did not name its code; resuming would mix the two. "
            "Delete the file or choose another one to measure everything here, or say what to do with them: keep "
            "them (--other-code keep; other_code='keep') or measure them again (--other-code remeasure)")
    if other_code == "remeasure":
        for k in stale:  # measured again below (a task that then raises has no record in what is returned)
            del done[k]
    todo = [t for t in tasks if key(t) not in done]
    total = len(todo)
    finished = 0
    raised: dict[str, BaseException] = {}  # key -> the exception a task raised (its record is not written)

    def record(task: Any, rec: dict) -> None:
        nonlocal finished
        rec = {**rec, "key": key(task)}
        append_record(results, rec)
        done[rec["key"]] = rec
        finished += 1
        if progress:
            progress(finished, total, rec)

    if not todo:
        return done
    if executor == "local":
        workers = workers or os.cpu_count() or 1
        os.environ.update(SINGLE_THREAD_BLAS)  # inherited at spawn, so set before the workers import numpy

        def run_pool(group: list) -> None:
            """Run `group` on a fresh pool, recording each result; BrokenProcessPool when a worker dies."""
            with ProcessPoolExecutor(max_workers=min(workers, len(group)), mp_context=mp.get_context("spawn"),
                                     initializer=die_with_parent, initargs=(os.getpid(),)) as pool:
                futures = {pool.submit(measured, fn, t): t for t in group}
                for fut in as_completed(futures):
                    try:
                        rec = fut.result()
                    except BrokenProcessPool:
                        raise
                    except Exception as exc:  # the task's own error: the others go on and are kept
                        raised[key(futures[fut])] = exc
                        continue
                    raised.pop(key(futures[fut]), None)
                    record(futures[fut], rec)

        # Each pool runs at most TASKS_PER_WORKER tasks per worker, then the next group gets fresh workers (not the
        # executor's max_tasks_per_child: on Python 3.11-3.13 it deadlocks once a worker exits at its limit with
        # tasks still queued, CPython gh-115634). A worker that dies breaks its pool, and the tasks still pending
        # with it: what is left runs again, the third time one task per pool, so that a task that kills its worker
        # every time loses only its own record.
        size = workers * TASKS_PER_WORKER
        for attempt in range(3):
            left = [t for t in todo if key(t) not in done]
            if not left:
                break
            broken = False
            groups = [left[i:i + size] for i in range(0, len(left), size)] if attempt < 2 else [[t] for t in left]
            for group in groups:
                try:
                    run_pool(group)
                except BrokenProcessPool:
                    broken = True
                    if attempt == 2:
                        raised[key(group[0])] = RuntimeError("its worker process died (three times)")
            if not broken:  # a task that raised is not retried: only a broken pool is
                break
    elif executor == "ray":
        try:
            import ray
        except ImportError as exc:
            raise WorkbenchError('the Ray executor needs Ray: pip install "workbench[ray]"') from exc
        if not ray.is_initialized():
            ray.init(num_cpus=workers, ignore_reinit_error=True, include_dashboard=False, log_to_driver=False)
        remote = ray.remote(num_cpus=1, max_retries=0, runtime_env={"env_vars": SINGLE_THREAD_BLAS})(measured)
        refs = {remote.remote(fn, t): t for t in todo}
        remaining = list(refs)
        while remaining:
            ready, remaining = ray.wait(remaining, num_returns=1)
            for ref in ready:
                try:
                    rec = ray.get(ref)
                except Exception as exc:  # the task's error (or its worker's death): the others go on
                    raised[key(refs[ref])] = exc
                    continue
                record(refs[ref], rec)
    else:
        raise WorkbenchError(f"unknown executor {executor!r}: choose local or ray")
    if raised:
        named = "; ".join(f"{k}: {type(e).__name__}: {e}" for k, e in list(raised.items())[:5])
        raise WorkbenchError(f"{len(raised)} of {total} tasks raised, so their records are missing from {results} "
                             f"(the other tasks' are there; a rerun retries only these): {named}")
    return done
