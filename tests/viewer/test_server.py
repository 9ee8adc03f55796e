"""The viewer's server: only its own files, only for its own Host, and the data it serves."""

import http.client
import os
import signal
import socket
import subprocess
import sys

import pytest

from tests.cli_helpers import assert_one_line_error
from viewer import ViewerServer, site_files
from viewer.data import resolve
from viewer.server import STATIC_FILES

REFUSED_PATHS = [
    "/../pyproject.toml",
    "/btf/0/../../index.html",
    "/btf/0/../0/meta.json",
    "/%2e%2e/%2e%2e/etc/passwd",
    "/..%2fviewer.js",
    "/btf%2f0%2fmeta.json",
    "/%2Fetc%2Fpasswd",
    "//etc/passwd",
    "/etc/passwd",
    "/static/index.html",
    "/viewer/static/viewer.js",
    "/btf/",
    "/btf/0/",
    "/btf/2/meta.json",
    "/btf/0/SV9.bin",
    "/nothing.js",
    "/index.html/",
    "/INDEX.HTML",
    "index.html",
    "http://127.0.0.1/index.html",
    "*",
]


@pytest.fixture(scope="module")
def server(prepared):
    with ViewerServer(site_files(prepared)) as s:
        yield s


def request(server, target, host=None, method="GET"):
    """(status, headers, body) of one raw request: the target is sent exactly as given."""
    conn = http.client.HTTPConnection(server.host, server.port, timeout=10)
    try:
        conn.putrequest(method, target, skip_host=True, skip_accept_encoding=True)
        conn.putheader("Host", f"127.0.0.1:{server.port}" if host is None else host)
        conn.endheaders()
        r = conn.getresponse()
        return r.status, dict(r.getheaders()), r.read()
    finally:
        conn.close()


def test_binds_loopback_only(server):
    assert server.host == "127.0.0.1" and server.url == f"http://127.0.0.1:{server.port}/"


@pytest.mark.parametrize("target", REFUSED_PATHS)
def test_traversal_absolute_and_unknown_paths_are_404(server, target):
    status, _, body = request(server, target)
    assert status == 404, (target, body[:80])
    assert b"<html" not in body and b"zarr" not in body


@pytest.mark.parametrize(
    "host", ["evil.example", "evil.example:{port}", "127.0.0.1", "127.0.0.1:1", "", "[::1]:{port}"]
)
def test_foreign_host_header_is_403(server, host):
    status, _, _ = request(server, "/index.html", host=host.format(port=server.port))
    assert status == 403


@pytest.mark.parametrize("host", ["127.0.0.1:{port}", "localhost:{port}"])
def test_own_host_gets_the_page_with_any_query(server, host):
    status, headers, body = request(server, "/?view=30,0&light=45,90&geometry=texels", host.format(port=server.port))
    assert status == 200 and headers["Content-Type"].startswith("text/html") and b"viewer.js" in body
    assert headers["X-Content-Type-Options"] == "nosniff"


def test_serves_exactly_the_page_and_the_btfs(server, prepared):
    """Every served name is the page's, the index's or a BTF's; all answer 200 with their exact bytes."""
    files = site_files(prepared)
    expected = set(STATIC_FILES) | {"btfdome-site.json"}
    for i, p in enumerate(prepared):
        expected |= {f"btf/{i}/meta.json"} | {f"btf/{i}/{name}" for name in p.files}
    assert set(files) == expected
    for name, (_, data) in files.items():
        data = resolve(data)
        status, headers, body = request(server, "/" + name)
        assert status == 200 and body == data and int(headers["Content-Length"]) == len(data)
    status, headers, body = request(server, "/btf/0/U.bin", method="HEAD")
    assert status == 200 and body == b"" and int(headers["Content-Length"]) == len(prepared[0].files["U.bin"])


def test_other_methods_are_refused(server):
    status, _, _ = request(server, "/index.html", method="POST")
    assert status == 501


def test_ctrl_c_stops_the_command_cleanly(wood_btf, tmp_path):
    """`btfdome view` in its own process: serves, then SIGINT (Ctrl-C) ends it with exit 0 and frees the port."""
    env = dict(os.environ, BTFDOME_PROGRESS="0")
    proc = subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", "view", str(wood_btf), "--no-browser", "--port", "0", "--json"],
        stderr=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        line = proc.stderr.readline()
        assert "serving" in line, line
        url = line.split(" at ", 1)[1].split(" ", 1)[0]
        port = int(url.split(":")[2].split("/")[0])
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        conn.request("GET", "/btfdome-site.json")
        assert conn.getresponse().status == 200
        conn.close()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert '"url"' in out and "Traceback" not in err
    with pytest.raises(OSError):
        http.client.HTTPConnection("127.0.0.1", port, timeout=2).request("GET", "/")


def test_port_in_use_is_one_line_error(capsys, server, wood_btf):
    assert_one_line_error(
        capsys, "view", wood_btf, "--no-browser", "--port", server.port, match="choose another --port"
    )


@pytest.mark.parametrize("host", ["999.1.1.1", "no-such-host.invalid", "8.8.8.8"])
def test_a_host_that_is_not_this_machines_says_to_change_the_host(capsys, wood_btf, host):
    match = f"cannot serve on {host}:0"
    assert_one_line_error(capsys, "view", wood_btf, "--no-browser", "--port", 0, "--host", host, match=match)
    assert_one_line_error(capsys, "view", wood_btf, "--no-browser", "--host", host, match="give a --host that is")


def test_overwrite_without_export_is_refused(capsys, wood_btf):
    assert_one_line_error(
        capsys, "view", wood_btf, "--no-browser", "--overwrite", match="--overwrite belongs to --export"
    )


def test_wildcard_host_still_refuses_foreign_names(prepared):
    """--host 0.0.0.0 answers this machine's names and addresses, and still not a rebinding page's."""
    with ViewerServer(site_files(prepared), host="0.0.0.0") as s:
        port = s.port
        target = type("Target", (), {"host": "127.0.0.1", "port": port})
        assert request(target, "/btfdome-site.json", host=f"localhost:{port}")[0] == 200
        assert request(target, "/btfdome-site.json", host=f"{socket.gethostname()}:{port}")[0] == 200
        assert request(target, "/btfdome-site.json", host=f"evil.example:{port}")[0] == 403
