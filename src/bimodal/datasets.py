"""The dataset catalogue: network name -> TNTP files pinned by commit and SHA-256.

Files come from the public *Transportation Networks for Research* repository
(github.com/bstabler/TransportationNetworks) at commit :data:`PINNED_COMMIT`. A file is
resolved, in this order, from

1. an explicit ``data_dir`` argument, else the ``BIMODAL_DATA`` environment variable: a
   folder laid out like the repository (``SiouxFalls/SiouxFalls_net.tntp``, ...);
2. the user cache: ``<cache>/networks/<commit>/<path>`` where ``<cache>`` is the
   ``cache_dir`` argument, else ``BIMODAL_CACHE``, else
   ``platformdirs.user_cache_dir("bimodal")``;
3. a download from ``<base_url>/<path>`` (``base_url`` argument, else
   ``BIMODAL_DATA_URL``, else the raw GitHub URL of the pinned commit), streamed into a
   temporary file in the cache folder, checked against the pinned SHA-256 and only then
   renamed into place (:func:`bimodal.fileio.atomic_output`: the file takes the user's
   umask, and a killed download's temporary file is removed by the next download).

Every file, wherever it was found, is checked against its pin; a mismatch is a
:class:`bimodal.errors.DataError` naming the file and both hashes. The data is donated
"for academic research purposes only"; cite the repository (see :attr:`Dataset.citation`).
"""

from __future__ import annotations

import hashlib
import http.client
import os
import socket
import sys
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

from .errors import DataError, InputError
from .fileio import atomic_output
from .tntp import TntpNetwork, load_tntp

__all__ = [
    "PINNED_COMMIT",
    "DEFAULT_BASE_URL",
    "DataFile",
    "Dataset",
    "CATALOGUE",
    "list_datasets",
    "get_dataset",
    "resolve_file",
    "fetch",
    "load_dataset",
    "sha256_file",
]

PINNED_COMMIT = "d1639b4ef218c17928ba573e806ddf8ba5e7ae6d"
DEFAULT_BASE_URL = f"https://raw.githubusercontent.com/bstabler/TransportationNetworks/{PINNED_COMMIT}/"
DOWNLOAD_TIMEOUT_S = 60.0
_CHUNK = 1 << 16

ENV_DATA = "BIMODAL_DATA"
ENV_CACHE = "BIMODAL_CACHE"
ENV_URL = "BIMODAL_DATA_URL"

_HINT = (
    f"set {ENV_DATA} to a folder laid out like the TransportationNetworks repository "
    f"(e.g. export {ENV_DATA}=/path/to/networks)"
)

_REPOSITORY_CITATION = (
    "Transportation Networks for Research Core Team. Transportation Networks for Research. "
    "https://github.com/bstabler/TransportationNetworks (commit " + PINNED_COMMIT + ")."
)


@dataclass(frozen=True)
class DataFile:
    """One pinned file of a dataset.

    Parameters
    ----------
    role
        What the file is: ``"net"``, ``"node"``, ``"flow"`` or ``"trips"``.
    path
        Path inside the repository, ``/``-separated (``"SiouxFalls/SiouxFalls_net.tntp"``).
    sha256
        Hex SHA-256 of the file at :data:`PINNED_COMMIT`.
    """

    role: str
    path: str
    sha256: str


@dataclass(frozen=True)
class Dataset:
    """A network of the catalogue and its pinned files.

    Parameters
    ----------
    name
        Canonical name (``"sioux-falls"``).
    title
        Human-readable title.
    files
        The pinned files, one per role.
    description
        What the network is and its units.
    citation
        How to cite the data.
    aliases
        Other accepted names (matched case-insensitively, ignoring ``-``, ``_`` and spaces).
    n_nodes, n_links, n_zones
        Nodes of the network as read (without a node file: the nodes links touch), links,
        and zones (``<NUMBER OF ZONES>``); tests/test_datasets.py checks them against the files.
    coordinates
        What the node coordinates are (system and unit, as far as the files say), or ""
        without a node file.
    """

    name: str
    title: str
    files: tuple[DataFile, ...]
    description: str = ""
    citation: str = _REPOSITORY_CITATION
    aliases: tuple[str, ...] = ()
    n_nodes: int | None = None
    n_links: int | None = None
    n_zones: int | None = None
    coordinates: str = ""

    @property
    def roles(self) -> tuple[str, ...]:
        """The roles of the files, in catalogue order."""
        return tuple(f.role for f in self.files)

    @property
    def has_flows(self) -> bool:
        """A best-known flow file (the nominal-flow rules ``best-known-flow``, ``flow-capacity-ratio``)."""
        return "flow" in self.roles

    @property
    def has_trips(self) -> bool:
        """A trip table (nominal flows by ``user-equilibrium``)."""
        return "trips" in self.roles

    @property
    def has_coordinates(self) -> bool:
        """A node file with coordinates (edge lengths from coordinates, drone distances)."""
        return "node" in self.roles

    def file(self, role: str) -> DataFile:
        """The file of ``role`` (InputError listing the roles if there is none)."""
        for f in self.files:
            if f.role == role:
                return f
        raise InputError(f"dataset {self.name!r} has no file with role {role!r} (expected one of {', '.join(self.roles)})")


