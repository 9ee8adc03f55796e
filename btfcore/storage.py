"""Crash-safe output: a file or folder appears under its name only when complete.

Everything is written to a hidden sibling first, flushed to the disk (fsync) and moved into place with
`os.replace`, so an interrupted write (crash, Ctrl-C, full disk, power cut) never leaves something under
the final name that reads as valid. `atomic_output` serves files and folders (stores) written by a
library, `write_atomic` small files written at once (JSON records).
"""

import contextlib
import ctypes
import ctypes.util
import os
import re
import shutil
import socket
import uuid
from pathlib import Path

import psutil

from btfcore.errors import InputError

__all__ = [
    "atomic_output",
    "write_atomic",
    "fsync_path",
    "fsync_dir",
    "check_output_path",
    "check_output_is_not_an_input",
    "check_output_is_not_inside_a_store",
    "temporary_sibling",
    "final_path",
    "OUTPUT_MARKERS",
]

#: This machine in temporary names (so that a shared file system's other hosts' writes are never touched).
_HOST = re.sub(r"[^A-Za-z0-9]", "_", socket.gethostname()) or "host"
_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.partial-(?P<host>[A-Za-z0-9_]+)-(?P<pid>\d+)-[0-9a-f]{8}$")


def temporary_sibling(path):
    """A hidden sibling `.NAME.partial-HOST-PID-XXXXXXXX` of `path` to write before renaming into place."""
    path = Path(path)
    return path.with_name(f".{path.name}.partial-{_HOST}-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def final_path(path):
    """`path` with each temporary sibling in it (`temporary_sibling`) named as the output it becomes: the
    path a user gave, for messages (ro/.x.zarr.partial-HOST-PID-XXXXXXXX/radiance -> ro/x.zarr/radiance)."""
    path = Path(path)
    parts = [m["name"] if (m := _TEMPORARY.match(part)) else part for part in path.parts]
    return Path(*parts) if parts else path


def _libc_syncfs():
    """Linux's syncfs(fd) (flush the whole file system holding fd: data and metadata), or None elsewhere."""
    name = ctypes.util.find_library("c")
    syncfs = getattr(ctypes.CDLL(name, use_errno=True), "syncfs", None) if name else None
    if syncfs is not None:
        syncfs.argtypes, syncfs.restype = [ctypes.c_int], ctypes.c_int
    return syncfs


#: A folder (a zarr store of thousands of chunk files) is flushed with one syncfs where there is one: one
#: journal commit instead of one per file (a 256x256-texel truth's 2623 fsyncs took 7.2 s of its 28 s; 1000
#: files 2.1 to 2.6 s per file against 0.1 to 0.5 s by syncfs, measured on the 2-core machine).
_SYNCFS = _libc_syncfs()


def fsync_path(path):
    """Flush a file, or a folder with everything in it, to the disk (so that a rename after it is durable).
    A folder: one syncfs of its file system on Linux (it also flushes other files' pending writes there),
    else each file and folder in it."""
    path = Path(path)
    if not path.is_dir():
        _fsync_one(path, os.O_RDONLY)
    elif _SYNCFS is not None:
        fd = os.open(path, os.O_RDONLY)
        try:
            if _SYNCFS(fd) != 0:
                err = ctypes.get_errno()
                raise OSError(err, f"syncfs: {os.strerror(err)}", str(path))
        finally:
            os.close(fd)
    else:
        for folder, _, files in os.walk(path):
            for name in files:
                _fsync_one(Path(folder) / name, os.O_RDONLY)
            _fsync_one(Path(folder), os.O_RDONLY)


def fsync_dir(path):
    """Flush a folder's entries (a rename or a new file in it) to the disk; not the files themselves."""
    _fsync_one(path, os.O_RDONLY)


def _fsync_one(path, flags):
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path, data):
    """Replace the file `path` with `data` (str as UTF-8, or bytes) all at once: written to a temporary
    sibling, fsync'd, renamed into place and its folder fsync'd; an error leaves the old file."""
    path = Path(path)
    tmp = temporary_sibling(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data.encode("utf-8") if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    fsync_dir(path.parent)


def _remove_stale_temporaries(path):
    """Remove `path`'s temporary siblings left by processes of this host that no longer run (a SIGKILL, a
    power cut); those of running processes and of other hosts are kept."""
    try:
        siblings = list(path.parent.iterdir())
    except OSError:
        return
    for sibling in siblings:
        m = _TEMPORARY.match(sibling.name)
        if m and m["name"] == path.name and m["host"] == _HOST and not psutil.pid_exists(int(m["pid"])):
            _remove(sibling)


#: Files at the top of a folder that mark it as something btfdome wrote (a zarr store: a measurement or a
#: compressed BTF; a constraint set; a viewer site; the outside photographs of `btfdome photograph`), so that
#: --overwrite may replace it.
OUTPUT_MARKERS = ("zarr.json", "constraints.json", "btfdome-site.json", "outside.json")


def check_output_path(path, overwrite=False):
    """Raise `InputError` unless `path` may be written (parent exists, not there or `overwrite`).

    Never the current folder or one above it; with `overwrite`, an existing folder is replaced only when
    it is empty or something btfdome wrote (`OUTPUT_MARKERS`), never a folder of other files.
    """
    path = Path(path)
    resolved = path.resolve()
    if path.name in ("", ".", "..") or Path.cwd().resolve().is_relative_to(resolved):
        raise InputError(f"cannot write {path}: it is the current folder or one above it; name a new output")
    if path.parent.exists() and not path.parent.is_dir():
        raise InputError(f"cannot write {path}: {path.parent} is a file, not a folder; choose an output in a folder")
    if not path.parent.is_dir():
        raise InputError(f"cannot write {path}: folder {path.parent} does not exist; create it first")
    if path.exists() or path.is_symlink():
        if not overwrite:
            raise InputError(f"{path} already exists; choose another output or pass --overwrite")
        if (
            path.is_dir()
            and not path.is_symlink()
            and any(path.iterdir())
            and not any((path / marker).is_file() for marker in OUTPUT_MARKERS)
        ):
            raise InputError(
                f"{path} is a folder that btfdome did not write; --overwrite replaces only an earlier "
                f"output: move the folder away or choose another output"
            )
    return path


def check_output_is_not_an_input(out, inputs):
    """Raise `InputError` when replacing `out` would destroy one of `inputs` ({name: path}): the same
    file or folder (also through a link, or a name that differs only in case on a case-insensitive file
    system), or a path inside it. Paths that do not exist are no inputs and are skipped."""
    out = Path(out)
    if not out.exists():
        return
    resolved = out.resolve()
    for name, value in inputs.items():
        path = Path(value)
        if not path.exists():
            continue
        if os.path.samefile(path, out) or path.resolve().is_relative_to(resolved):
            raise InputError(
                f"--out {out} is also the input {name} ({value}): --overwrite would replace it; choose another output"
            )


def check_output_is_not_inside_a_store(out, inputs):
    """Raise `InputError` when `out` lies inside one of `inputs` ({name: path}) that is a zarr store (a
    folder with zarr.json): writing there adds a foreign group to the input store."""
    resolved = Path(out).resolve()
    for name, value in inputs.items():
        path = Path(value)
        if (path / "zarr.json").is_file() and resolved != path.resolve() and resolved.is_relative_to(path.resolve()):
            raise InputError(
                f"--out {out} lies inside the input {name} ({value}), a data store: writing there would change "
                "it; choose an output outside it"
            )


def _remove(path):
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        path.unlink()


@contextlib.contextmanager
def atomic_output(path, overwrite=False, remove_stale=False):
    """Yield a temporary path to write; on success move it to `path`, on error delete it.

    Works for files and folders (e.g. zarr stores). An existing `path` is
    replaced only when `overwrite` is true, and only after the new one is complete.
    With `remove_stale`, temporaries of `path` that a killed process left behind are removed first: the
    stores and large files, whose leftovers matter; not per-shot files written by the thousand into one
    folder (a camera's drop folder), where listing the folder at every write would cost O(n^2).
    """
    path = check_output_path(path, overwrite)
    if remove_stale:
        _remove_stale_temporaries(path)
    tmp = temporary_sibling(path)
    try:
        yield tmp
    except BaseException:
        _remove(tmp)
        raise
    if not tmp.exists():
        raise RuntimeError(f"atomic_output: nothing was written to {tmp}")
    fsync_path(tmp)
    if path.exists():
        old = path.with_name(f".{path.name}.old-{uuid.uuid4().hex[:8]}")
        os.replace(path, old)
        os.replace(tmp, path)
        _remove(old)
    else:
        os.replace(tmp, path)
    fsync_dir(path.parent)
