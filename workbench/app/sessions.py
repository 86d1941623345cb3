"""The app's sessions: export the shown motions as a session folder (session files, recording, HTML replay) and a
ZIP for the browser's download; list, load and accept uploaded sessions.

An export of session `<name>` writes, into `sessions/<name>/`: the session files (`workbench.session.save_session`:
`<name>.json`, `<name>.npz`, trajectory CSVs), `<name>.viser` and `<name>.html` (`replay.record`). `read_upload`
accepts that ZIP back (member names are checked; nothing is extracted outside a fresh folder).
"""

from __future__ import annotations

import io
import os
import re
import shutil
import tempfile
import time
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

from workbench.errors import SessionError, UploadError
from workbench.files import atomic_write
from workbench.motion import Motion
from workbench.session import check_name, load_session, motions_from_session, save_session, session_from_motions

from .motions import View
from .overlays import Drawing
from .replay import record

MAX_UPLOAD_BYTES = 300 * 1024 * 1024  # the ZIP as uploaded (checked while it streams in: server.limit_uploads)
MAX_UNPACKED_BYTES = 256 * 1024 * 1024  # all members together, unpacked
MAX_UNPACK_RATIO = 50  # ... and at most this times the upload's size (plus UNPACK_SLACK): no zip bombs
UNPACK_SLACK = 16 * 1024 * 1024
MAX_MEMBERS = 4 + 64  # json, npz, viser, html and one trajectory CSV per result (session.MAX_RESULTS)
_PART = r"[A-Za-z0-9_-]{1,64}"
_MEMBER = re.compile(rf"{_PART}\.(json|npz|viser|html)|{_PART}\.{_PART}\.trajectory\.csv")
_ZIP_METHODS = {zipfile.ZIP_STORED: "stored", zipfile.ZIP_DEFLATED: "deflate"}


@dataclass
class ExportResult:
    json_path: Path
    viser_path: Path
    html_path: Path
    zip_name: str
    zip_bytes: bytes
    seconds: float


def default_sessions_dir() -> Path:
    return Path.cwd() / "sessions"


def _atomic_write(path: Path, data: bytes) -> None:
    atomic_write(path, data, SessionError)


# ---------------------------------------------------------------------------------------------------- export


def export_session(ws, model, motions: list[Motion], drawings: dict[str, Drawing], views: dict[str, View],
                   sessions_dir: Path, name: str, test_lighting: bool = False) -> ExportResult:
    """Save `motions` as session `name` under `sessions_dir/name/`, with its recording and HTML replay of the
    visible ones."""
    t0 = time.perf_counter()
    session = session_from_motions(motions, ws.scene, name)
    folder = Path(sessions_dir) / check_name(name)
    json_path = save_session(session, folder)
    try:
        data, html = record(ws, model, motions, drawings, views, test_lighting=test_lighting)
        viser_path, html_path = folder / f"{name}.viser", folder / f"{name}.html"
        _atomic_write(viser_path, data)
        _atomic_write(html_path, html.encode("utf-8"))
    except OSError as exc:
        raise SessionError(f"{folder}: cannot write the recording ({exc.strerror or exc})") from exc
    return ExportResult(json_path, viser_path, html_path, f"{name}.zip", bundle(folder, name),
                        time.perf_counter() - t0)


