"""Tests of the dataset catalogue: pins, BIMODAL_DATA, the cache and verified downloads.

Downloads go to a local ``http.server`` on 127.0.0.1 serving a temporary copy of
``../shared/networks``; nothing here touches the internet.
"""

from __future__ import annotations

import functools
import hashlib
import http.server
import os
import shutil
import socket
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from bimodal import datasets
from bimodal.datasets import (
    CATALOGUE,
    PINNED_COMMIT,
    DataFile,
    Dataset,
    fetch,
    get_dataset,
    list_datasets,
    load_dataset,
    resolve_file,
)
from bimodal.errors import DataError, InputError


def _networks_dir() -> Path:
    env = os.environ.get("BIMODAL_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared" / "networks"


NETWORKS = _networks_dir()
needs_networks = pytest.mark.skipif(not (NETWORKS / "SiouxFalls").is_dir(), reason=f"no networks at {NETWORKS}")


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch):
    """Each test starts without the resolution environment variables."""
    for var in ("BIMODAL_DATA", "BIMODAL_CACHE", "BIMODAL_DATA_URL"):
        monkeypatch.delenv(var, raising=False)


def _copy_networks(dest: Path, folders=("SiouxFalls", "Anaheim")) -> Path:
    """A writable copy of some network folders (the shared copy is read-only)."""
    for folder in folders:
        shutil.copytree(NETWORKS / folder, dest / folder, copy_function=shutil.copyfile)
    for p in dest.rglob("*"):
        p.chmod(p.stat().st_mode | stat.S_IWUSR | stat.S_IRUSR | (stat.S_IXUSR if p.is_dir() else 0))
    return dest


def _corrupt(path: Path, offset: int = 10) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x01  # flip one bit of one byte
    path.write_bytes(bytes(data))


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format, *args):  # noqa: A002 - silence request logging
        pass


class _Server:
    def __init__(self, root: Path) -> None:
        handler = functools.partial(_Quiet, directory=str(root))
        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()
        self.running = True

    def stop(self) -> None:
        if self.running:
            self.httpd.shutdown()
            self.httpd.server_close()
            self.thread.join(5)
            self.running = False


@pytest.fixture
def serve():
    servers: list[_Server] = []

    def start(root: Path) -> _Server:
        s = _Server(root)
        servers.append(s)
        return s

    yield start
    for s in servers:
        s.stop()


def _closed_port_url() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"http://127.0.0.1:{port}/"  # nothing listens here any more


def _files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file()) if folder.exists() else []


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ---------------------------------------------------------------------------- catalogue
def test_catalogue_names_and_aliases():
    assert list(CATALOGUE) == ["sioux-falls", "anaheim", "chicago-sketch", "chicago-regional",
                               "berlin-friedrichshain", "winnipeg"]
    assert [d.name for d in list_datasets()] == list(CATALOGUE)
    for alias, name in [("SiouxFalls", "sioux-falls"), ("sioux falls", "sioux-falls"), ("ANAHEIM", "anaheim"),
                        ("Chicago-Sketch", "chicago-sketch"), ("ChicagoSketch", "chicago-sketch"),
                        ("chicago-regional", "chicago-regional"), ("ChicagoRegional", "chicago-regional"),
                        ("Berlin-Friedrichshain", "berlin-friedrichshain"), ("Winnipeg", "winnipeg")]:
        assert get_dataset(alias).name == name
    ds = get_dataset("anaheim")
    assert isinstance(ds, Dataset) and get_dataset(ds) is ds
    assert ds.file("node") == DataFile("node", "Anaheim/anaheim_nodes.geojson", ds.file("node").sha256)
    assert get_dataset("sioux-falls").roles == ("net", "node", "flow", "trips")
    assert all("TransportationNetworks" in d.citation for d in list_datasets())


def test_unknown_dataset_and_role_list_the_known_names():
    with pytest.raises(InputError, match="unknown dataset 'berlin' .*sioux-falls, anaheim, chicago-sketch, chicago-regional"):
        get_dataset("berlin")
    with pytest.raises(InputError, match="no file with role 'node' .*net, flow, trips"):
        resolve_file("winnipeg", "node", data_dir=NETWORKS)


