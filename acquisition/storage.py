"""Crash-safe output: a file or folder appears under its name only when complete.

Everything is written to a hidden sibling first and moved into place with
`os.replace`, so an interrupted write (crash, Ctrl-C, full disk) never leaves
something under the final name that reads as valid.
"""

import contextlib
import os
import shutil
import uuid
from pathlib import Path

from acquisition.errors import InputError

__all__ = ["atomic_output", "check_output_path"]


def check_output_path(path, overwrite=False):
    """Raise `InputError` unless `path` may be written (parent exists, not there or `overwrite`)."""
    path = Path(path)
    if not path.parent.is_dir():
        raise InputError(f"cannot write {path}: folder {path.parent} does not exist; create it first")
    if path.exists() and not overwrite:
        raise InputError(f"{path} already exists; choose another output or pass --overwrite")
    return path


def _remove(path):
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        path.unlink()


@contextlib.contextmanager
def atomic_output(path, overwrite=False):
    """Yield a temporary path to write; on success move it to `path`, on error delete it.

    Works for files and folders (e.g. zarr stores). An existing `path` is
    replaced only when `overwrite` is true, and only after the new one is complete.
    """
    path = check_output_path(path, overwrite)
    tmp = path.with_name(f".{path.name}.partial-{uuid.uuid4().hex[:8]}")
    try:
        yield tmp
    except BaseException:
        _remove(tmp)
        raise
    if not tmp.exists():
        raise RuntimeError(f"atomic_output: nothing was written to {tmp}")
    if path.exists():
        old = path.with_name(f".{path.name}.old-{uuid.uuid4().hex[:8]}")
        os.replace(path, old)
        os.replace(tmp, path)
        _remove(old)
    else:
        os.replace(tmp, path)
