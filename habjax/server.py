"""A drop-in Tawhiri API served by habjax (FastAPI + uvicorn) that batches requests.

Endpoints (Tawhiri 0.2.0 ``tawhiri/api.py`` and the SondeHub fork the live clients use;
formats in :mod:`habjax.server_tawhiri`):

* ``GET /api/v1/``: one prediction: ``standard_profile``, ``float_profile`` or
  ``reverse_profile``; ``format=json|csv|kml``; a launch at any altitude up to 60 km
  (Tawhiri's conventions for a flight already in the air: ``burst_altitude =
  launch_altitude + 0.05`` is a descent from the launch point, ``+ 1`` with
  ``ascent_rate=0.1`` too, ``burst = altitude + 200`` an abort). The flight lands on
  the ground: the terrain when configured, else 0 m, whatever the launch altitude; an
  omitted ``launch_altitude`` is the terrain height (0 m without terrain). Extensions:
  ``members=N`` (+ ``seed``) adds an ``ensemble`` GeoJSON; ``ground_altitude`` [m].
* ``POST /api/v1/batch``: a JSON list of such requests (objects of the same
  parameters); a list of responses (or of per-item errors) in the same order.
* ``GET /api/ruaumoko/?latitude&longitude``: ground height [m] (0 without terrain).
* ``GET /api/datasetcheck``: the served wind dataset's time.
* ``GET /api/info``: what this server serves (winds, limits, counters).
* ``GET /``: the launch-planning page and its ``/web/`` endpoints (:mod:`habjax.web`).

Errors are Tawhiri's ``{"error": {"type", "description"}, "metadata"}``: 400
``RequestException`` (a parameter, with Tawhiri's wording, or outside the winds), 404
``InvalidDatasetException``, 413 (body too large), 500 ``PredictionException``, and
under overload 503 ``ServerBusyException`` (queue full, with ``Retry-After``) or 503
``TimeoutException`` (the request's time budget ran out).

How it runs: every deterministic request becomes a row of runtime values; a batcher
thread collects the rows that arrive within ``window_s`` (a few ms) and flies them as
one vmapped call (:class:`habjax.server_engine.BatchEngine`, one program per profile and
batch size, all compiled at start-up, none after). Limits: at most ``max_pending``
rows queued or running, ``max_batch_items`` per batch call, ``max_members`` per
ensemble request (ensembles run one at a time, at most ``max_ensembles_waiting``
waiting), a ``request_timeout_s`` budget per request (``ensemble_timeout_s`` for
ensembles: the first ensemble of each size class, powers of two up to the chunk size,
compiles in its own thread, never blocking the batched requests), idle or half-sent
connections closed after ``idle_timeout_s``. ``/docs``, ``/redoc`` and ``/openapi.json`` are not
served unless ``docs=True`` (``habjax serve --docs``): the API is Tawhiri's, documented
in the README, and a public predictor needs no schema browser.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import socket
import threading
import time
from collections.abc import Awaitable, Callable, Mapping, Sequence
from contextlib import asynccontextmanager
from typing import Any
from urllib.parse import parse_qsl

import orjson
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from habjax.server_core import Batcher, ServerLimits, ServerState, busy, metadata
from habjax.server_engine import FlightOut, FlightRow
from habjax.server_http import uvicorn_kwargs
from habjax.server_json import dumps
from habjax.server_tawhiri import (
    APIError,
    filename,
    format_csv,
    format_kml,
    parse_request,
    request_error,
)
from habjax.winds.base import WindField

__all__ = [
    "APIError",
    "Batcher",
    "parse_request",
    "create_app",
    "serve",
    "ServerThread",
    "ServerLimits",
]

log = logging.getLogger("habjax.server")

_JSON_TYPE = (b"content-type", b"application/json")
_CORS = [(b"access-control-allow-origin", b"*")]

#: (status, headers, body) of an HTTP answer.
Answer = tuple[int, list[tuple[bytes, bytes]], bytes]


def _json(doc: Any, status: int = 200) -> Answer:
    return status, [_JSON_TYPE], dumps(doc)


def _error(err: APIError, start: float) -> Answer:
    doc = {"error": {"type": err.type, "description": err.description}, "metadata": metadata(start)}
    status, headers, body = _json(doc, err.status)
    headers += [(k.lower().encode(), v.encode()) for k, v in err.headers.items()]
    return status, headers, body


def _render(doc: dict[str, Any], fmt: str) -> Answer:
    if fmt in ("csv", "kml"):
        text = format_csv(doc) if fmt == "csv" else format_kml(doc)
        kind = b"text/csv" if fmt == "csv" else b"application/vnd.google-earth.kml+xml"
        disp = f'attachment; filename="{filename(doc, fmt)}"'.encode()
        return 200, [(b"content-type", kind), (b"content-disposition", disp)], text.encode()
    return _json(doc)


def _query(scope: Mapping[str, Any]) -> dict[str, str]:
    """The query string's parameters (the first of repeated ones, as Flask's ``args``)."""
    out: dict[str, str] = {}
    for k, v in parse_qsl(scope["query_string"].decode("latin-1"), keep_blank_values=True):
        out.setdefault(k, v)
    return out


class _Handlers:
    """The prediction endpoints as plain coroutines returning an :data:`Answer`."""

    def __init__(self, srv: ServerState):
        self.srv = srv
        self.limits = srv.limits

    async def fly(self, rows: list[FlightRow]) -> list[FlightOut]:
        assert self.srv.batcher is not None, "server not started"
        fut = self.srv.batcher.submit(rows)
        budget = self.limits.request_timeout_s
        timer = asyncio.get_running_loop().call_later(budget, _expire, fut, budget)
        try:
            return await fut
        finally:
            timer.cancel()

    async def unbatched(self, work: Callable[[], Any]) -> Any:
        """Run ``work`` (ensembles, learned vehicles) in a worker thread, at most
        ``max_ensembles_waiting`` waiting, within ``ensemble_timeout_s``."""
        srv, budget = self.srv, self.limits.ensemble_timeout_s
        if srv.ensembles_waiting >= self.limits.max_ensembles_waiting:
            raise busy("Server busy: too many ensemble requests waiting.")
        srv.ensembles_waiting += 1
        try:
            return await asyncio.wait_for(asyncio.to_thread(work), budget)
        except TimeoutError:
            raise APIError(
                "TimeoutException", 503, f"Ensemble did not complete within {budget:g} s."
            ) from None
        finally:
            srv.ensembles_waiting -= 1

    async def vehicle_items(self, reqs: list[dict[str, Any]], start: float) -> list[Any]:
        """The batch items that name a learned vehicle, each flown by
        :meth:`ServerState.ensemble` in one worker thread (its answer, or its
        :class:`APIError`), within the ensemble time budget."""

        def each(r: dict[str, Any]) -> Any:
            try:
                return self.srv.ensemble(r, start)
            except APIError as err:
                return err

        return await self.unbatched(lambda: [each(r) for r in reqs])

    async def ensemble(self, req: dict[str, Any], start: float) -> dict[str, Any]:
        return await self.unbatched(lambda: self.srv.ensemble(req, start))

    async def api_v1(self, scope: Mapping[str, Any], body: bytes) -> Answer:
        start = time.time()
        srv = self.srv
        try:
            req = srv.parse(_query(scope))
            if "members" in req or "vehicle" in req:  # flown outside the batcher
                return _render(await self.ensemble(req, start), req["format"])
            (out,) = await self.fly([srv.row(req)])
            if req["format"] == "json":
                return 200, [_JSON_TYPE], srv.body_json(req, out, start)
            return _render(srv.body(req, out, start), req["format"])
        except APIError as err:
            return _error(err, start)
        except Exception as exc:
            log.exception("prediction failed")
            failed = APIError("PredictionException", 500, f"Prediction did not complete: '{exc}'.")
            return _error(failed, start)

    async def api_batch(self, scope: Mapping[str, Any], raw: bytes) -> Answer:
        start = time.time()
        srv, limits = self.srv, self.limits
        try:
            try:
                items = orjson.loads(raw)
            except orjson.JSONDecodeError:
                raise request_error("Unable to parse the body: not JSON.") from None
            if not isinstance(items, list):
                raise request_error("The body must be a JSON list of requests.")
            if len(items) > limits.max_batch_items:
                raise request_error(
                    f"Too many requests in one batch: {len(items)} (limit "
                    f"{limits.max_batch_items})."
                )
            parsed: list[Any] = []
            for item in items:
                try:
                    if not isinstance(item, dict):
                        raise request_error("Each request must be a JSON object.")
                    req = srv.parse(item)
                    if "members" in req or req["format"] != "json":
                        raise request_error(
                            "The batch endpoint serves deterministic JSON predictions only."
                        )
                    parsed.append(req)
                except APIError as err:
                    parsed.append(err)
            reqs = [r for r in parsed if isinstance(r, dict) and "vehicle" not in r]
            outs = iter(await self.fly([srv.row(r) for r in reqs]) if reqs else [])
            # Items with a learned vehicle fly its physics, one at a time, off the batcher.
            own = [r for r in parsed if isinstance(r, dict) and "vehicle" in r]
            flown = iter(await self.vehicle_items(own, start) if own else [])
            docs: list[bytes] = []
            for r in parsed:
                if isinstance(r, dict) and "vehicle" not in r:
                    docs.append(srv.body_json(r, next(outs), start))
                    continue
                if isinstance(r, dict):
                    r = next(flown)
                if isinstance(r, APIError):
                    r = {"error": {"type": r.type, "description": r.description}}
                docs.append(dumps(r))
            return 200, [_JSON_TYPE], b"[" + b",".join(docs) + b"]"
        except APIError as err:
            return _error(err, start)


def _expire(fut: asyncio.Future, budget: float) -> None:
    """The time budget of a request ran out: answer it now (its batch, if already
    running, finishes; if still queued, it is skipped)."""
    if not fut.done():
        fut.set_exception(
            APIError("TimeoutException", 503, f"Prediction did not complete within {budget:g} s.")
        )


async def _read_body(receive: Callable[[], Awaitable[dict]], limit: int) -> bytes | None:
    """The request body, or None once it grows past ``limit`` bytes."""
    chunks, size, more = [], 0, True
    while more:
        msg = await receive()
        if msg["type"] == "http.disconnect":
            return b""
        chunk = msg.get("body", b"")
        size += len(chunk)
        if size > limit:
            return None
        chunks.append(chunk)
        more = msg.get("more_body", False)
    return b"".join(chunks)


class HabjaxApp(FastAPI):
    """FastAPI, with the prediction endpoints (``GET /api/v1/``, ``POST /api/v1/batch``)
    answered straight from ASGI, ahead of FastAPI's routing and middleware: they are
    the hot path (a few hundred microseconds of Python each) and need none of it.
    Everything else (the other endpoints, routers mounted by others) is FastAPI's."""

    fast: dict[tuple[str, str], Callable[[Mapping[str, Any], bytes], Awaitable[Answer]]]
    max_body_bytes: int = 8 << 20

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] == "http":
            handler = self.fast.get((scope["method"], scope["path"]))
            if handler is not None:
                body = b""
                if scope["method"] == "POST":
                    got = await _read_body(receive, self.max_body_bytes)
                    if got is None:
                        err = APIError(
                            "RequestException",
                            413,
                            f"Body too large (limit {self.max_body_bytes} B).",
                        )
                        answer = _error(err, time.time())
                        await _send(send, answer)
                        return
                    body = got
                await _send(send, await handler(scope, body))
                return
        await super().__call__(scope, receive, send)