@needs_networks
def test_pins_match_sha256sums_and_files():
    sums = {}
    for line in (NETWORKS / "SHA256SUMS").read_text().splitlines():
        digest, path = line.split()
        sums[path.removeprefix("./")] = digest
    pinned = {f.path: f.sha256 for d in list_datasets() for f in d.files}
    assert pinned == sums  # every pinned file, and nothing else
    for path, digest in pinned.items():
        assert _sha(NETWORKS / path) == digest


@needs_networks
def test_catalogue_metadata_is_what_the_files_hold():
    """nodes, links, zones and which files there are, as `bimodal networks list` shows them."""
    import numpy as np

    for ds in list_datasets():
        raw = load_dataset(ds, data_dir=NETWORKS)
        nodes = raw.node_ids if raw.node_ids is not None else np.unique(np.r_[raw.init_node, raw.term_node])
        assert (ds.n_nodes, ds.n_links, ds.n_zones) == (len(nodes), raw.init_node.size, raw.n_zones), ds.name
        assert ds.has_flows == (raw.flow is not None) and ds.has_coordinates == (raw.node_xy is not None), ds.name
        assert ds.has_coordinates == bool(ds.coordinates), ds.name
        assert ds.has_trips == ("trips" in ds.roles)
    assert [d.name for d in list_datasets() if not d.has_flows] == ["berlin-friedrichshain"]
    assert [d.name for d in list_datasets() if not d.has_trips] == ["chicago-regional"]


# ---------------------------------------------------------------------------- BIMODAL_DATA / data_dir
@needs_networks
def test_data_dir_and_env(monkeypatch, tmp_path):
    p = resolve_file("sioux-falls", "net", data_dir=NETWORKS, cache_dir=tmp_path / "cache")
    assert p == NETWORKS / "SiouxFalls" / "SiouxFalls_net.tntp"
    monkeypatch.setenv("BIMODAL_DATA", str(NETWORKS))
    assert resolve_file("Chicago-Sketch", "node") == NETWORKS / "Chicago-Sketch" / "ChicagoSketch_node.tntp"
    # the explicit argument wins over the environment
    monkeypatch.setenv("BIMODAL_DATA", str(tmp_path / "nowhere"))
    assert resolve_file("anaheim", "node", data_dir=NETWORKS).name == "anaheim_nodes.geojson"
    with pytest.raises(DataError, match=r"not found \(BIMODAL_DATA=.*nowhere\).*Anaheim/anaheim_nodes.geojson"):
        resolve_file("anaheim", "node")
    assert _files(tmp_path / "cache") == []


@needs_networks
def test_env_copy_with_wrong_hash_is_refused(monkeypatch, tmp_path):
    copy = _copy_networks(tmp_path / "copy", ("SiouxFalls",))
    bad = copy / "SiouxFalls" / "SiouxFalls_node.tntp"
    _corrupt(bad)
    monkeypatch.setenv("BIMODAL_DATA", str(copy))
    assert resolve_file("sioux-falls", "net") == copy / "SiouxFalls" / "SiouxFalls_net.tntp"
    with pytest.raises(DataError) as info:
        resolve_file("sioux-falls", "node")
    msg = str(info.value)
    expected = get_dataset("sioux-falls").file("node").sha256
    assert msg.startswith(str(bad)) and "BIMODAL_DATA" in msg
    assert f"expected {expected}" in msg and f"got {_sha(bad)}" in msg and "\n" not in msg


@needs_networks
def test_load_dataset_from_data_dir():
    net = load_dataset("chicago-sketch", data_dir=NETWORKS)
    assert (net.name, net.n_nodes, net.n_links, net.n_zones) == ("chicago-sketch", 933, 2950, 387)
    assert net.sources["flow"].endswith("ChicagoSketch_flow.tntp")


# ---------------------------------------------------------------------------- downloads
@needs_networks
def test_download_fills_cache_then_cache_is_used(tmp_path, serve):
    server = serve(_copy_networks(tmp_path / "srv"))
    cache = tmp_path / "cache"
    paths = fetch("sioux-falls", cache_dir=cache, base_url=server.url)
    root = cache / "networks" / PINNED_COMMIT
    assert set(paths) == {"net", "node", "flow", "trips"}
    for role, p in paths.items():
        f = get_dataset("sioux-falls").file(role)
        assert p == root / f.path and _sha(p) == f.sha256
    assert _files(cache) == sorted(paths.values())  # no temp files left behind
    server.stop()
    # second resolve: served from the cache, no server needed
    assert resolve_file("sioux-falls", "flow", cache_dir=cache, base_url=server.url) == paths["flow"]
    net = load_dataset("SiouxFalls", cache_dir=cache, download=False)
    assert (net.n_nodes, net.n_links, net.n_zones, net.first_thru_node) == (24, 76, 24, 1)