def _ds(name: str, title: str, folder: str, files: dict[str, tuple[str, str]], description: str,
        citation: str, aliases: tuple[str, ...], counts: tuple[int, int, int], coordinates: str) -> Dataset:
    return Dataset(
        name=name,
        title=title,
        files=tuple(DataFile(role, f"{folder}/{fn}", sha) for role, (fn, sha) in files.items()),
        description=description,
        citation=citation,
        aliases=aliases,
        n_nodes=counts[0],
        n_links=counts[1],
        n_zones=counts[2],
        coordinates=coordinates,
    )


# The pins: SHA-256 of each file at PINNED_COMMIT (the repository's SHA256SUMS).
_DATASETS = (
    _ds(
        "sioux-falls", "Sioux Falls, South Dakota", "SiouxFalls",
        {
            "net": ("SiouxFalls_net.tntp", "ace99b24cec69c273ff0cf3d6d074110177f0cc0ae24b0c7a9f4f4cb5e27635c"),
            "node": ("SiouxFalls_node.tntp", "91c0b954dcfc6f6f08f48de1ce9d245261f5188a33aef76acf3ce1fff0809969"),
            "flow": ("SiouxFalls_flow.tntp", "5d0b83a22ecc3ce79dabb2b2972162b78c5eda571dcb5b3687429d8397654fee"),
            "trips": ("SiouxFalls_trips.tntp", "56f9566857f3f66730fd5c4232258d7ee3ac2931a476526331afd062f4958de7"),
        },
        "24 nodes, 76 links, 24 zones (first thru node 1). The length column is not a distance "
        "(it equals the free-flow time); node coordinates are lon/lat degrees.",
        _REPOSITORY_CITATION + " Original network: LeBlanc, Morlok and Pierskalla (1975), "
        "Transportation Research 9, 309-318.",
        ("SiouxFalls", "sioux_falls", "siouxfalls"),
        (24, 76, 24), "lon/lat degrees",
    ),
    _ds(
        "anaheim", "Anaheim, California", "Anaheim",
        {
            "net": ("Anaheim_net.tntp", "99933b415e9500b13907829c37a43cfa9141714fad5af279081e28e5f9356f9a"),
            "node": ("anaheim_nodes.geojson", "09467725693e40b1aad64dbb27520c78967271cf0000bce01eb607b0dda63161"),
            "flow": ("Anaheim_flow.tntp", "eecd21c2a908b6a1c6729045ea260e96df1de026f05281d341fc281f2552cebe"),
            "trips": ("Anaheim_trips.tntp", "906893854cd0db4479c0b5f07678ce5616fa8e42e2b997f918c378309c66a94e"),
        },
        "416 nodes, 914 links, 38 zones (first thru node 39). Lengths in feet; node "
        "coordinates (GeoJSON) are lon/lat degrees.",
        _REPOSITORY_CITATION,
        ("Anaheim",),
        (416, 914, 38), "lon/lat degrees (GeoJSON)",
    ),
    _ds(
        "chicago-sketch", "Chicago sketch network", "Chicago-Sketch",
        {
            "net": ("ChicagoSketch_net.tntp", "4396bff6101cb5ad3edaf0eb5b9aec051055cb7f0d85be907d24b43f98bf0027"),
            "node": ("ChicagoSketch_node.tntp", "21e7f3a0f033ad731ba9e7424607fcddea105c0fb3571410307839d3972393f1"),
            "flow": ("ChicagoSketch_flow.tntp", "068ee541d0e4d06e1e829bebc629ecf18c0f1eaf3b8239aff82de7ac3631370b"),
            "trips": ("ChicagoSketch_trips.tntp", "efe68abffc4af09e344cf1e175cfc048c08f4cd8f1f5454f74371b40e8245edc"),
        },
        "933 nodes, 2950 links, 387 zones (first thru node 1). Lengths in miles; node "
        "coordinates in Illinois State Plane feet.",
        _REPOSITORY_CITATION,
        ("Chicago-Sketch", "ChicagoSketch", "chicago_sketch"),
        (933, 2950, 387), "planar, Illinois State Plane (ft)",
    ),
    _ds(
        "chicago-regional", "Chicago regional network", "chicago-regional",
        {
            "net": ("ChicagoRegional_net.tntp", "5134323ddb0a664d0265e45226250a55c6ce45055f7b4dd85638a7a1847bb0c2"),
            "node": ("ChicagoRegional_node.tntp", "b993d56798822d3efe81db302d5b424274f63ac796c5a5ece0b445e5af13bbfe"),
            "flow": ("ChicagoRegional_flow.tntp", "b4cbc629a5796fdb93af7ff59c8bf06abd6dea256ae82cfc0e96a277c5f6e15e"),
        },
        "12,982 nodes, 39,018 links, 1790 zones (first thru node 1791). Lengths in miles; "
        "node coordinates in Illinois State Plane feet.",
        _REPOSITORY_CITATION,
        ("ChicagoRegional", "Chicago-Regional", "chicago_regional"),
        (12982, 39018, 1790), "planar, Illinois State Plane (ft)",
    ),
    _ds(
        "berlin-friedrichshain", "Berlin Friedrichshain (centre)", "Berlin-Friedrichshain",
        {
            "net": ("friedrichshain-center_net.tntp", "dd195025dbaff8ef749201fa128f797fbe6ac833a75b9225018d2402961f175f"),
            "node": ("friedrichshain-center_node.tntp", "a16290623325c5a2ece08322273e2ff32f2ef22aa5b066625784ab770efe52e1"),
            "trips": ("friedrichshain-center_trips.tntp", "015fabbe78cd274a698e478b56ce72e1b7cfd48b0dab8e248ca8e529b4220474"),
        },
        "224 nodes, 523 links, 23 zones (first thru node 24). Planar node coordinates (unit "
        "unstated); no best-known flows (a trip table instead).",
        _REPOSITORY_CITATION,
        ("Berlin-Friedrichshain", "friedrichshain", "berlin_friedrichshain"),
        (224, 523, 23), "planar, unit unstated",
    ),
    _ds(
        "winnipeg", "Winnipeg, Manitoba", "Winnipeg",
        {
            "net": ("Winnipeg_net.tntp", "b7958f3a25f3d80890b2a4d5c534dc0820d1b4c8e8debb8ddbb5f9eb6f0fb593"),
            "flow": ("Winnipeg_flow.tntp", "6656dd38647f00879c31eeda533df8f34007e82cbbec03421457dfde2bae81a5"),
            "trips": ("Winnipeg_trips.tntp", "b5b8b08ca486b6213227401695fd8066db98821696513d512ddc4d9220d7397b"),
        },
        "1,052 nodes in the header (1,040 on links), 2,836 links, 147 zones (first thru node 148). "
        "No node file: no coordinates (drones need drone distances from elsewhere).",
        _REPOSITORY_CITATION,
        ("Winnipeg",),
        (1040, 2836, 147), "",
    ),
)

