"""The explorer's web server: Bokeh's (tornado) server with one application and a download route.

Safe by default: it binds 127.0.0.1 unless told otherwise, serves only the scenario (or
plan) it was started with (nothing on the page names a file; with ``--root`` the files
:class:`~.folder.ServedFolder` lists, nothing else), takes websocket messages of at most
:data:`MAX_MESSAGE_BYTES` and request bodies of at most 64 KiB, and each solve is stopped
after the time limit (and its process killed past the wall limit). Bokeh
serves its own JavaScript from the installed package (``/static/``): no CDN is used.
"""

from __future__ import annotations

import asyncio
import re
import socket
import threading
from dataclasses import dataclass
from pathlib import Path

from ..errors import InfeasibleError, InputError
from ..latency import LatencyModel, default_latency_model
from ..results import Plan
from ..scenario import Scenario, load_scenario
from .app import ExplorerApp
from .downloads import DOWNLOADS, download_bytes, download_name
from .session import SOLVE_TIME_LIMIT_S, Outcome, PlanCache, Settings
from .tiles import reachable, tile_spec
from .views import geometry
from .worker import start_fork_server

__all__ = ["load_target", "build_app", "ExplorerServer", "free_port", "MAX_MESSAGE_BYTES"]

MAX_MESSAGE_BYTES = 4 * 1024 * 1024
_TOKEN = re.compile(r"^[A-Za-z0-9_-]{10,64}$")


@dataclass(frozen=True)
class Target:
    """What the explorer was started on."""

    scenario: Scenario
    model: LatencyModel
    plan: Plan | None        # a plan read from PLAN.json, shown first


def load_target(target: str | Path | None, *, data_dir: str | Path | None = None,
                latency_model: str | Path | None = None) -> Target:
    """A built-in scenario name, a scenario TOML file, or a plan JSON (``Plan.write``)."""
    t = "example" if target is None else str(target)
    if t.endswith(".json"):
        if latency_model is not None:
            raise InputError(f"{t}: a plan carries its own latency model; drop latency_model",
                             parameter="latency_model")
        p = Plan.read(t, data_dir=data_dir)
        return Target(p.scenario, p.latency_model, p)
    sc = load_scenario(t, data_dir=data_dir)
    model = default_latency_model() if latency_model is None else LatencyModel.load(latency_model)
    return Target(sc, model, None)


RENDERERS = ("canvas", "webgl")


def build_app(target: Target, *, solver: str = "auto", time_limit_s: float = SOLVE_TIME_LIMIT_S,
              curve: bool = True, render: str = "canvas", tiles: bool | str | None = None,
              check_tiles: bool = True) -> ExplorerApp:
    """The application with its first plan solved (and cached), so every page opens at once.

    ``render`` is how the browser draws the map: ``"canvas"`` (2D canvas, the default: fast
    everywhere, also where WebGL is emulated in software) or ``"webgl"`` (for a browser with
    a GPU). ``tiles`` asks for a base map (:func:`.tiles.tile_spec`: True for OpenStreetMap,
    a provider name or a URL template; lon/lat networks only); with ``check_tiles`` it is
    dropped, and :attr:`ExplorerApp.tiles_note` says so, when the tile server does not
    answer (offline).

    Raises
    ------
    BimodalError
        The scenario's own settings have no plan (the message says why); ``tiles`` for a
        network not in lon/lat, or an unknown provider.
    """
    if render not in RENDERERS:
        raise InputError(f"render is {render!r}, expected one of {', '.join(RENDERERS)}", parameter="render",
                         value=render)
    spec = tile_spec(tiles)
    note = ""
    if spec is not None:
        geometry(target.scenario, mercator=True)  # refuses a network not in lon/lat, before the solve
        if check_tiles and not reachable(spec):
            note = f"no base map: {spec.host} did not answer (offline?)"
            spec = None
    cache = PlanCache()
    if target.plan is not None:
        initial = Settings.of_plan(target.plan)
        cache.put(("plan", initial), target.plan)
    else:
        initial = Settings.of_scenario(target.scenario)
    app = ExplorerApp(target.scenario, target.model, initial, solver=solver, time_limit_s=time_limit_s, cache=cache,
                      curve=curve, render=render, tiles=spec, tiles_note=note)
    s = app.new_session(isolate=False, curve=False)
    try:
        first: Outcome = s.solve_now(initial)
    finally:
        s.close()
    if first.plan is None:
        raise InfeasibleError(f"the first settings have no plan: {first.error}")
    app.first_plan = first.plan
    if app.isolate:
        start_fork_server()
    return app


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _download_handler(app: ExplorerApp):
    from tornado.web import HTTPError, RequestHandler

    class DownloadHandler(RequestHandler):
        """GET /download/<session token>/<plan.json|edges.csv|plan.png>: the session's current plan."""

        async def get(self, token: str, kind: str) -> None:
            view = app.sessions.get(token) if _TOKEN.match(token) else None
            if view is None or kind not in DOWNLOADS or kind not in dict(view.kinds):
                raise HTTPError(404)
            p = view.plan
            loop = asyncio.get_running_loop()
            try:
                data = await loop.run_in_executor(None, download_bytes, p, kind)
            except KeyError:
                raise HTTPError(404) from None
            self.set_header("Content-Type", DOWNLOADS[kind][1])
            self.set_header("Content-Disposition", f'attachment; filename="{download_name(p, kind)}"')
            self.set_header("Cache-Control", "no-store")
            self.write(data)

    return DownloadHandler


