import json
import sys
import webbrowser

from btfcore.errors import InputError
from viewer import ViewerServer, export_site, is_site, prepare, read_site, site_files
from viewer.server import DEFAULT_GEOMETRY, GEOMETRIES, SITE_INDEX

HELP = "look at compressed BTFs in the browser: relit and turned in real time (WebGL2)"
EXAMPLES = """examples:
  btfdome view wood.btf
  btfdome view result.btf truth.btf --geometry sphere      (compare them in the page: side, wipe, difference)
  btfdome view wood.btf --no-browser --port 8017
  btfdome view result.btf truth.btf --export site/          (a folder for any static web host)
  btfdome view site/                                        (serves an exported site again: no preparation)

The server binds 127.0.0.1 (see --host), serves only the page and these BTFs, and stops on Ctrl-C.
The page's URL holds its state: ?view=THETA,PHI&light=THETA,PHI&geometry=plane&exposure=E&btf=0
(docs/viewer.md lists every parameter)."""


def add_arguments(p):
    p.add_argument(
        "btfs", nargs="+", metavar="BTF", help="compressed BTF stores (zarr folders), or one site written by --export"
    )
    p.add_argument("--port", type=int, default=8017, help="port to serve on (default 8017; 0: any free port)")
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to bind (default 127.0.0.1, this machine only; 0.0.0.0 exposes the BTFs to the network)",
    )
    p.add_argument(
        "--geometry",
        choices=GEOMETRIES,
        default=DEFAULT_GEOMETRY,
        help="object the page opens with (an exported site opens with it too)",
    )
    p.add_argument("--no-browser", action="store_true", help="do not open a browser, only print the address")
    p.add_argument("--export", metavar="DIR", help="write a static site (HTML, JS, data) to DIR instead of serving")
    p.add_argument("--overwrite", action="store_true", help="with --export: replace an existing DIR")


def run(args):
    if args.overwrite and not args.export:
        raise InputError("--overwrite belongs to --export (it replaces an existing DIR); serving writes nothing")
    if not 0 <= args.port <= 65535:
        raise InputError(f"--port must be between 0 and 65535, got {args.port}")
    if any(is_site(path) for path in args.btfs):
        if len(args.btfs) > 1 or args.export:
            raise InputError("a viewer site (a folder written by --export) is served alone and as it is")
        files = read_site(args.btfs[0])
        names = [b["name"] for b in json.loads(files[SITE_INDEX][1])["btfs"]]
    else:
        prepared = [prepare(path) for path in args.btfs]
        names = [p.name for p in prepared]
        if args.export:
            stats = export_site(prepared, args.export, overwrite=args.overwrite, geometry=args.geometry)
            summary = f"wrote {args.export}: {stats['files']} files, {stats['bytes'] / 1e6:.1f} MB; open index.html"
            return stats, summary + f" through a web server (btfdome view {args.export}, or any static server)"
        files = site_files(prepared, args.geometry)
    server = ViewerServer(files, host=args.host, port=args.port)
    url = f"{server.url}?geometry={args.geometry}"
    print(f"btfdome view: serving {len(names)} BTF(s) at {url} (Ctrl-C stops)", file=sys.stderr, flush=True)
    if not args.no_browser:
        webbrowser.open(url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    return {"url": url, "btfs": names}, f"stopped serving {url}"