async def _send(send: Callable[[dict], Awaitable[None]], answer: Answer) -> None:
    status, headers, body = answer
    headers = headers + _CORS + [(b"content-length", str(len(body)).encode())]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


def create_app(
    winds: WindField | None = None,
    *,
    config: Mapping[str, Any] | None = None,
    limits: ServerLimits | None = None,
    max_members: int | None = None,
    dt_s: float = 60.0,
    batch_sizes: Sequence[int] = (32, 256),
    chunk_size: int = 1000,
    warmup: bool = True,
    docs: bool = False,
    terrain: Any = None,
    winds_provider: Any = None,
    refresh_s: float | None = None,
    vehicles: Mapping[str, Any] | None = None,
) -> FastAPI:
    """The application (see the module docstring) on ``winds`` (default: the embedded
    profile). ``config``: :class:`~habjax.state.Config` fields for every prediction
    (e.g. ``{"earth_model": "sphere", "density_model": "tawhiri"}``); ``warmup``
    compiles every program before the server accepts requests; ``terrain`` (a
    :class:`habjax.terrain.Terrain`) is the ground flights land on and ``/api/ruaumoko/``
    reports (None: flat ground at 0 m, as Tawhiri without its elevation dataset).
    ``winds_provider`` (a :class:`habjax.winds.forecast.WindsProvider`): serve its
    forecast (``winds`` None) and, every ``refresh_s`` seconds, swap in a newer cycle
    (:meth:`ServerState.refresh_winds`; responses name the cycle and its age).
    ``vehicles``: the learned vehicles a request may pick by name (``vehicle=NAME``;
    :func:`habjax.learned_flight.load_registry`); a request never names a file."""
    limits = limits or ServerLimits()
    if max_members is not None:
        limits.max_members = max_members
    srv = ServerState(
        winds,
        config,
        limits,
        dt_s,
        batch_sizes,
        chunk_size,
        terrain,
        provider=winds_provider,
        refresh_s=refresh_s,
    )
    srv.vehicles = dict(vehicles or {})

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> Any:
        await asyncio.to_thread(srv.start, warmup)
        yield
        srv.stop()

    kw: dict[str, Any] = {}
    if not docs:
        kw = {"docs_url": None, "redoc_url": None, "openapi_url": None}
    app = HabjaxApp(title="habjax (Tawhiri-compatible API)", lifespan=lifespan, **kw)
    handlers = _Handlers(srv)
    app.fast = {("GET", "/api/v1/"): handlers.api_v1, ("POST", "/api/v1/batch"): handlers.api_batch}
    app.max_body_bytes = limits.max_body_bytes
    app.state.server = srv

    def answer(a: Answer) -> JSONResponse:
        status, headers, body = a
        return JSONResponse(
            orjson.loads(body), status, headers={"access-control-allow-origin": "*"}
        )

    @app.get("/api/ruaumoko/")
    async def ruaumoko(request: Request) -> JSONResponse:
        from habjax.server_tawhiri import _ascii_float, _extract

        start = time.time()
        try:
            q = request.query_params
            lat = _extract(q, "latitude", _ascii_float, valid=lambda x: -90 <= x <= 90)
            lon = _extract(q, "longitude", _ascii_float, valid=lambda x: 0 <= x < 360)
        except APIError as err:
            return answer(_error(err, start))
        return answer(
            _json(
                {
                    "request": {"version": 1, "latitude": lat, "longitude": lon},
                    "altitude": srv.ground_at(lat, lon),
                    "warnings": {},
                    "metadata": metadata(start),
                }
            )
        )

    @app.get("/api/datasetcheck")
    async def datasetcheck() -> JSONResponse:
        from habjax.server_tawhiri import iso

        start = time.time()
        served = srv.served
        ds = served.dataset_posix_s
        if ds is None:
            err = APIError("InvalidDatasetException", 404, "Could not find any dataset.")
            return answer(_error(err, start))
        doc = {"request": {"version": 1, "dataset": iso(ds)}, "warnings": {}}
        return answer(_json(doc | {"metadata": metadata(start) | served.winds_meta()}))

    @app.get("/api/info")
    def info() -> JSONResponse:
        return JSONResponse(srv.describe())

    from habjax.web import router as web_router  # GET /: the launch-planning page

    app.include_router(web_router(srv))

    return app