@needs_networks
def test_download_uses_env_url_and_env_cache(monkeypatch, tmp_path, serve):
    server = serve(_copy_networks(tmp_path / "srv"))
    monkeypatch.setenv("BIMODAL_DATA_URL", server.url.rstrip("/"))  # with or without trailing slash
    monkeypatch.setenv("BIMODAL_CACHE", str(tmp_path / "envcache"))
    p = resolve_file("anaheim", "node")
    assert p == tmp_path / "envcache" / "networks" / PINNED_COMMIT / "Anaheim" / "anaheim_nodes.geojson"
    assert _sha(p) == get_dataset("anaheim").file("node").sha256


@needs_networks
def test_corrupted_download_is_refused_and_leaves_nothing(tmp_path, serve):
    srv = _copy_networks(tmp_path / "srv", ("SiouxFalls",))
    _corrupt(srv / "SiouxFalls" / "SiouxFalls_flow.tntp", offset=200)
    server = serve(srv)
    cache = tmp_path / "cache"
    with pytest.raises(DataError) as info:
        resolve_file("sioux-falls", "flow", cache_dir=cache, base_url=server.url)
    msg = str(info.value)
    assert "SHA-256 mismatch" in msg and "SiouxFalls/SiouxFalls_flow.tntp" in msg and "refused" in msg
    assert f"expected {get_dataset('sioux-falls').file('flow').sha256}" in msg
    assert _files(cache) == []  # neither the file nor a temp file
    assert not (cache / "networks").exists()  # and no empty folders we made
    # the good files of the same server still download fine
    assert resolve_file("sioux-falls", "net", cache_dir=cache, base_url=server.url).is_file()


@needs_networks
def test_corrupt_cache_entry_is_replaced_or_reported(tmp_path, serve):
    server = serve(_copy_networks(tmp_path / "srv", ("SiouxFalls",)))
    cache = tmp_path / "cache"
    p = resolve_file("sioux-falls", "node", cache_dir=cache, base_url=server.url)
    _corrupt(p)
    with pytest.raises(DataError, match=r"SHA-256 mismatch .*in the cache"):
        resolve_file("sioux-falls", "node", cache_dir=cache, download=False)
    assert resolve_file("sioux-falls", "node", cache_dir=cache, base_url=server.url) == p
    assert _sha(p) == get_dataset("sioux-falls").file("node").sha256


def test_offline_with_empty_cache_says_how_to_set_bimodal_data(tmp_path):
    cache = tmp_path / "cache"
    with pytest.raises(DataError) as info:
        resolve_file("chicago-regional", "net", cache_dir=cache, base_url=_closed_port_url(), timeout=5)
    msg = str(info.value)
    assert msg.startswith("download of http://127.0.0.1:") and "failed" in msg and "\n" not in msg
    assert "set BIMODAL_DATA to a folder laid out like the TransportationNetworks repository" in msg
    assert "export BIMODAL_DATA=/path/to/networks" in msg
    assert _files(cache) == []


def test_no_download_with_empty_cache_gives_the_hint(tmp_path):
    with pytest.raises(DataError, match=r"not in the cache .*downloads are off; set BIMODAL_DATA"):
        resolve_file("anaheim", "net", cache_dir=tmp_path / "cache", download=False)


@needs_networks
def test_http_error_is_a_data_error(tmp_path, serve):
    server = serve(tmp_path / "empty-server")  # serves a folder without the file
    (tmp_path / "empty-server").mkdir()
    cache = tmp_path / "cache"
    with pytest.raises(DataError, match=r"HTTP Error 404.*set BIMODAL_DATA"):
        resolve_file("sioux-falls", "net", cache_dir=cache, base_url=server.url)
    assert _files(cache) == []


