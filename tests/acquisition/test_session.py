"""Session storage failures: the advice fits what exists (nothing yet, or a resumable session)."""

import errno
import os

import pytest

from acquisition.plan import measurement_plan
from acquisition.session import CaptureSession
from btfcore.directions import sampling
from btfcore.errors import StorageError


def _plan():
    dirs = sampling("dome1-13").directions
    return measurement_plan("dome1-13", dirs, dirs)


def test_a_session_that_cannot_be_created_does_not_say_resume():
    with pytest.raises(StorageError) as e:
        CaptureSession.create("/proc/s7", _plan(), {})
    assert "--resume" not in str(e.value) and "choose a --session folder" in str(e.value)


def test_a_full_disk_at_creation_says_free_space_and_run_again(tmp_path, monkeypatch):
    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(StorageError, match="the disk is full; free space and run again$"):
        CaptureSession.create(tmp_path / "s", _plan(), {})


def test_a_full_disk_in_a_created_session_says_resume(tmp_path, monkeypatch):
    session = CaptureSession.create(tmp_path / "s", _plan(), {})

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(StorageError, match=r"free space and run again with --resume \(the session is intact\)"):
        session.close("interrupted")
