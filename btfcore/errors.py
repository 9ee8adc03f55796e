"""The project's exception tree: every error a user can cause is one of these.

Each is raised with a message that says what is wrong and what to do; the
command line prints it as one line and exits with code 2.
"""

import asyncio
import concurrent.futures
import sys
import traceback

__all__ = [
    "BtfdomeError",
    "InputError",
    "FormatError",
    "DataError",
    "DeviceError",
    "ProtocolError",
    "DeviceTimeout",
    "DeviceReset",
    "CameraError",
    "StorageError",
    "damaged_store_message",
    "settle_abandoned_reads",
]


class BtfdomeError(Exception):
    """Base of all errors raised on purpose by btfdome."""


class InputError(BtfdomeError):
    """A user mistake: a missing file, a bad argument, an existing output."""


class FormatError(InputError):
    """A file or folder that is not in a format we read, or of an unknown version."""


class DataError(InputError):
    """Numbers that cannot be right: NaN, infinities, negative radiance, mismatched counts."""


class DeviceError(BtfdomeError):
    """The dome controller refused a command, answered wrongly or could not be reached."""


class ProtocolError(DeviceError):
    """A malformed frame: bad framing, checksum, sequence number or field."""


class DeviceTimeout(DeviceError):
    """No valid reply within the command's timeout after all retries."""


class DeviceReset(DeviceError):
    """The device rebooted (`! BOOT`) while a command was in flight; its outcome is unknown."""


class CameraError(BtfdomeError):
    """A camera delivered no file in time, or a file that does not decode."""


class StorageError(BtfdomeError):
    """Writing to disk failed (full disk, file size limit, permissions); the session stays resumable."""


#: Libraries that read and write the zarr stores: an exception raised inside them means a damaged store.
STORE_LIBRARIES = ("zarr", "numcodecs")


def settle_abandoned_reads(timeout_s=5.0):
    """After a failed read of a store: zarr 3 reads chunks as asyncio tasks on its IO thread's loop, and the
    failed read leaves its sibling tasks pending; destroyed at exit, each printed a traceback or "Task was
    destroyed but it is pending!" (hundreds of lines after the one-line error). Cancel them and wait (at
    most `timeout_s`) until they are done."""
    sync = sys.modules.get("zarr.core.sync")  # not imported: no store was read, nothing is pending
    loop = None if sync is None else sync.loop[0]
    if loop is None or loop.is_closed() or not loop.is_running():
        return

    async def cancel_the_others():
        others = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
        for task in others:
            task.cancel()
        await asyncio.gather(*others, return_exceptions=True)

    try:
        asyncio.run_coroutine_threadsafe(cancel_the_others(), loop).result(timeout_s)
    except concurrent.futures.TimeoutError:
        pass  # a read stuck in the file system: exit regardless


def damaged_store_message(exc):
    """The one line for `exc` when it was raised inside STORE_LIBRARIES (a frame of its traceback lies in their
    folders): a damaged or incomplete store; None for any other exception."""
    inside = any(
        set(frame.filename.replace("\\", "/").split("/")[:-1]) & set(STORE_LIBRARIES)
        for frame in traceback.extract_tb(exc.__traceback__)
    )
    if not inside:
        return None
    first = str(exc).splitlines()[0] if str(exc) else "no message"
    where = _store_being_read(exc)
    what = "a data store" if where is None else where
    return f"{what} could not be read, it is damaged or incomplete ({type(exc).__name__}: {first})"


def _store_being_read(exc):
    """The path of the zarr array or group whose reading raised `exc` (or an exception it arose from), from
    the `store_path` of the zarr objects in its traceback's frames (the innermost); None if none is found."""
    found = None
    while exc is not None:
        tb = exc.__traceback__
        while tb is not None:
            for value in list(tb.tb_frame.f_locals.values()):
                store_path = getattr(value, "store_path", None)
                root = getattr(getattr(store_path, "store", None), "root", None)
                if root is not None:
                    sub = str(getattr(store_path, "path", "") or "")
                    found = f"{root}/{sub}" if sub else str(root)
            tb = tb.tb_next
        if found is not None:
            return found
        exc = exc.__context__
    return None