class ExplorerServer:
    """Bokeh's server around an :class:`ExplorerApp` on ``host:port``.

    :meth:`run` serves in this thread until interrupted; :meth:`start_in_thread` serves from
    a background thread (for tests) until :meth:`stop`.
    """

    def __init__(self, app: ExplorerApp, *, host: str = "127.0.0.1", port: int = 5006) -> None:
        self.app, self.host, self.port = app, host, int(port)
        self._server = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None

    @property
    def url(self) -> str:
        h = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{h}:{self.port}/"

    def _origins(self) -> list[str]:
        if self.host in ("0.0.0.0", "::", ""):
            return ["*"]
        names = {self.host, "127.0.0.1", "localhost"} if self.host in ("127.0.0.1", "localhost") else {self.host}
        return [f"{n}:{self.port}" for n in sorted(names)]

    def _make(self):
        from bokeh.application import Application
        from bokeh.application.handlers.function import FunctionHandler
        from bokeh.server.server import Server

        return Server(
            {"/": Application(FunctionHandler(self.app.make_document))},
            address=self.host, port=self.port, allow_websocket_origin=self._origins(), num_procs=1,
            websocket_max_message_size=MAX_MESSAGE_BYTES, http_server_kwargs={"max_body_size": 64 * 1024},
            extra_patterns=[(r"/download/([^/]+)/([^/]+)", _download_handler(self.app))],
            keep_alive_milliseconds=10000, check_unused_sessions_milliseconds=5000,
            unused_session_lifetime_milliseconds=15000,
        )

    def bind(self) -> "ExplorerServer":
        """Listen on ``host:port`` (port 0: a free one, then :attr:`port` says which).

        Raises
        ------
        InputError
            The address cannot be bound (in use, not this machine's).
        """
        if self.port == 0:
            self.port = free_port(self.host)
        try:
            self._server = self._make()
        except OSError as err:
            raise InputError(f"cannot listen on {self.host}:{self.port} ({err.strerror or err})", parameter="port",
                             value=self.port) from err
        return self

    def run(self) -> None:
        """Serve in this thread until interrupted (binds first if :meth:`bind` was not called)."""
        if self._server is None:
            self.bind()
        self._server.start()
        try:
            self._server.io_loop.start()
        finally:
            self._server.stop()

    def start_in_thread(self, timeout: float = 30.0) -> "ExplorerServer":
        def target():
            asyncio.set_event_loop(asyncio.new_event_loop())
            try:
                if self._server is None:
                    self.bind()
                self._server.start()
            except BaseException as err:  # noqa: BLE001 - reported to the caller
                self._error = err
                self._ready.set()
                return
            self._ready.set()
            self._server.io_loop.start()

        self._thread = threading.Thread(target=target, name="bimodal-explorer-server", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise RuntimeError("explorer server did not start")
        if self._error is not None:
            raise self._error
        return self

    def stop(self) -> None:
        srv = self._server
        if srv is None:
            return
        loop = srv.io_loop

        def halt():
            srv.stop()
            loop.stop()

        loop.add_callback(halt)
        if self._thread is not None:
            self._thread.join(10)
        for v in list(self.app.sessions.values()):
            v.session.close()
