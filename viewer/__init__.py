"""The browser viewer of compressed BTFs: a local web server (`viewer.server`), the data it serves
(`viewer.data`) and a WebGL2 page (`viewer/static/`) that reconstructs and relights the BTF per pixel.
`btfdome view` (pipeline/commands/view.py) runs it; docs/viewer.md describes the page and its URL."""

from viewer.data import PreparedBTF, prepare
from viewer.server import ViewerServer, site_files
from viewer.site import export_site, is_site, read_site

__all__ = ["PreparedBTF", "prepare", "ViewerServer", "site_files", "export_site", "is_site", "read_site"]
