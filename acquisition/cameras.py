"""Cameras as the capture loop sees them: arm before a trigger, collect one complete file after, verify it.

The dome's cameras are triggered by the controller; their files arrive through
tethering software in a hot folder, one sub-folder per camera
(`DROP/cam{index:03d}/`). `HotFolderCamera` takes a file only when it is
complete (its size and time stamp have stopped changing, hidden and temporary
names are ignored); `verify` then checks that it decodes (`acquisition.raw.check_raw`), which the
capture loop does on a worker thread while the dome takes the next shot.
"""

import time
from abc import ABC, abstractmethod
from pathlib import Path

from acquisition.raw import check_raw
from btfcore.errors import CameraError, FormatError, InputError

__all__ = ["Camera", "HotFolderCamera", "CorruptFile", "camera_folder", "DEFAULT_FILE_TIMEOUT_S", "SETTLE_S", "POLL_S"]

#: How long a camera may take to deliver its file after the trigger returned.
DEFAULT_FILE_TIMEOUT_S = 20.0
#: A file counts as complete once its size and time stamp are unchanged for this long (observed
#: by polling, or read from its modification time when it was last written that long ago).
SETTLE_S = 0.02
POLL_S = 0.005
#: Names tethering programs use while a file is still being written.
_PARTIAL_SUFFIXES = (".tmp", ".part", ".partial", ".crdownload", ".download")


def camera_folder(drop_dir, index):
    """The hot folder of dome camera `index` under `drop_dir`."""
    return Path(drop_dir) / f"cam{index:03d}"


class CorruptFile(CameraError):
    """A file arrived but does not decode; `path` is where it lies (the caller keeps it)."""

    def __init__(self, path, reason):
        super().__init__(f"{Path(path).name} does not decode: {reason}")
        self.path = Path(path)


class Camera(ABC):
    """One camera of the dome: `arm()` before a trigger returns leftover files; `collect()` after it
    returns the new complete file; `verify(path)` checks that a file decodes."""

    name: str
    index: int

    @abstractmethod
    def arm(self):
        """Prepare for a trigger; return files found that belong to no shot (the caller keeps them)."""

    @abstractmethod
    def collect(self, deadline):
        """The new complete file (Path) by time.monotonic() `deadline`; `CameraError` if none."""

    @abstractmethod
    def verify(self, path):
        """Raise `CorruptFile` unless the file at `path` decodes."""


class HotFolderCamera(Camera):
    """A camera whose files appear in `folder` (created if missing, inside an existing drop folder)."""

    def __init__(self, index, folder, *, verify=check_raw):
        self.index = index
        self.name = f"cam{index:03d}"
        self.folder = Path(folder)
        self._verify = verify
        if not self.folder.parent.is_dir():
            raise InputError(
                f"drop folder {self.folder.parent} does not exist; give the folder the cameras' tethering "
                f"software writes into (DROP/camNNN/)"
            )
        try:
            self.folder.mkdir(exist_ok=True)
        except OSError as e:
            raise InputError(f"cannot use hot folder {self.folder}: {e.strerror}") from None

    def _files(self):
        try:
            entries = list(self.folder.iterdir())
        except OSError as e:
            raise CameraError(f"cannot read hot folder {self.folder}: {e.strerror}") from None
        return sorted(
            (
                p
                for p in entries
                if p.is_file() and not p.name.startswith(".") and not p.name.lower().endswith(_PARTIAL_SUFFIXES)
            ),
            key=_mtime,
        )

    def arm(self):
        return self._files()

    def collect(self, deadline):
        seen = {}
        while True:
            now = time.monotonic()
            for path in self._files():
                try:
                    stat = path.stat()
                except FileNotFoundError:
                    continue
                signature = (stat.st_size, stat.st_mtime_ns)
                first = seen.setdefault(path, (signature, now))
                if first[0] != signature:
                    seen[path] = (signature, now)
                    continue
                quiet_since = max(now - first[1], time.time() - stat.st_mtime_ns / 1e9)
                if quiet_since >= SETTLE_S and stat.st_size > 0:
                    return path
            if now > deadline:
                raise CameraError(f"camera {self.name} delivered no file in {self.folder} in time")
            time.sleep(POLL_S)

    def verify(self, path):
        try:
            self._verify(path)
        except FormatError as e:
            raise CorruptFile(path, str(e)) from None


def _mtime(path):
    try:
        return path.stat().st_mtime_ns
    except FileNotFoundError:
        return 0
