"""Dome control, capture sessions, RAW decoding and the measurement format."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("btfdome")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"
