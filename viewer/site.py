"""The static export: the page and its data as a folder that any static web host serves."""

from pathlib import Path

from btfcore.storage import atomic_output
from viewer.server import site_files

__all__ = ["export_site"]


def export_site(prepared, out, overwrite=False):
    """Write the site of `prepared` (list of `PreparedBTF`) to the folder `out`, atomically; returns
    {"out", "files", "bytes"}. The page uses relative URLs only, so the folder works at any address."""
    files = site_files(prepared)
    with atomic_output(out, overwrite, remove_stale=True) as tmp:
        for name, (_, data) in files.items():
            target = Path(tmp) / name
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
    return {"out": str(out), "files": len(files), "bytes": sum(len(d) for _, d in files.values())}
