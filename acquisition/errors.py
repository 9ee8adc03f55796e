"""The project's exception tree: every error a user can cause is one of these.

Each is raised with a message that says what is wrong and what to do; the
command line prints it as one line and exits with code 2.
"""

__all__ = ["BtfdomeError", "InputError", "FormatError", "DataError"]


class BtfdomeError(Exception):
    """Base of all errors raised on purpose by btfdome."""


class InputError(BtfdomeError):
    """A user mistake: a missing file, a bad argument, an existing output."""


class FormatError(InputError):
    """A file or folder that is not in a format we read, or of an unknown version."""


class DataError(InputError):
    """Numbers that cannot be right: NaN, infinities, negative radiance, mismatched counts."""
