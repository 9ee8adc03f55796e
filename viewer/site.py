"""The static export: the page and its data as a folder that any static web host serves, and that
`btfdome view` serves again without preparing anything (`read_site`)."""

import json
from pathlib import Path

from btfcore.errors import FormatError
from btfcore.storage import atomic_output
from viewer.data import resolve
from viewer.server import (
    BINARY_TYPE,
    DEFAULT_GEOMETRY,
    JSON_TYPE,
    SITE_FORMAT,
    SITE_INDEX,
    SITE_VERSION,
    STATIC_FILES,
    site_files,
)

__all__ = ["export_site", "read_site", "is_site"]


def export_site(prepared, out, overwrite=False, geometry=DEFAULT_GEOMETRY):
    """Write the site of `prepared` (list of `PreparedBTF`) to the folder `out`, atomically, its page
    opening on `geometry` where the URL names none; returns {"out", "files", "bytes"}. The page uses
    relative URLs only, so the folder works at any address."""
    files = site_files(prepared, geometry)
    with atomic_output(out, overwrite, remove_stale=True) as tmp:
        for name, (_, data) in files.items():
            target = Path(tmp) / name
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(resolve(data))
    return {"out": str(out), "files": len(files), "bytes": sum(len(d) for _, d in files.values())}


def is_site(path):
    """Whether `path` is a folder written by `export_site`."""
    return (Path(path) / SITE_INDEX).is_file()


def read_site(path):
    """The files of an exported site, {relative path: (content type, bytes)}: exactly those its index names
    (the page's files, the index, each BTF's header and data files), read from the folder."""
    path = Path(path)
    try:
        index = json.loads((path / SITE_INDEX).read_text())
        if index.get("format") != SITE_FORMAT or index.get("format_version") != SITE_VERSION:
            raise ValueError(f"format {index.get('format')!r} version {index.get('format_version')!r}")
        names = {SITE_INDEX: JSON_TYPE} | dict(STATIC_FILES)
        for i, btf in enumerate(index["btfs"]):
            names[f"btf/{i}/meta.json"] = JSON_TYPE
            names |= {f"btf/{i}/{name}": BINARY_TYPE for name in btf["files"] if "/" not in name and name != ".."}
        return {name: (kind, (path / name).read_bytes()) for name, kind in names.items()}
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise FormatError(
            f"{path} is not a complete viewer site of this version ({e}); write it again with btfdome view --export"
        ) from None