def test_default_cache_is_the_platform_user_cache(monkeypatch, tmp_path):
    import platformdirs

    assert datasets._cache_root(None) == Path(platformdirs.user_cache_dir("bimodal")) / "networks" / PINNED_COMMIT
    monkeypatch.setenv("BIMODAL_CACHE", str(tmp_path))
    assert datasets._cache_root(None) == tmp_path / "networks" / PINNED_COMMIT
    assert datasets._cache_root(tmp_path / "x") == tmp_path / "x" / "networks" / PINNED_COMMIT
    assert datasets.DEFAULT_BASE_URL == (
        f"https://raw.githubusercontent.com/bstabler/TransportationNetworks/{PINNED_COMMIT}/"
    )


# ---------------------------------------------------------------------------- cache files
@needs_networks
@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_downloaded_files_take_the_umask(tmp_path, serve, umask):
    server = serve(_copy_networks(tmp_path / "srv", ("SiouxFalls",)))
    old = os.umask(umask)
    try:
        p = resolve_file("sioux-falls", "node", cache_dir=tmp_path / "cache", base_url=server.url)
    finally:
        os.umask(old)
    assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~umask


class _Stalling(_Quiet):
    """Sends the headers and the first bytes of a file, then hangs until released (a download to kill)."""

    release = threading.Event()

    def do_GET(self):  # noqa: N802
        path = Path(self.directory) / self.path.lstrip("/")
        data = path.read_bytes()
        self.send_response(200)
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data[:1000])
        self.wfile.flush()
        self.release.wait(30)


@needs_networks
def test_a_killed_download_leaves_no_debris_after_the_next(tmp_path, serve):
    """SIGKILL mid-download leaves a temporary file; the next download of the file removes it."""
    srv = _copy_networks(tmp_path / "srv", ("SiouxFalls",))
    stalling = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_Stalling, directory=str(srv)))
    stalling.daemon_threads = True
    threading.Thread(target=stalling.serve_forever, daemon=True).start()
    cache = tmp_path / "cache"
    folder = cache / "networks" / PINNED_COMMIT / "SiouxFalls"
    code = ("import sys; from bimodal.datasets import resolve_file; "
            "resolve_file('sioux-falls', 'net', cache_dir=sys.argv[1], base_url=sys.argv[2])")
    url = f"http://127.0.0.1:{stalling.server_address[1]}/"
    proc = subprocess.Popen([sys.executable, "-c", code, str(cache), url], stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (folder.is_dir() and any(
                p.name.startswith(".SiouxFalls_net.tntp.tmp-") for p in folder.iterdir())):
            time.sleep(0.02)
        time.sleep(0.3)  # receiving (the server stalls after the first bytes)
        assert proc.poll() is None
        proc.kill()
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
        _Stalling.release.set()
        stalling.shutdown()
        stalling.server_close()
    left = [p.name for p in folder.iterdir()]
    assert len(left) == 1 and left[0].startswith(f".SiouxFalls_net.tntp.tmp-{proc.pid}-"), left
    server = serve(srv)
    p = resolve_file("sioux-falls", "net", cache_dir=cache, base_url=server.url)
    assert [q.name for q in folder.iterdir()] == [p.name]  # the dead download's file is gone
    assert _sha(p) == get_dataset("sioux-falls").file("net").sha256


@needs_networks
def test_an_interrupted_download_leaves_nothing(tmp_path, serve, monkeypatch):
    server = serve(_copy_networks(tmp_path / "srv", ("SiouxFalls",)))

    class _Interrupt:
        def __init__(self, *args):
            pass

        def __enter__(self):
            def advance(n):
                raise KeyboardInterrupt

            return advance

        def __exit__(self, *exc):
            return None

    monkeypatch.setattr(datasets, "_progress", _Interrupt)
    with pytest.raises(KeyboardInterrupt):
        resolve_file("sioux-falls", "net", cache_dir=tmp_path / "cache", base_url=server.url)
    assert _files(tmp_path / "cache") == []


def test_an_unwritable_cache_is_a_data_error(tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    with pytest.raises(DataError, match=r"cannot create the cache folder .*set BIMODAL_DATA") as info:
        resolve_file("sioux-falls", "net", cache_dir=a_file / "cache", base_url="http://127.0.0.1:9/")
    assert "\n" not in str(info.value) and "cache_dir" not in str(info.value)