#: Canonical name -> :class:`Dataset`.
CATALOGUE: Mapping[str, Dataset] = MappingProxyType({d.name: d for d in _DATASETS})


def _norm(name: str) -> str:
    return "".join(ch for ch in name.lower() if ch.isalnum())


_ALIASES: Mapping[str, str] = MappingProxyType(
    {_norm(alias): d.name for d in _DATASETS for alias in (d.name, *d.aliases, d.files[0].path.split("/")[0])}
)


def list_datasets() -> list[Dataset]:
    """All datasets of the catalogue, in catalogue order."""
    return list(CATALOGUE.values())


def get_dataset(name: str | Dataset) -> Dataset:
    """The dataset called ``name`` (case-insensitive; ``-``, ``_`` and spaces ignored).

    Raises
    ------
    InputError
        If there is no such dataset; the message lists the known names.
    """
    if isinstance(name, Dataset):
        return name
    key = _ALIASES.get(_norm(str(name)))
    if key is None:
        raise InputError(f"unknown dataset {name!r} (expected one of {', '.join(CATALOGUE)})")
    return CATALOGUE[key]


def sha256_file(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of a file, read in chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(_CHUNK), b""):
            h.update(chunk)
    return h.hexdigest()


def _verify(path: Path, data_file: DataFile, origin: str) -> None:
    try:
        actual = sha256_file(path)
    except OSError as err:
        raise DataError(f"{path}: cannot read {data_file.path} ({origin}): {err.strerror or err}") from err
    if actual != data_file.sha256:
        raise DataError(
            f"{path}: SHA-256 mismatch for {data_file.path} ({origin}): got {actual}, "
            f"expected {data_file.sha256} (pinned at commit {PINNED_COMMIT})"
        )