# --- running it ------------------------------------------------------------------------

SETTINGS_ENV = "HABJAX_SERVE_SETTINGS"


def load_server_terrain(path: str | None, winds: Any, fallback: str | None = None) -> Any:
    """The terrain of ``habjax serve``: ``path`` (else ``$HABJAX_TERRAIN``) with
    ``fallback`` (else ``$HABJAX_TERRAIN_FALLBACK``) outside it, cut once to the wind
    data's area (one grid, so one compiled program), or None for flat ground."""
    from habjax.terrain.load import setting

    chosen = setting(path, fallback)
    if chosen is None:
        return None
    lat_r = getattr(winds, "lat_range_deg", None)
    lon_r = getattr(winds, "lon_range_deg", None)
    if lat_r is None or lon_r is None:
        return chosen.load()
    west = (lon_r[0] + 180.0) % 360.0 - 180.0
    east = west + (lon_r[1] - lon_r[0])
    return chosen.load(bbox=(lat_r[0], west, lat_r[1], east))


def app_from_env() -> FastAPI:
    """The app of ``habjax serve --workers N`` (uvicorn's factory, one per worker
    process), built from the JSON settings in ``$HABJAX_SERVE_SETTINGS``."""
    s = json.loads(os.environ[SETTINGS_ENV])
    from habjax.server_xla import limit_xla_threads

    limit_xla_threads(s.get("xla_threads"))  # before anything creates a jax array
    if s.get("float64"):
        import jax

        jax.config.update("jax_enable_x64", True)
    if s.get("compile_cache"):
        from habjax.cache import enable_compilation_cache

        enable_compilation_cache()
    winds, provider, fc = None, None, s.get("forecast")
    if fc:
        from habjax.winds.forecast import WindsProvider

        provider = WindsProvider(
            fc["name"], bbox=fc["bbox"], fetch=fc["fetch"], base_url=fc["base_url"]
        )
        winds = provider.current().wind
    elif s.get("winds"):
        from habjax.winds.source import load_wind_source

        winds = load_wind_source(s["winds"], kind=s.get("winds_kind", "auto"))
    return create_app(
        None if provider is not None else winds,
        winds_provider=provider,
        refresh_s=fc["refresh_s"] if fc else None,
        terrain=load_server_terrain(s.get("terrain"), winds, s.get("terrain_fallback")),
        config=s.get("config"),
        limits=ServerLimits(**s.get("limits", {})),
        batch_sizes=s.get("batch_sizes", (32, 256)),
        docs=s.get("docs", False),
        vehicles=_registry(s.get("vehicles")),
    )


