"""`data fetch` against hostile catalogs and broken servers, all on loopback: every case is
one clear error (exit 2), nothing lands outside --dest, nothing is read past a file's size."""

import hashlib
import http.server
import json
import os
import socket
import threading
import time

import pytest

from mocapbench import datafetch
from mocapbench.cli import main
from mocapbench.errors import MocapbenchError

PAYLOAD = b"HIERARCHY\n" * 100


def _catalog(url, files, target="demo"):
    return {"demo": {"title": "Demo", "licence": "CC0", "terms": "None.", "citation": "Nobody",
                     "base_url": url, "target": target, "files": files}}


def _file(path, data=PAYLOAD):
    return {"path": path, "size": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def _fetch_cli(tmp_path, catalog, dest, capsys):
    cat = tmp_path / "catalog.json"
    cat.write_text(json.dumps({"datasets": catalog}))
    rc = main(["data", "fetch", "demo", "--catalog", str(cat), "--dest", str(dest), "--no-progress"])
    err = capsys.readouterr().err.strip()
    return rc, err


def _tree(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")) if folder.exists() else []


class _Static(http.server.BaseHTTPRequestHandler):
    body = PAYLOAD
    endless = False

    def log_message(self, *args):
        pass

    def do_GET(self):
        self.send_response(200)
        if not self.endless:
            self.send_header("Content-Length", str(len(self.body)))
        self.end_headers()
        try:
            if self.endless:  # far more than any catalog size; stops when the client hangs up
                for _ in range(2000):
                    self.wfile.write(self.body * 100)
            else:
                self.wfile.write(self.body)
        except (BrokenPipeError, ConnectionResetError):
            pass


@pytest.fixture()
def server():
    started = []

    def start(handler):
        srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
        threading.Thread(target=srv.serve_forever, daemon=True).start()
        started.append(srv)
        return f"http://127.0.0.1:{srv.server_address[1]}/"

    yield start
    for srv in started:
        srv.shutdown()
        srv.server_close()


# -- paths stay inside --dest ---------------------------------------------------------
@pytest.mark.parametrize("path, target, words", [
    ("../escaped.bvh", "demo", "climbs out with '..'"),
    ("data/../../../escaped.bvh", "demo", "climbs out"),
    ("{outside}/escaped.bvh", "demo", "is absolute"),
    ("data/a.bvh", "../escaped", "catalog target '../escaped' climbs out"),
    ("data/a.bvh", "{outside}", "is absolute"),
    ("data\\..\\..\\escaped.bvh", "demo", "not a plain relative path"),
])
def test_catalog_paths_never_leave_dest(tmp_path, capsys, server, path, target, words):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "keep.txt").write_text("mine")
    dest = tmp_path / "dest"
    url = server(_Static)
    entry = _file(path.format(outside=outside))
    rc, err = _fetch_cli(tmp_path, _catalog(url, [entry], target.format(outside=outside)), dest, capsys)
    assert rc == 2 and len(err.splitlines()) == 1 and words in err, err
    assert _tree(outside) == ["keep.txt"] and (outside / "keep.txt").read_text() == "mine"
    assert not (tmp_path / "escaped.bvh").exists() and not (tmp_path / "escaped").exists()
    assert _tree(dest) == []  # refused before anything was written, even the folders


def test_a_symlink_leading_out_of_dest_is_refused(tmp_path, capsys, server):
    outside = tmp_path / "outside"
    outside.mkdir()
    dest = tmp_path / "dest"
    (dest / "demo").mkdir(parents=True)
    os.symlink(outside, dest / "demo" / "data")
    url = server(_Static)
    rc, err = _fetch_cli(tmp_path, _catalog(url, [_file("data/a.bvh")]), dest, capsys)
    assert rc == 2 and "leads outside" in err and "symbolic link" in err and len(err.splitlines()) == 1
    assert _tree(outside) == []
    # a link inside dest is fine: the file lands in dest
    (dest / "demo" / "data").unlink()
    (dest / "real").mkdir()
    os.symlink(dest / "real", dest / "demo" / "data")
    rc, err = _fetch_cli(tmp_path, _catalog(url, [_file("data/a.bvh")]), dest, capsys)
    assert rc == 0 and (dest / "real" / "a.bvh").read_bytes() == PAYLOAD


def test_a_planted_part_symlink_is_not_followed(tmp_path, server):
    outside = tmp_path / "victim.txt"
    outside.write_text("precious")
    dest = tmp_path / "dest"
    (dest / "demo").mkdir(parents=True)
    os.symlink(outside, dest / "demo" / "a.bvh.part")
    url = server(_Static)
    with pytest.raises(MocapbenchError, match=r"cannot write .*a\.bvh\.part"):
        datafetch.fetch("demo", dest, _catalog(url, [_file("a.bvh")]), progress=False, echo=lambda *_: None)
    assert outside.read_text() == "precious"


# -- the response is read only up to the catalog's size --------------------------------
def test_an_endless_response_is_cut_at_the_catalog_size(tmp_path, server):
    handler = type("Endless", (_Static,), {"endless": True})
    url = server(handler)
    dest = tmp_path / "dest"
    start = time.perf_counter()
    datafetch.fetch("demo", dest, _catalog(url, [_file("a.bvh")]), progress=False, echo=lambda *_: None)
    assert (dest / "demo" / "a.bvh").read_bytes() == PAYLOAD
    assert time.perf_counter() - start < 10


def test_a_short_response_says_resume_and_keeps_the_part(tmp_path, server):
    handler = type("Short", (_Static,), {"body": PAYLOAD[:300], "endless": False})
    url = server(handler)
    dest = tmp_path / "dest"
    with pytest.raises(MocapbenchError, match=r"stopped after 300 of 1,000 bytes; run the same command again"):
        datafetch.fetch("demo", dest, _catalog(url, [_file("a.bvh")]), progress=False, echo=lambda *_: None)
    assert (dest / "demo" / "a.bvh.part").read_bytes() == PAYLOAD[:300]


# -- broken servers: one line each ---------------------------------------------------
def _raw_server(reply: bytes, hold: float = 0.0):
    """A socket server that answers every connection with ``reply`` (after ``hold`` s)."""
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen(8)
    stop = threading.Event()

    def serve():
        sock.settimeout(0.2)
        while not stop.is_set():
            try:
                conn, _ = sock.accept()
            except OSError:
                continue
            with conn:
                conn.recv(65536)
                if hold:
                    stop.wait(hold)
                try:
                    conn.sendall(reply)
                except OSError:
                    pass

    threading.Thread(target=serve, daemon=True).start()
    return f"http://127.0.0.1:{sock.getsockname()[1]}/", stop, sock


@pytest.mark.parametrize("reply, words", [
    (b"HELLO THERE\r\n\r\n", "BadStatusLine"),
    (b"HTTP/1.1 200 OK\r\nContent-Length: 1000\r\n\r\n" + PAYLOAD[:10], "1,000 bytes"),
    (b"HTTP/1.1 200 OK\r\nTransfer-Encoding: chunked\r\n\r\nzz\r\n", "IncompleteRead"),
    (b"HTTP/1.1 200 OK\r\nX-Long: " + b"a" * 70000 + b"\r\n\r\n", "the server's answer is broken"),
    (b"", "the server's answer is broken"),
    (b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\n\r\n", "HTTP 404"),
])
def test_broken_servers_give_one_line(tmp_path, capsys, reply, words):
    url, stop, sock = _raw_server(reply)
    try:
        rc, err = _fetch_cli(tmp_path, _catalog(url, [_file("a.bvh")]), tmp_path / "dest", capsys)
    finally:
        stop.set()
        sock.close()
    assert rc == 2 and len(err.splitlines()) == 1 and "download of" in err and words in err, err
    assert "Traceback" not in err


def test_a_silent_server_times_out_clearly(tmp_path, monkeypatch):
    monkeypatch.setattr(datafetch, "TIMEOUT_S", 0.3)
    url, stop, sock = _raw_server(b"", hold=5)
    try:
        with pytest.raises(MocapbenchError, match=r"no answer within 0.3 s; run the same command again"):
            datafetch.fetch("demo", tmp_path, _catalog(url, [_file("a.bvh")]), progress=False, echo=lambda *_: None)
    finally:
        stop.set()
        sock.close()


def test_only_http_addresses_are_fetched(tmp_path, capsys):
    secret = tmp_path / "secret.txt"
    secret.write_bytes(PAYLOAD)
    rc, err = _fetch_cli(tmp_path, _catalog(f"file://{tmp_path}/", [_file("secret.txt")]), tmp_path / "d", capsys)
    assert rc == 2 and "must be http:// or https://" in err
    assert _tree(tmp_path / "d") == []


# -- catalog schema --------------------------------------------------------------------
@pytest.mark.parametrize("mutate, words", [
    (lambda e: e.pop("files"), "has no 'files' field"),
    (lambda e: e.update(files="a.bvh"), "'files' must be a list"),
    (lambda e: e["files"][0].update(size="1000"), "files[0].size must be a non-negative integer, got '1000'"),
    (lambda e: e["files"][0].update(size=-1), "files[0].size must be a non-negative integer"),
    (lambda e: e["files"][0].update(size=True), "files[0].size must be a non-negative integer"),
    (lambda e: e["files"][0].pop("sha256"), "files[0] has no 'sha256' field"),
    (lambda e: e["files"][0].update(sha256="abc"), "files[0].sha256 must be 64 lowercase hex digits"),
    (lambda e: e["files"][0].update(path=3), "files[0].path must be a string"),
    (lambda e: e["files"].append("b.bvh"), "files[1] must be an object"),
    (lambda e: e.update(target=None), "'target' must be a non-empty string"),
    (lambda e: e.pop("base_url"), "has no 'base_url' field"),
    (lambda e: e.update(title=["x"]), "'title' must be a non-empty string"),
])
def test_catalog_schema_errors_name_the_field(tmp_path, capsys, mutate, words):
    catalog = _catalog("http://127.0.0.1:9/", [_file("a.bvh")])
    mutate(catalog["demo"])
    rc, err = _fetch_cli(tmp_path, catalog, tmp_path / "dest", capsys)
    assert rc == 2 and len(err.splitlines()) == 1 and "data catalog" in err and words in err, err
    assert str(tmp_path / "catalog.json") in err


@pytest.mark.parametrize("text", ['{"datasets": []}', "[]", '{"other": {}}', "{not json", ""])
def test_catalog_top_level_errors(tmp_path, capsys, text):
    cat = tmp_path / "c.json"
    cat.write_text(text)
    for argv in (["data", "fetch", "x"], ["data", "list"]):
        assert main(argv + ["--catalog", str(cat), "--dest", str(tmp_path / "d")]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and str(cat) in err, err


def test_the_builtin_catalog_passes_its_own_checks():
    catalog = datafetch.load_catalog()
    assert "bandai-namco-1" in catalog
    for name in catalog:
        datafetch.entry(name, catalog)
