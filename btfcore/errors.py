"""The project's exception tree: every error a user can cause is one of these.

Each is raised with a message that says what is wrong and what to do; the
command line prints it as one line and exits with code 2.
"""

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
