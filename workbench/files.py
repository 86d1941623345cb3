"""Reading and writing files safely: one capped reader and one atomic writer for every file of the workbench.

Reading (`read_bytes_capped`, `read_text_capped`): a path is opened without blocking (a FIFO cannot hang the
reader), and refused unless what it names, symlinks followed, is a regular file (not a FIFO, a device such as
/dev/zero, a socket or a folder); its size is checked against the limit before anything is read, and the read
itself stops one byte past the limit, so a file that grows meanwhile is refused too. Problems raise the caller's
WorkbenchError subclass (default `FileError`) with the path, what the file was for, and what was wrong.

Writing (`commit_files`, `atomic_write`): every new content goes to a temporary file in the target's folder
(fsync'd) before the first rename; then each target is replaced (`os.replace`) or deleted in order, its previous
content kept under a hidden backup name (a hard link, or a copy) until the whole set is in place; if any step
fails, the steps done are undone from the backups, so the previous files stay intact. The folder is fsync'd at
the end. A single file is a plan of one step.
"""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path

from workbench.errors import FileError, WorkbenchError

_READ_FLAGS = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def read_bytes_capped(path: str | os.PathLike[str], limit: int, what: str = "input",
                      error: type[WorkbenchError] = FileError) -> bytes:
    """The bytes of the regular file `path` (symlinks followed), at most `limit` bytes; else raise `error`."""
    path = Path(path)
    try:
        fd = os.open(path, _READ_FLAGS)
    except FileNotFoundError:
        raise error(f"{path}: {what} file not found") from None
    except OSError as exc:
        raise error(f"{path}: cannot open {what} file ({exc.strerror or exc})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise error(f"{path}: not a file: it is {_kind(info.st_mode)}; give the path of a regular {what} file")
        if info.st_size > limit:
            raise error(f"{path}: {what} file is {info.st_size} bytes; refusing anything over {limit}")
        chunks, size = [], 0
        while size <= limit:
            chunk = os.read(fd, min(1 << 20, limit + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    except OSError as exc:
        raise error(f"{path}: cannot read {what} file ({exc.strerror or exc})") from None
    finally:
        os.close(fd)
    if size > limit:
        raise error(f"{path}: {what} file grew over {limit} bytes while being read; refusing it")
    return b"".join(chunks)


def read_text_capped(path: str | os.PathLike[str], limit: int, what: str = "input",
                     error: type[WorkbenchError] = FileError, encoding: str = "utf-8") -> str:
    """`read_bytes_capped` decoded as `encoding` (default UTF-8); undecodable bytes raise `error`."""
    raw = read_bytes_capped(path, limit, what, error)
    try:
        return raw.decode(encoding)
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not {encoding.upper()} text ({exc.reason} at byte {exc.start})") from None


# ------------------------------------------------------------------------------------------------------ writing


def _write_temp(target: Path, data: bytes, suffix: str) -> Path:
    """Write `data` to a new hidden file next to `target`, fsync'd; return its path."""
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=suffix)
    try:
        with os.fdopen(fd, "wb") as fh:
            os.fchmod(fh.fileno(), 0o644)
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return Path(tmp)


def _backup(target: Path) -> Path:
    """Keep the current content of `target` under a hidden name: a hard link, or a copy where links fail."""
    link = target.with_name(f".{target.name}.{os.urandom(6).hex()}.bak")
    try:
        os.link(target, link, follow_symlinks=False)
    except OSError:
        return _write_temp(target, target.read_bytes(), ".bak")
    return link


def _undo(backups: list[tuple[Path, Path | None]]) -> list[str]:
    """Restore targets from their backups, last first; return the backups that could not be restored."""
    kept = []
    for target, backup in reversed(backups):
        try:
            if backup is None:
                target.unlink(missing_ok=True)
            else:
                os.replace(backup, target)
                backup.unlink(missing_ok=True)  # a rename between two links of one file leaves both
        except OSError:
            if backup is not None:
                kept.append(str(backup))
    return kept


def fsync_folder(folder: Path) -> None:
    """fsync a folder (so that renames in it are durable); silently skipped where folders cannot be opened."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def commit_files(plan: list[tuple[Path, bytes | None]], where: str,
                 error: type[WorkbenchError] = FileError) -> None:
    """Apply `plan` (target, new bytes or None to delete) in order, all or nothing; see the module docstring.

    An OSError becomes `error` naming `where`, the file and the cause (and any backup that could not be put back).
    """
    temps: dict[Path, Path] = {}
    backups: list[tuple[Path, Path | None]] = []
    try:
        for target, data in plan:
            if data is not None:
                temps[target] = _write_temp(target, data, ".tmp")
        for target, data in plan:
            backups.append((target, _backup(target) if os.path.lexists(target) else None))
            if data is None:
                os.unlink(target)
            else:
                os.replace(temps[target], target)
                del temps[target]
    except BaseException as exc:
        kept = _undo(backups)
        for tmp in temps.values():
            tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            note = f"; old contents kept in {', '.join(kept)}" if kept else "; the previous files are intact"
            raise error(f"{where}: cannot write {exc.filename or 'the files'}: {exc.strerror or exc}{note}") from exc
        raise
    for _, backup in backups:
        if backup is not None:
            backup.unlink(missing_ok=True)
    if plan:
        fsync_folder(plan[-1][0].parent)


def atomic_write(path: str | os.PathLike[str], data: bytes | str, error: type[WorkbenchError] = FileError) -> None:
    """Write one file atomically (str is written as UTF-8): `commit_files` with a plan of one step."""
    path = Path(path)
    commit_files([(path, data.encode("utf-8") if isinstance(data, str) else data)], str(path), error)