def _registry(v: Mapping[str, Any] | None) -> dict[str, Any]:
    """The learned vehicles of the settings' ``vehicles`` (``pairs``, ``dir``)."""
    if not v:
        return {}
    from habjax.learned_flight import load_registry

    return load_registry(v.get("pairs", ()), v.get("dir"))


def serve(
    settings: Mapping[str, Any],
    *,
    host: str = "127.0.0.1",
    port: int = 8000,
    workers: int = 1,
    app: FastAPI | None = None,
    log_level: str = "info",
) -> None:
    """Run the server in the foreground: ``app`` in this process (one worker) or
    ``workers`` processes that each build the app from ``settings`` (the winds are
    loaded and the programs compiled in each)."""
    import uvicorn

    idle = float(settings.get("limits", {}).get("idle_timeout_s", 10.0))
    kw = uvicorn_kwargs(idle) | {"host": host, "port": port, "log_level": log_level}
    if workers <= 1 and app is not None:
        uvicorn.run(app, **kw)
        return
    os.environ[SETTINGS_ENV] = json.dumps(dict(settings))
    uvicorn.run("habjax.server:app_from_env", factory=True, workers=workers, **kw)


class ServerThread:
    """Run an app with uvicorn in a background thread (tests, notebooks)::

        with ServerThread(create_app()) as srv:
            httpx.get(srv.url + "/api/v1/", params=...)

    Binds ``host`` on ``port`` (0: a free port, chosen by the OS before uvicorn starts,
    so there is no race), waits up to ``timeout_s`` for start-up (warm-up included) and
    shuts down on exit. ``idle_timeout_s``: see :func:`uvicorn_config`.
    """

    def __init__(
        self,
        app: FastAPI,
        host: str = "127.0.0.1",
        port: int = 0,
        timeout_s: float = 60.0,
        idle_timeout_s: float = 10.0,
    ):
        import uvicorn

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, port))
        self.host, self.port = self.sock.getsockname()[:2]
        cfg = uvicorn.Config(app, log_level="warning", **uvicorn_kwargs(idle_timeout_s))
        self.server = uvicorn.Server(cfg)
        self.timeout_s = timeout_s
        self.thread = threading.Thread(
            target=self.server.run, kwargs={"sockets": [self.sock]}, daemon=True
        )

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def __enter__(self) -> ServerThread:
        self.thread.start()
        deadline = time.monotonic() + self.timeout_s
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"server did not start within {self.timeout_s} s")
            time.sleep(0.02)
        return self

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=self.timeout_s)
        self.sock.close()

    def __exit__(self, *exc: object) -> None:
        self.stop()
