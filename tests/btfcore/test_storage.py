"""Atomic writes: a file or folder appears under its name only when complete, flushed to the disk."""

import os

import pytest

from btfcore import storage
from btfcore.errors import InputError


def test_write_atomic_replaces_the_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "run.json"
    target.write_text("old\n")
    storage.write_atomic(target, "new\n")
    assert target.read_text() == "new\n"
    storage.write_atomic(target, b"\x00bytes")
    assert target.read_bytes() == b"\x00bytes"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.json"]


def test_write_atomic_keeps_the_old_file_when_the_write_fails(tmp_path, monkeypatch):
    target = tmp_path / "session.json"
    target.write_text("old\n")

    def failing_fsync(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", failing_fsync)
    with pytest.raises(OSError):
        storage.write_atomic(target, "new\n")
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["session.json"]


@pytest.mark.parametrize("syncfs", [True, False], ids=["syncfs", "per-file"])
def test_atomic_output_flushes_every_file_of_a_folder_before_the_rename(tmp_path, monkeypatch, syncfs):
    """Linux flushes a folder with one syncfs of its file system; elsewhere every file and folder in it."""
    if syncfs and storage._SYNCFS is None:
        pytest.skip("no syncfs in this C library (not Linux)")
    flushed, synced = [], []
    real_fsync, real_syncfs = os.fsync, storage._SYNCFS

    def recording_fsync(fd):
        flushed.append(os.readlink(f"/proc/self/fd/{fd}"))
        real_fsync(fd)

    def recording_syncfs(fd):
        synced.append(os.readlink(f"/proc/self/fd/{fd}"))
        return real_syncfs(fd)

    monkeypatch.setattr(os, "fsync", recording_fsync)
    monkeypatch.setattr(storage, "_SYNCFS", recording_syncfs if syncfs else None)
    target = tmp_path / "store"
    with storage.atomic_output(target) as tmp:
        (tmp / "a").mkdir(parents=True)
        (tmp / "a" / "chunk").write_bytes(b"1")
        (tmp / "zarr.json").write_text("{}")
    names = [os.path.basename(p) for p in flushed]
    if syncfs:
        assert synced == [str(tmp)] and "chunk" not in names  # the whole temporary folder, before the rename
    else:
        assert {"chunk", "zarr.json", "a"} <= set(names) and not synced
    assert (target / "a" / "chunk").read_bytes() == b"1"
    assert flushed[-1] == str(tmp_path)  # the folder that holds the new name, after the rename


def test_a_failing_syncfs_is_an_error(tmp_path, monkeypatch):
    monkeypatch.setattr(storage, "_SYNCFS", lambda fd: -1)
    (tmp_path / "store").mkdir()
    with pytest.raises(OSError, match="syncfs"):
        storage.fsync_path(tmp_path / "store")


def test_atomic_output_refuses_an_existing_output_without_overwrite(tmp_path):
    (tmp_path / "x").write_text("keep")
    with pytest.raises(InputError, match="already exists"):
        with storage.atomic_output(tmp_path / "x") as tmp:
            tmp.write_text("new")
    assert (tmp_path / "x").read_text() == "keep"