def _cache_root(cache_dir: str | os.PathLike[str] | None) -> Path:
    if cache_dir is not None:
        root = Path(cache_dir)
    elif os.environ.get(ENV_CACHE):
        root = Path(os.environ[ENV_CACHE])
    else:
        import platformdirs  # imported here: only needed when no cache folder is given

        root = Path(platformdirs.user_cache_dir("bimodal"))
    return root.expanduser() / "networks" / PINNED_COMMIT


def resolve_file(
    name: str | Dataset,
    role: str,
    *,
    data_dir: str | os.PathLike[str] | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    download: bool = True,
    base_url: str | None = None,
    timeout: float = DOWNLOAD_TIMEOUT_S,
) -> Path:
    """Local path of one verified file of a dataset, downloading it if needed.

    Parameters
    ----------
    name
        Dataset name (see :func:`get_dataset`).
    role
        File role: ``"net"``, ``"node"``, ``"flow"`` (``"trips"`` for Sioux Falls).
    data_dir
        A folder laid out like the repository; default: ``BIMODAL_DATA``. When set, the
        file must be there (no fallback to the cache).
    cache_dir
        Cache root; default ``BIMODAL_CACHE``, else the platform's user cache folder.
        Files live under ``<cache_dir>/networks/<commit>/``.
    download
        Download into the cache if the file is not cached.
    base_url
        Where to download from; default ``BIMODAL_DATA_URL``, else :data:`DEFAULT_BASE_URL`.
    timeout
        Network timeout in seconds.

    Returns
    -------
    Path
        A file whose SHA-256 matches the pin.

    Raises
    ------
    InputError
        Unknown dataset or role.
    DataError
        The file is missing from ``data_dir``/``BIMODAL_DATA``, a hash does not match, or
        the download failed (the message says how to set ``BIMODAL_DATA``).
    """
    ds = get_dataset(name)
    data_file = ds.file(role)
    rel = Path(*data_file.path.split("/"))

    folder, origin = (data_dir, "data_dir") if data_dir is not None else (os.environ.get(ENV_DATA) or None, ENV_DATA)
    if folder is not None:
        path = Path(folder).expanduser() / rel
        if not path.is_file():
            raise DataError(
                f"{path}: not found ({origin}={folder}); expected a folder laid out like the "
                f"TransportationNetworks repository with {data_file.path}"
            )
        _verify(path, data_file, f"from {origin}")
        return path

    target = _cache_root(cache_dir) / rel
    if target.is_file():
        try:
            cached_ok = sha256_file(target) == data_file.sha256
        except OSError as err:
            raise DataError(f"{target}: cannot read the cached {data_file.path}: {err.strerror or err}") from err
        if cached_ok:
            return target
        if not download:
            _verify(target, data_file, "in the cache")
        target.unlink()  # a corrupt cache entry: replace it with a fresh download
    if not download:
        raise DataError(f"{data_file.path} of dataset {ds.name!r} is not in the cache {target.parent} "
                        f"and downloads are off; {_HINT}")
    url_base = base_url if base_url is not None else (os.environ.get(ENV_URL) or DEFAULT_BASE_URL)
    _download(url_base.rstrip("/") + "/" + urllib.parse.quote(data_file.path), target, data_file, timeout)
    return target


