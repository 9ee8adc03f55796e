"""Crash-safe capture sessions: `session.json`, an fsync'd `journal.jsonl`, and `raw/`.

Layout of a session folder:

- `session.json`: written (atomically) before the first shot: format, plan, the
  dome's HELLO, software version, status (`running`, `complete`, `interrupted`);
- `journal.jsonl`: one JSON line per verified shot (view, light, bracket,
  exposure_us, camera, file, sha256, time), appended and fsync'd after the shot's
  file is safely in `raw/`; a shot is done exactly when its line is there and its
  file still has that checksum;
- `raw/`: the files, named `v{view:03d}_l{light:03d}_b{bracket}.{ext}`;
- `incoming/`: files taken from the hot folders, waiting for verification (a
  capture that stops leaves them there; resuming moves them to `rejected/`);
- `rejected/`: files that arrived but failed verification, and files found in a
  camera's hot folder that belonged to no shot (kept, never deleted);
- `late/`: files that arrived after their shot had been given up for lateness
  (kept, never deleted, never journalled; the shot is taken again);
- `session.lock`: held (flock) by the one process capturing into the session.

Opening a session for resuming re-verifies every journalled file; lines whose
file is missing or corrupt are dropped (the journal is rewritten atomically),
so those shots are taken again and every shot appears once.
"""

import contextlib
import errno
import fcntl
import hashlib
import json
import logging
import os
import shutil
import time
import uuid
from pathlib import Path

from acquisition.plan import CapturePlan
from btfcore import __version__
from btfcore.errors import FormatError, InputError, StorageError
from btfcore.storage import fsync_dir, temporary_sibling, write_atomic

log = logging.getLogger(__name__)

__all__ = ["CaptureSession", "SESSION_FORMAT", "SESSION_VERSION", "STATUSES", "sha256_file", "shot_file_name"]

SESSION_FORMAT = "btfdome.session"
SESSION_VERSION = 1
STATUSES = ("running", "complete", "interrupted")
_JOURNAL_KEYS = ("view", "light", "bracket", "exposure_us", "camera", "file", "sha256", "time")


def sha256_file(path):
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def shot_file_name(shot, suffix):
    return f"v{shot.view:03d}_l{shot.light:03d}_b{shot.bracket}{suffix.lower()}"


@contextlib.contextmanager
def _storage(what, created=True):
    """Turn operating-system write failures into a one-line `StorageError`; `created`: the session exists
    (so it can be resumed), else nothing was made yet."""
    try:
        yield
    except OSError as e:
        reason = {
            errno.ENOSPC: "the disk is full",
            errno.EFBIG: "the file size limit was reached",
            errno.EDQUOT: "the disk quota is exceeded",
            errno.EACCES: "permission denied",
            errno.EROFS: "the file system is read-only",
        }.get(e.errno, e.strerror or str(e))
        full = e.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT)
        if created:
            fix = "free space" if full else "make the session folder writable"
            advice = f"{fix} and run again with --resume (the session is intact)"
        else:
            advice = "free space and run again" if full else "choose a --session folder on a disk you can write"
        raise StorageError(f"{what} failed: {reason}; {advice}") from None


def _write_json_atomic(path, data):
    write_atomic(path, json.dumps(data, indent=1) + "\n")


