"""The viewer's local web server: the page and the prepared BTFs, nothing else.

Safe by default: it binds 127.0.0.1 unless told otherwise, answers only GET and HEAD for a fixed table of
paths made at start (the page's files and each BTF's data; no file system path is ever looked up, so
`..`, encoded traversal, absolute paths and unknown names are all 404 and nothing can be listed), and
refuses a request whose Host header is not the address it serves (403: a DNS-rebinding page cannot read it).
"""

import errno
import json
import logging
import socket
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources

import psutil

from btfcore.errors import InputError
from viewer.data import resolve

__all__ = [
    "GEOMETRIES",
    "DEFAULT_GEOMETRY",
    "STATIC_FILES",
    "SITE_INDEX",
    "SITE_FORMAT",
    "SITE_VERSION",
    "site_files",
    "ViewerServer",
]

_logger = logging.getLogger(__name__)

#: The page's files (package data of `viewer.static`) and their content types.
STATIC_FILES = {
    "index.html": "text/html; charset=utf-8",
    "viewer.js": "text/javascript; charset=utf-8",
    "shaders.js": "text/javascript; charset=utf-8",
    "viewer.css": "text/css; charset=utf-8",
}
#: The site's index: format, version and per BTF its name, header and data files.
SITE_INDEX = "btfdome-site.json"
#: The objects the page draws the BTF on (viewer.js's GEOMETRIES), and the one it opens with by default.
GEOMETRIES = ("plane", "sphere", "cylinder", "cloth", "texels")
DEFAULT_GEOMETRY = "plane"
SITE_FORMAT = "btfdome.viewer-site"
SITE_VERSION = 1
BINARY_TYPE = "application/octet-stream"
JSON_TYPE = "application/json"


def site_files(prepared, geometry=DEFAULT_GEOMETRY):
    """{relative path: (content type, bytes or `viewer.data.Deferred`)} of the whole site for a list of
    `PreparedBTF`: the page's files,
    `btfdome-site.json` (the list of BTFs and their files, and the `geometry` the page opens with where its
    URL names none) and `btf/<i>/meta.json` and `btf/<i>/<file>` for each."""
    static = resources.files("viewer") / "static"
    files = {name: (kind, (static / name).read_bytes()) for name, kind in STATIC_FILES.items()}
    index = {
        "format": SITE_FORMAT,
        "format_version": SITE_VERSION,
        "btfs": [
            {"name": p.name, "meta": f"btf/{i}/meta.json", "files": sorted(p.files)} for i, p in enumerate(prepared)
        ],
        "opening": {"geometry": geometry},
    }
    files[SITE_INDEX] = (JSON_TYPE, json.dumps(index).encode())
    for i, p in enumerate(prepared):
        files[f"btf/{i}/meta.json"] = (JSON_TYPE, p.meta_bytes())
        for name, data in p.files.items():
            files[f"btf/{i}/{name}"] = (BINARY_TYPE, data)
    return files


def _bind_advice(error):
    """What to do when binding host:port failed: an address that does not resolve or is not this machine's
    is the --host's fault; a port in use or not allowed (below 1024 without privileges) the --port's."""
    if isinstance(error, socket.gaierror) or error.errno == errno.EADDRNOTAVAIL:
        return "give a --host that is an address of this machine (127.0.0.1, or 0.0.0.0 for every address)"
    return "choose another --port"


class ViewerServer:
    """A threaded HTTP server for `files` ({relative path: (content type, bytes)}) on host:port
    (port 0: a free one). Use `serve_forever()` in the foreground or `start()` / `close()` in tests."""

    def __init__(self, files, host="127.0.0.1", port=0):
        table = {"/" + path: entry for path, entry in files.items()}
        table["/"] = table["/index.html"]
        handler = type("Handler", (_Handler,), {"table": table, "allowed_hosts": set()})
        try:
            self._httpd = ThreadingHTTPServer((host, port), handler)
        except OSError as e:
            raise InputError(f"cannot serve on {host}:{port} ({e.strerror or e}); {_bind_advice(e)}") from None
        self._httpd.daemon_threads = True
        self.host, self.port = host, self._httpd.server_address[1]
        handler.allowed_hosts = {f"{name}:{self.port}" for name in _names_of(host)}
        self._thread = None

    @property
    def url(self):
        return f"http://{self.host}:{self.port}/"

    def serve_forever(self):
        """Serve until `close()` from another thread or KeyboardInterrupt (Ctrl-C), then release the port."""
        try:
            self._httpd.serve_forever(poll_interval=0.2)
        finally:
            self._httpd.server_close()

    def start(self):
        """Serve from a background thread."""
        self._thread = threading.Thread(target=self._httpd.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True)
        self._thread.start()
        return self

    def close(self):
        if self._thread is not None:
            self._httpd.shutdown()
            self._thread.join()
            self._thread = None
        self._httpd.server_close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()


def _names_of(host):
    """The names a browser may use for `host` in its Host header: the loopback's two, or for a wildcard
    bind (0.0.0.0, ::) this machine's name and interface addresses; any other host as given."""
    if host in ("127.0.0.1", "localhost"):
        return {"127.0.0.1", "localhost"}
    if host in ("0.0.0.0", "::", ""):
        names = {"127.0.0.1", "localhost", socket.gethostname(), socket.getfqdn()}
        for addresses in psutil.net_if_addrs().values():
            for a in addresses:
                if a.family == socket.AF_INET:
                    names.add(a.address)
                elif a.family == socket.AF_INET6:
                    names.add(f"[{a.address.split('%')[0]}]")
        return names
    return {f"[{host}]" if ":" in host else host}


class _Handler(BaseHTTPRequestHandler):
    table = {}
    allowed_hosts = set()
    protocol_version = "HTTP/1.1"
    server_version = "btfdome-viewer"
    sys_version = ""

    def do_GET(self):
        self._answer(body=True)

    def do_HEAD(self):
        self._answer(body=False)

    def _answer(self, body):
        if self.headers.get("Host", "") not in self.allowed_hosts:
            return self._refuse(403, "forbidden host")
        # The raw request target, up to its query: no decoding and no normalization, so only the exact
        # names of the table match ('/a/../b', '%2e%2e', '//host/x' and 'http://...' never do).
        entry = self.table.get(self.path.split("?", 1)[0])
        if entry is None:
            return self._refuse(404, "not found")
        kind, data = entry
        data = resolve(data)
        self.send_response(200)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(data)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        if body:
            try:
                self.wfile.write(data)
            except (BrokenPipeError, ConnectionResetError):  # the page went away mid-transfer (reload, close)
                self.close_connection = True

    def _refuse(self, code, text):
        data = f"{code} {text}\n".encode()
        self.send_response(code)
        self.send_header("Content-Type", "text/plain; charset=utf-8")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def log_message(self, format, *args):
        _logger.debug("%s %s", self.address_string(), format % args)
