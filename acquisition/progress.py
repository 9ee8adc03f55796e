"""Progress bars for long work, always on stderr so stdout stays machine-readable."""

import sys

from tqdm import tqdm

__all__ = ["progress_bar"]


def progress_bar(iterable=None, *, total=None, desc=None, enabled=True, unit="it"):
    """A tqdm bar on stderr; `enabled=False` gives a silent one with the same API."""
    return tqdm(
        iterable,
        total=total,
        desc=desc,
        unit=unit,
        file=sys.stderr,
        disable=not enabled,
        dynamic_ncols=True,
        leave=False,
    )
