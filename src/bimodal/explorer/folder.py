"""``bimodal explore --root DIR``: the scenarios and plans under one folder, chosen on the page.

:class:`ServedFolder` is the only way from a request to a file: it lists the scenario TOML
and plan JSON files under the folder (regular files, not in hidden folders, at most
:data:`MAX_FILES` of them, each at most :data:`MAX_FILE_BYTES`) and resolves a name from the
page only if it is one of them: a relative path with no ``..``, no absolute path, no
backslash or NUL, whose real path (symbolic links followed) lies inside the folder. Anything
else is refused with :class:`~bimodal.errors.InputError` before a file is opened.

:class:`FolderApp` is the application: the page of ``/?file=NAME`` is the explorer of that
file (one :class:`~.app.ExplorerApp` per file, built on first use, its first plan solved
once), with a selector of the folder's files on top; a refused or unreadable name gives a
page with the refusal and the selector only. Files a scenario names (payload shares, zones)
are read as the scenario says: they are the folder owner's, not the page's, choice.
"""

from __future__ import annotations

import logging
import os
import threading
from collections import deque
from pathlib import Path, PurePosixPath

from ..errors import BimodalError, InputError
from .app import ExplorerApp

__all__ = ["ServedFolder", "FolderApp", "MAX_FILES", "MAX_FILE_BYTES", "MAX_NAME_CHARS"]

#: At most this many files are listed (the first, in sorted order).
MAX_FILES = 500
#: A file larger than this is neither listed nor opened.
MAX_FILE_BYTES = 256 * 1024 * 1024
#: A requested name longer than this is refused unread.
MAX_NAME_CHARS = 512
SUFFIXES = (".toml", ".json")
#: At most this many files' explorers (scenario, model, plan cache) are kept at once.
MAX_APPS = 8

log = logging.getLogger(__name__)


class ServedFolder:
    """The files under ``root`` that the page may open (see the module docstring).

    Raises
    ------
    InputError
        ``root`` is not a folder (``parameter="root"``).
    """

    def __init__(self, root: str | Path) -> None:
        r = Path(root)
        if not r.is_dir():
            raise InputError(f"root is {str(root)!r}, not a folder", parameter="root", value=str(root))
        self.root = r.resolve()

    def files(self) -> list[str]:
        """The servable files, as sorted relative POSIX names."""
        out: list[str] = []
        for here, dirs, names in os.walk(self.root, followlinks=False):
            dirs[:] = sorted(d for d in dirs if not d.startswith("."))
            for n in sorted(names):
                if n.startswith(".") or not n.endswith(SUFFIXES):
                    continue
                rel = (Path(here) / n).relative_to(self.root).as_posix()
                try:
                    self.resolve(rel)
                except InputError:
                    continue
                out.append(rel)
        out.sort()
        return out[:MAX_FILES]

    def resolve(self, name: str) -> Path:
        """The real path of ``name`` (relative to the folder), or InputError (``parameter="file"``)
        if it is not a servable file inside it."""
        def refuse(why: str) -> InputError:
            shown = name if len(name) <= 80 else name[:77] + "..."
            return InputError(f"file {shown!r} refused: {why}", parameter="file")

        if not isinstance(name, str) or not name:
            raise refuse("no file named")
        if len(name) > MAX_NAME_CHARS:
            raise refuse(f"a name of {len(name)} characters (at most {MAX_NAME_CHARS})")
        if "\x00" in name or "\\" in name:
            raise refuse("a NUL or backslash in the name")
        p = PurePosixPath(name)
        if p.is_absolute() or name.startswith("~"):
            raise refuse("an absolute path; names are relative to the served folder")
        if any(part == ".." for part in p.parts):
            raise refuse("'..' in the name; only files inside the served folder are served")
        if any(part.startswith(".") for part in p.parts):
            raise refuse("a hidden file or folder")
        if p.suffix not in SUFFIXES:
            raise refuse("not a scenario (.toml) or plan (.json) file")
        real = (self.root / Path(*p.parts)).resolve()
        if not real.is_relative_to(self.root):
            raise refuse("it leads outside the served folder (a symbolic link)")
        if not real.is_file():
            raise refuse("no such file in the served folder")
        size = real.stat().st_size
        if size > MAX_FILE_BYTES:
            raise refuse(f"{size:,} bytes (at most {MAX_FILE_BYTES:,})")
        return real