class CaptureSession:
    """An open session folder. Create with `create`, continue with `resume`; use as a context
    manager (or call `close`) so the lock is released and the status is written."""

    def __init__(self, folder, meta, entries):
        self.folder = Path(folder)
        self.meta = meta
        self.plan = CapturePlan.from_dict(meta["plan"])
        self.entries = entries  # shot key -> journal entry
        self._lock = None

    # -- opening --------------------------------------------------------------------------------------
    @classmethod
    def create(cls, folder, plan, dome_info):
        """A new session in `folder` (which must not exist or be empty); writes `session.json` first."""
        folder = Path(folder)
        if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
            raise InputError(
                f"{folder} already exists and is not empty; pass --resume to continue that "
                "session or choose a new --session folder"
            )
        if not folder.parent.is_dir():
            raise InputError(f"cannot create session {folder}: folder {folder.parent} does not exist")
        now = _now()
        meta = {
            "format": SESSION_FORMAT,
            "format_version": SESSION_VERSION,
            "software": f"btfdome {__version__}",
            "plan_id": plan.plan_id,
            "plan": plan.as_dict(),
            "dome": dome_info,
            "status": "running",
            "created": now,
            "updated": now,
        }
        with _storage(f"creating session {folder}", created=False):
            folder.mkdir(exist_ok=True)
            (folder / "raw").mkdir()
            _write_json_atomic(folder / "session.json", meta)
            (folder / "journal.jsonl").touch()
            fsync_dir(folder)
        session = cls(folder, meta, {})
        session._acquire_lock()
        return session

    @classmethod
    def resume(cls, folder, plan=None, *, lock=True):
        """Open an existing session, verify its journal, and (if `plan` is given) check it is the same plan."""
        folder = Path(folder)
        meta = cls._read_meta(folder)
        session = cls(folder, meta, {})
        if plan is not None and plan.plan_id != meta.get("plan_id"):
            raise InputError(
                f"{folder} holds another plan ({session.plan.describe()}); it cannot be resumed as: {plan.describe()}"
            )
        if lock:
            session._acquire_lock()
        try:
            session.entries = session._verified_entries(rewrite=lock)
            if lock:
                for leftover in sorted((folder / "incoming").glob("*")):
                    session.reject(leftover, "taken from a hot folder but not verified when the capture stopped")
        except BaseException:
            session.close()
            raise
        return session

    @staticmethod
    def _read_meta(folder):
        path = folder / "session.json"
        if not path.is_file():
            raise InputError(f"{folder} is not a capture session (no session.json); check --session")
        try:
            meta = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise FormatError(f"{path} is not valid JSON ({e})") from None
        if not isinstance(meta, dict) or meta.get("format") != SESSION_FORMAT:
            raise FormatError(f"{path} is not a btfdome capture session")
        if meta.get("format_version", 0) > SESSION_VERSION:
            raise FormatError(
                f"{path} has format version {meta['format_version']}; this btfdome reads up to "
                f"{SESSION_VERSION}: upgrade btfdome"
            )
        return meta

    def _acquire_lock(self):
        with _storage(f"locking session {self.folder}"):
            self._lock = open(self.folder / "session.lock", "a")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            self._lock = None
            raise InputError(f"another capture is running in {self.folder}; wait for it or stop it first") from None

    # -- the journal ----------------------------------------------------------------------------------
    def _resolve(self, name, line_no):
        root = self.folder.resolve()
        if not isinstance(name, str) or os.path.isabs(name):
            raise FormatError(f"journal line {line_no} names file {name!r} outside the session {self.folder}")
        path = (self.folder / name).resolve()
        if root not in path.parents:
            raise FormatError(f"journal line {line_no} names file {name!r} outside the session {self.folder}")
        return path

    def _verified_entries(self, rewrite):
        journal = self.folder / "journal.jsonl"
        if not journal.is_file():
            raise FormatError(f"{self.folder} has no journal.jsonl; it is not a complete session folder")
        text = journal.read_bytes().decode("utf-8", errors="replace")
        lines = text.split("\n")
        torn = lines.pop()  # text after the last newline: a line cut short by a crash, or ""
        wanted = {s.key for s in self.plan.shots()}
        entries, dropped = {}, bool(torn)
        for no, line in enumerate(lines, 1):
            try:
                entry = json.loads(line)
                key = (entry["view"], entry["light"], entry["bracket"])
                missing = [k for k in _JOURNAL_KEYS if k not in entry]
            except (json.JSONDecodeError, KeyError, TypeError):
                raise FormatError(
                    f"journal line {no} of {journal} is not a shot record; the journal was edited or damaged"
                ) from None
            if missing or key not in wanted:
                raise FormatError(
                    f"journal line {no} of {journal} does not match the plan "
                    f"(missing {missing} or shot {key} not planned)"
                )
            path = self._resolve(entry["file"], no)
            if key in entries or not path.is_file() or sha256_file(path) != entry["sha256"]:
                log.info("journal line %d: %s is missing, repeated or corrupt; it is shot again", no, entry["file"])
                dropped = True
                continue
            entries[key] = entry
        if dropped and rewrite:
            with _storage(f"rewriting {journal}"):
                write_atomic(journal, "".join(json.dumps(e) + "\n" for e in entries.values()))
        return entries

    def remaining(self):
        """The plan's shots without a verified journal entry, in capture order."""
        return [s for s in self.plan.shots() if s.key not in self.entries]

    def record(self, shot, camera, source):
        """Move a verified file into `raw/` and journal it (fsync'd); returns the journal entry."""
        source = Path(source)
        name = shot_file_name(shot, source.suffix)
        target = self.folder / "raw" / name
        with _storage(f"storing {name}"):
            digest = sha256_file(source)
            _move(source, target)
            fsync_dir(target.parent)
            entry = {
                "view": shot.view,
                "light": shot.light,
                "bracket": shot.bracket,
                "exposure_us": shot.exposure_us,
                "camera": camera,
                "file": f"raw/{name}",
                "sha256": digest,
                "time": _now(),
            }
            with open(self.folder / "journal.jsonl", "a") as f:
                f.write(json.dumps(entry) + "\n")
                f.flush()
                os.fsync(f.fileno())
        self.entries[shot.key] = entry
        return entry

    def stage(self, source, camera):
        """Move a file from a hot folder into `incoming/` (a rename) to await verification; returns its path."""
        folder = self.folder / "incoming"
        source = Path(source)
        with _storage(f"taking {source.name}"):
            folder.mkdir(exist_ok=True)
            target = folder / f"{camera}-{uuid.uuid4().hex[:8]}-{source.name}"
            _move(source, target)
        return target

    def reject(self, source, reason):
        """Keep a file that failed verification or belongs to no shot under `rejected/`."""
        self._set_aside("rejected", source, reason)

    def keep_late(self, source, reason):
        """Keep a file that came after its shot was given up under `late/`."""
        self._set_aside("late", source, reason)

    def _set_aside(self, name, source, reason):
        """Move `source` into the session's folder `name`, its reason appended to `name/reasons.txt`."""
        folder = self.folder / name
        with _storage(f"keeping {name} file {Path(source).name}"):
            folder.mkdir(exist_ok=True)
            target = folder / f"{time.strftime('%Y%m%dT%H%M%S')}-{uuid.uuid4().hex[:6]}-{Path(source).name}"
            _move(Path(source), target)
            with open(folder / "reasons.txt", "a") as f:
                f.write(f"{target.name}: {reason}\n")

    def set_status(self, status):
        if status not in STATUSES:
            raise ValueError(f"status {status!r}")
        self.meta = {**self.meta, "status": status, "updated": _now()}
        with _storage("updating session.json"):
            _write_json_atomic(self.folder / "session.json", self.meta)

    def close(self, status=None):
        try:
            if status is not None:
                self.set_status(status)
        finally:
            if self._lock is not None:
                self._lock.close()
                self._lock = None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        done = not self.remaining()
        self.close("complete" if exc_type is None and done else "interrupted")


def _move(source, target):
    """Rename when on the same file system, else copy with fsync and remove the source."""
    try:
        os.replace(source, target)
        return
    except OSError as e:
        if e.errno != errno.EXDEV:
            raise
    tmp = temporary_sibling(target)
    with open(source, "rb") as src, open(tmp, "wb") as dst:
        shutil.copyfileobj(src, dst, 1 << 20)
        dst.flush()
        os.fsync(dst.fileno())
    os.replace(tmp, target)
    os.unlink(source)


def _now():
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")