def bundle(folder: Path, name: str) -> bytes:
    """The session folder's files of session `name` as a ZIP (flat member names)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=3) as zf:
        for path in sorted(folder.iterdir()):
            if path.is_file() and path.name.startswith(f"{name}.") and _MEMBER.fullmatch(path.name):
                zf.write(path, arcname=path.name)
    return buf.getvalue()


def list_sessions(sessions_dir: Path) -> list[str]:
    """Names of saved sessions: folders `sessions_dir/<name>/` holding `<name>.json`."""
    root = Path(sessions_dir)
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if p.is_dir() and (p / f"{p.name}.json").is_file())


def session_json(sessions_dir: Path, name: str) -> Path:
    return Path(sessions_dir) / check_name(name) / f"{name}.json"


def load_motions(json_path: Path, ws) -> tuple[object, list[Motion]]:
    """(Session, its motions) of a saved session; SessionError for anything wrong, including another scene."""
    session = load_session(json_path, scene=ws.scene)
    return session, motions_from_session(session, ws)


def read_upload(filename: str, content: bytes, sessions_dir: Path) -> Path:
    """Unpack an uploaded session ZIP into a fresh folder under `sessions_dir/uploads/`; the JSON's path.

    Members are the files of one session (flat, or all inside one folder: a zipped session folder), stored or
    deflated, not encrypted; at most MAX_MEMBERS of them, unpacking to at most MAX_UNPACKED_BYTES together and to
    at most MAX_UNPACK_RATIO times the upload's size (plus UNPACK_SLACK) -- all checked on the archive's directory
    before anything is extracted, and again on the bytes actually unpacked. Members are unpacked into a hidden
    partial folder that is renamed into place when complete and removed on any failure. UploadError otherwise."""
    name = str(filename)[:120]
    if len(content) > MAX_UPLOAD_BYTES:
        raise UploadError(f"{name}: {len(content)} bytes; refusing uploads over {MAX_UPLOAD_BYTES}")
    if not zipfile.is_zipfile(io.BytesIO(content)):
        raise UploadError(f"{name}: not a ZIP archive; upload the .zip the workbench's Export downloads")
    budget = min(MAX_UNPACKED_BYTES, MAX_UNPACK_RATIO * len(content) + UNPACK_SLACK)
    try:
        with zipfile.ZipFile(io.BytesIO(content)) as zf:
            infos = [i for i in zf.infolist() if not i.is_dir()]
            if len(zf.infolist()) > MAX_MEMBERS + 1:
                raise UploadError(f"{name}: {len(zf.infolist())} members; a session has at most {MAX_MEMBERS}")
            members = _upload_members(name, infos)
            declared = sum(i.file_size for i in infos)
            if declared > budget:
                raise UploadError(f"{name}: unpacks to {declared} bytes, more than {budget} (at most "
                                  f"{MAX_UNPACKED_BYTES}, and at most {MAX_UNPACK_RATIO} x the upload's size); "
                                  "refusing it")
            session = next(m for m in members if m.endswith(".json"))[:-5]
            uploads = Path(sessions_dir) / "uploads"
            uploads.mkdir(parents=True, exist_ok=True)
            partial = Path(tempfile.mkdtemp(dir=uploads, prefix=f".{session}.", suffix=".partial"))
            try:
                _unpack(zf, infos, members, partial, budget, name)
                folder = _fresh_folder(uploads, session)
                os.rename(partial, folder)
            except BaseException:
                shutil.rmtree(partial, ignore_errors=True)
                raise
    except UploadError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, ValueError, RuntimeError,
            NotImplementedError, zlib.error) as exc:
        raise UploadError(f"{name}: cannot unpack ({type(exc).__name__}: {exc})") from None
    return folder / f"{session}.json"


def _upload_members(name: str, infos: list[zipfile.ZipInfo]) -> list[str]:
    """The members' file names (one optional common folder stripped), all checked; UploadError otherwise."""
    raw = [i.filename for i in infos]
    folders = {n.split("/", 1)[0] for n in raw if "/" in n}
    prefix = f"{next(iter(folders))}/" if len(folders) == 1 and all(n.count("/") == 1 for n in raw) else ""
    if prefix and not re.fullmatch(_PART, prefix[:-1]):
        prefix = ""
    members = [n[len(prefix):] for n in raw]
    bad = [n for n in members if not _MEMBER.fullmatch(n)]
    if bad or len(set(members)) != len(members) or not members:
        raise UploadError(f"{name}: unexpected members {(bad or raw)[:5]}; expected the files of one session "
                          "(NAME.json, NAME.npz, NAME.LABEL.trajectory.csv, NAME.viser, NAME.html)")
    jsons = [n for n in members if n.endswith(".json")]
    if len(jsons) != 1:
        raise UploadError(f"{name}: expected exactly one session .json, found {len(jsons)}")
    session = jsons[0][:-5]
    if any(not n.startswith(f"{session}.") for n in members):
        raise UploadError(f"{name}: every member must belong to session {session!r}")
    for info in infos:
        if info.flag_bits & 0x1:
            raise UploadError(f"{name}: member {info.filename} is encrypted; upload an unencrypted ZIP")
        if info.compress_type not in _ZIP_METHODS:
            raise UploadError(f"{name}: member {info.filename} uses compression method {info.compress_type}; "
                              f"the workbench reads {' and '.join(_ZIP_METHODS.values())} only")
    return members


def _unpack(zf: zipfile.ZipFile, infos: list[zipfile.ZipInfo], members: list[str], folder: Path, budget: int,
            name: str) -> None:
    """Extract `infos` as `members` into `folder`, counting the bytes actually unpacked against each member's
    declared size and against `budget`."""
    total = 0
    for info, member in zip(infos, members, strict=True):
        with zf.open(info) as src, open(folder / member, "xb") as dst:
            written = 0
            while chunk := src.read(1 << 20):
                written += len(chunk)
                total += len(chunk)
                if written > info.file_size or total > budget:
                    raise UploadError(f"{name}: member {info.filename} unpacks to more than it declares, or the "
                                      f"archive to more than {budget} bytes; refusing it")
                dst.write(chunk)


def _fresh_folder(uploads: Path, session: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for k in range(1000):
        folder = uploads / (f"{session}-{stamp}" if k == 0 else f"{session}-{stamp}-{k}")
        if not folder.exists():
            return folder
    raise UploadError(f"too many uploads of {session!r} in one second; try again")
