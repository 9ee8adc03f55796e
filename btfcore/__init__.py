"""The neutral ground every stage stands on: errors, atomic storage, progress bars, JSON
conversion, the worker thread, directions and samplings, image I/O and the version.

It imports no other btfdome package (tests/test_layering.py checks it).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("btfdome")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"
