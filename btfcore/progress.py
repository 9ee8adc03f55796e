"""Progress bars for long work, on stderr so stdout stays machine-readable.

Bars show when stderr is a terminal; set BTFDOME_PROGRESS=1 to show them in
logs too, or BTFDOME_PROGRESS=0 to hide them.
"""

import os
import sys

from tqdm import tqdm

__all__ = ["progress_bar"]


def progress_bar(iterable=None, *, total=None, desc=None, enabled=True, unit="it"):
    """A tqdm bar on stderr; `enabled=False` gives a silent one with the same API."""
    forced = os.environ.get("BTFDOME_PROGRESS")
    if not enabled or forced == "0":
        disable = True
    else:
        disable = None if forced is None else False
    return tqdm(
        iterable,
        total=total,
        desc=desc,
        unit=unit,
        file=sys.stderr,
        disable=disable,
        dynamic_ncols=True,
        leave=False,
    )