def _download(url: str, target: Path, data_file: DataFile, timeout: float) -> None:
    """Stream ``url`` into a temporary file next to ``target``, verify it, then rename it into place.

    The file is written through :func:`bimodal.fileio.atomic_output`: it gets the user's
    umask (``0o666 & ~umask``), a failed or interrupted download leaves nothing, and the
    temporary file of a process killed mid-download is removed by the next download of
    the same file.
    """
    created = _make_dirs(target.parent)
    ok = False
    try:
        try:
            with atomic_output(target, parameter="cache_dir") as tmp:
                _stream(url, tmp, data_file, timeout)
        except InputError as err:  # the cache folder cannot be written
            cause = err.__cause__
            reason = (cause.strerror or cause) if isinstance(cause, OSError) else str(err).partition(": ")[2]
            raise DataError(f"{target.parent}: cannot write to the cache folder ({reason}); {_HINT}") from err
        ok = True
    finally:
        if not ok:
            for d in reversed(created):  # leave no empty folders behind after a failure
                try:
                    d.rmdir()
                except OSError:
                    break


def _stream(url: str, path: Path, data_file: DataFile, timeout: float) -> None:
    """Download ``url`` into ``path``; raise DataError unless it has the pinned SHA-256."""
    h = hashlib.sha256()
    try:
        with open(path, "wb") as out, urllib.request.urlopen(url, timeout=timeout) as resp:
            total = int(resp.headers.get("Content-Length") or 0) or None
            with _progress(data_file.path, total) as advance:
                for chunk in iter(lambda: resp.read(_CHUNK), b""):
                    out.write(chunk)
                    h.update(chunk)
                    advance(len(chunk))
    except (urllib.error.URLError, http.client.HTTPException, socket.timeout, OSError, ValueError) as err:
        reason = err if isinstance(err, urllib.error.HTTPError) else (getattr(err, "reason", None) or err)
        raise DataError(f"download of {url} failed ({reason}); {_HINT}") from err
    actual = h.hexdigest()
    if actual != data_file.sha256:
        raise DataError(
            f"{url}: SHA-256 mismatch for {data_file.path} (download refused): got {actual}, "
            f"expected {data_file.sha256} (pinned at commit {PINNED_COMMIT})"
        )


def _make_dirs(folder: Path) -> list[Path]:
    """``mkdir -p`` that returns the folders it created, outermost first."""
    missing: list[Path] = []
    p = folder
    while not p.exists():
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise DataError(f"{folder}: cannot create the cache folder ({err.strerror or err}); {_HINT}") from err
    return list(reversed(missing))


class _progress:
    """Context manager yielding ``advance(n)``: a rich progress bar if stderr is a TTY."""

    def __init__(self, label: str, total: int | None) -> None:
        self.label, self.total, self._bar = label, total, None

    def __enter__(self):
        if not (hasattr(sys.stderr, "isatty") and sys.stderr.isatty()):
            return lambda n: None
        from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TransferSpeedColumn

        self._bar = Progress(TextColumn("{task.description}"), BarColumn(), DownloadColumn(),
                             TransferSpeedColumn(), transient=True)
        self._bar.__enter__()
        task = self._bar.add_task(f"downloading {self.label}", total=self.total)
        return lambda n: self._bar.advance(task, n)

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)


def fetch(
    name: str | Dataset,
    *,
    data_dir: str | os.PathLike[str] | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    download: bool = True,
    base_url: str | None = None,
    timeout: float = DOWNLOAD_TIMEOUT_S,
) -> dict[str, Path]:
    """Resolve every file of a dataset (see :func:`resolve_file`); role -> path."""
    ds = get_dataset(name)
    return {
        f.role: resolve_file(ds, f.role, data_dir=data_dir, cache_dir=cache_dir, download=download,
                             base_url=base_url, timeout=timeout)
        for f in ds.files
    }


def load_dataset(
    name: str | Dataset,
    *,
    data_dir: str | os.PathLike[str] | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    download: bool = True,
    base_url: str | None = None,
    timeout: float = DOWNLOAD_TIMEOUT_S,
) -> TntpNetwork:
    """Resolve a dataset's net, node and flow files and read them with :func:`load_tntp`."""
    ds = get_dataset(name)
    kw = dict(data_dir=data_dir, cache_dir=cache_dir, download=download, base_url=base_url, timeout=timeout)
    paths = {role: resolve_file(ds, role, **kw) for role in ("net", "node", "flow") if role in ds.roles}
    return load_tntp(paths["net"], nodes=paths.get("node"), flows=paths.get("flow"), name=ds.name)