class FolderApp:
    """The explorer of the files under a folder (see the module docstring). Sessions of every
    file share :attr:`sessions` (the download route looks tokens up there)."""

    def __init__(self, folder: ServedFolder, *, data_dir: str | Path | None = None,
                 latency_model: str | Path | None = None, build=None, **app_options) -> None:
        from .server import build_app, load_target

        self.folder = folder
        self.data_dir, self.latency_model = data_dir, latency_model
        self.app_options = app_options
        def build_one(_name: str, path: Path) -> ExplorerApp:
            tgt = load_target(path, data_dir=data_dir,
                              latency_model=None if str(path).endswith(".json") else latency_model)
            opts = dict(app_options)
            if tgt.scenario.coord_system != "lonlat" or tgt.scenario.network.xy is None:
                opts.pop("tiles", None)   # a base map where the network is in lon/lat only
            return build_app(tgt, **opts)

        self._build = build or build_one
        self.sessions: dict = {}
        self.apps: dict[str, ExplorerApp] = {}
        self.refusals: deque[str] = deque(maxlen=50)   # the last refusals' messages (also logged)
        self._lock = threading.Lock()

    def app_for(self, name: str) -> ExplorerApp:
        """The explorer of file ``name`` (built once). InputError if refused; BimodalError if it
        has no plan."""
        path = self.folder.resolve(name)
        with self._lock:
            app = self.apps.get(name)
            if app is None:
                app = self._build(name, path)
                app.sessions = self.sessions
                self.apps[name] = app
                while len(self.apps) > MAX_APPS:  # the oldest file's app goes (its open pages keep theirs)
                    self.apps.pop(next(iter(self.apps)))
            return app

    def make_document(self, doc) -> None:
        """Bokeh's application function: the page of ``?file=NAME`` (default: the first file)."""
        from bokeh.layouts import column
        from bokeh.models import CustomJS, Div, Select

        files = self.folder.files()
        args = {}
        ctx = getattr(doc, "session_context", None)
        if ctx is not None and getattr(ctx, "request", None) is not None:
            args = ctx.request.arguments or {}
        raw = args.get("file", [b""])
        name = raw[0].decode("utf-8", "replace") if raw and isinstance(raw[0], bytes) else (raw[0] if raw else "")
        if not name and files:
            name = files[0]
        select = Select(title=f"file under {self.folder.root.name}/", options=files,
                        value=name if name in files else "", name="file", width=360)
        # choosing a file opens its page (a new session): the name goes in the query, the server checks it
        select.js_on_change("value", CustomJS(code="window.location.search = '?file=' + "
                                                   "encodeURIComponent(cb_obj.value);"))
        try:
            if not files and not name:
                raise InputError(f"no scenario (.toml) or plan (.json) files under {self.folder.root}",
                                 parameter="root")
            app = self.app_for(name)
        except BimodalError as err:
            text = " ".join(str(err).split())
            self.refusals.append(text)
            log.warning("bimodal explore: %s", text)
            msg = Div(text=_escape(text), name="message", width=600,
                      styles={"color": "#b00020", "font-weight": "bold"})
            doc.add_root(column(select, msg))
            doc.title = "bimodal explore: refused"
            return
        view = app.make_document(doc)
        if view is not None:  # (None: too many pages open; the page says so)
            view.controls.children = [select] + list(view.controls.children)


def _escape(text: str) -> str:
    import html

    return html.escape(text)
