"""The state of ``habjax serve``: limits, the batcher thread, and the request path
(parse, check against the winds, turn into engine rows, write Tawhiri responses).

:mod:`habjax.server` serves it over HTTP; see its docstring for the API and limits.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from habjax.inputs import InputError
from habjax.io.formats import jsonable
from habjax.server_batcher import Batcher, ServerLimits, busy
from habjax.server_engine import BatchEngine, FlightOut, FlightRow
from habjax.server_json import document_json
from habjax.server_tawhiri import (
    LATEST_DATASET,
    PROFILE_FLOAT,
    PROFILE_REVERSE,
    APIError,
    Domain,
    clip_to_winds,
    datetimes,
    input_error,
    iso,
    parse_request,
    request_error,
    stages,
    warnings,
)
from habjax.server_xla import xla_pool_threads
from habjax.winds.base import WindField

__all__ = ["ServerLimits", "Batcher", "ServerState", "Served", "busy", "metadata"]

log = logging.getLogger("habjax.server")


@dataclass(frozen=True)
class Served:
    """The winds a server answers with, and everything derived from them: the batch
    engine compiled on them, their extent, the Tawhiri dataset hour [POSIX s] and,
    for ``--winds gfs|gefs|ecmwf``, the forecast (its cycle). One immutable value: a
    request reads it once and keeps it, so a swap of the winds never mixes two."""

    winds: WindField
    engine: BatchEngine
    domain: Domain
    dataset_posix_s: float | None
    forecast: Any = None  # habjax.winds.forecast.ForecastWinds or None

    def winds_meta(self, launch_posix_s: float | None = None) -> dict[str, Any]:
        """Response metadata naming the forecast cycle and its age [h] now (and its
        lead [h] at launch); empty for winds that are not a forecast."""
        fc = self.forecast
        if fc is None:
            return {}
        out: dict[str, Any] = {
            "forecast": fc.describe(),
            "cycle_datetime": iso(fc.cycle.timestamp()),
            "cycle_age_h": round(fc.age_h(time.time()), 3),
        }
        if launch_posix_s is not None:
            out["forecast_lead_h"] = round(fc.age_h(launch_posix_s), 3)
        return out


class ServerState:
    """The shared state of an app: winds, the batch engine and batcher, limits.

    The winds can be replaced while serving (:meth:`swap_winds`; :meth:`refresh_winds`
    and ``refresh_s`` with a :class:`~habjax.winds.forecast.WindsProvider`): the new
    engine compiles off the request path, then one assignment of :attr:`served`
    switches; requests already parsed finish on the winds they were checked against.
    """

    def __init__(
        self,
        winds: WindField | None,
        config: Mapping[str, Any] | None,
        limits: ServerLimits,
        dt_s: float,
        batch_sizes: Sequence[int],
        chunk_size: int,
        terrain: Any = None,
        *,
        provider: Any = None,
        refresh_s: float | None = None,
    ):
        from habjax.prediction import default_wind

        self.config = dict(config or {})
        self.limits = limits
        self.dt_s = dt_s
        self.chunk_size = chunk_size
        self.batch_sizes = tuple(batch_sizes)
        self.terrain = terrain  # habjax.terrain.Terrain or None (flat ground at 0 m)
        self.vehicles: dict[str, Any] = {}  # learned vehicles by name (create_app)
        self.provider = provider  # habjax.winds.forecast.WindsProvider or None
        self.refresh_s = refresh_s
        forecast = provider.current() if provider is not None else None
        if winds is None:
            winds = forecast.wind if forecast is not None else default_wind()
        self.served = self._served(winds, forecast)
        self.batcher: Batcher | None = None
        self.ensemble_lock = threading.Lock()
        self.ensembles_waiting = 0
        self.compile_s: float | None = None
        self.swaps = 0
        self._swap_lock = threading.Lock()
        self._stop_refresh = threading.Event()

    def _served(self, winds: WindField, forecast: Any) -> Served:
        engine = BatchEngine(
            winds, self.config, dt_s=self.dt_s, batch_sizes=self.batch_sizes, ground_fn=self.terrain
        )
        domain = Domain(winds)
        if forecast is not None:  # Tawhiri's dataset is the forecast's cycle
            ds: float | None = forecast.cycle.timestamp()
        else:
            ds = None if domain.time is None else math.floor(domain.time[0] / 3600.0) * 3600.0
        return Served(winds, engine, domain, ds, forecast)

    # The current winds (each read is of the value in use now; a request holds its own).
    winds = property(lambda self: self.served.winds)
    engine = property(lambda self: self.served.engine)
    domain = property(lambda self: self.served.domain)
    dataset_posix_s = property(lambda self: self.served.dataset_posix_s)

    def start(self, warmup: bool) -> None:
        if warmup:
            self.compile_s = self.engine.warm_up()
            if self.terrain is not None:  # the host lookup's eager ops compile here too
                self.ground_at(0.0, 0.0)
            log.info("habjax: compiled %d programs in %.1f s", self.engine.compiles, self.compile_s)
        lim = self.limits
        self.batcher = Batcher(self.engine, lim.window_s, lim.max_pending, lim.gap_s)
        if self.provider is not None and self.refresh_s:
            threading.Thread(target=self._refresh_loop, name="habjax-winds", daemon=True).start()

    def stop(self) -> None:
        """Stop the refresh thread and the batcher."""
        self._stop_refresh.set()
        if self.batcher is not None:
            self.batcher.close()

    def swap_winds(self, winds: WindField, forecast: Any = None, warmup: bool = True) -> float:
        """Serve ``winds`` from now on: compile its engine here (off the request path),
        then switch in one assignment. Requests parsed before keep flying on the old
        winds; none is dropped. Returns the compile time [s]."""
        with self._swap_lock:
            new = self._served(winds, forecast)
            compile_s = new.engine.warm_up() if warmup else 0.0
            self.served = new
            if self.batcher is not None:
                self.batcher.engine = new.engine  # rows without an engine, batch sizes
            self.swaps += 1
            log.info("habjax: now serving %s (compiled in %.1f s)", winds.describe(), compile_s)
            return compile_s

    def refresh_winds(self) -> bool:
        """Ask the provider for a newer forecast cycle; swap it in when there is one.
        Returns True when the winds changed."""
        p = self.provider
        if p is None or not p.refresh():
            return False
        fc = p.current()
        if self.served.forecast is not None and fc.cycle <= self.served.forecast.cycle:
            return False
        self.swap_winds(fc.wind, fc)
        return True

    def _refresh_loop(self) -> None:
        assert self.refresh_s is not None
        while not self._stop_refresh.wait(self.refresh_s):
            try:
                self.refresh_winds()
            except Exception:  # a failed refresh keeps the winds in use
                log.exception("habjax: winds refresh failed")

    def ground_at(self, lat: float, lon: float) -> float:
        """Ground height [m] under a point: the terrain's, or 0 m without terrain."""
        if self.terrain is None:
            return 0.0
        return float(self.terrain.height(lat, lon))

    def ground_text(self) -> str:
        if self.terrain is None:
            return "sea level (0 m): no terrain configured"
        return f"terrain: {self.terrain.describe()}"

    # --- requests -----------------------------------------------------------------

    def parse(self, data: Mapping[str, Any]) -> dict[str, Any]:
        """The request's values, checked against the winds in use now, which it keeps
        (under ``_served``) for its flight and its answer."""
        served = self.served
        req = parse_request(
            data,
            max_members=self.limits.max_members,
            terrain=self.ground_at,
            vehicles=self.vehicles,
        )
        if "ground_altitude" in req and self.terrain is not None:
            raise request_error(
                "Invalid value for parameter 'ground_altitude': the server lands on its terrain."
            )
        if req["dataset"] != LATEST_DATASET and served.dataset_posix_s is not None:
            if math.floor(req["dataset"] / 3600.0) * 3600.0 != served.dataset_posix_s:
                raise APIError("InvalidDatasetException", 404, "No matching dataset found.")
        self._check_winds(req, served.domain)
        if "vehicle" in req:  # a registered name (parse_request checked it)
            req["_vehicle"] = self.vehicles[req["vehicle"]]
        req["_served"] = served
        return req

    def _served_of(self, req: Mapping[str, Any]) -> Served:
        return req.get("_served") or self.served

    def _check_winds(self, req: dict[str, Any], d: Domain) -> None:
        t = req["launch_datetime"]
        if d.time is not None and not (d.time[0] <= t <= d.time[1]):
            raise request_error(
                f"Invalid value for parameter 'launch_datetime': {iso(t)} is outside the wind "
                f"data's time range {iso(d.time[0])} to {iso(d.time[1])}.",
                "launch_datetime",
            )
        lat, lon = req["launch_latitude"], req["launch_longitude"]
        if not d.contains(lat, lon):
            # Name the coordinate that is outside (issue 9 item 11: lon=-0 blamed the
            # latitude); the latitude when both are.
            lat_in = d.lat is None or d.lat[0] - 1e-9 <= lat <= d.lat[1] + 1e-9
            name = "launch_longitude" if lat_in else "launch_latitude"
            raise request_error(
                f"Invalid value for parameter '{name}': launch position ({lat:g}, "
                f"{(lon + 180.0) % 360.0 - 180.0:g}) is outside the wind data's domain: "
                f"{d.text}.",
                name,
            )
        stop = req.get("stop_datetime")
        if stop is not None and d.time is not None and stop > d.time[1]:
            raise request_error(
                f"Invalid value for parameter 'stop_datetime': {iso(stop)} is after the end of "
                f"the wind data {iso(d.time[1])}.",
                "stop_datetime",
            )

    def row(self, req: dict[str, Any]) -> FlightRow:
        engine = self._served_of(req).engine
        lat, lon = req["launch_latitude"], req["launch_longitude"]
        if self.terrain is not None:
            ground = 0.0  # unused: the engine lands on the terrain (Env.ground_fn)
        else:
            ground = req.get("ground_altitude", 0.0)
        if req["profile"] == PROFILE_REVERSE:
            return FlightRow(
                "reverse",
                lat,
                lon,
                req["launch_altitude"],
                req["launch_datetime"],
                req["ascent_rate"],
                ground_alt_m=ground,
                engine=engine,
            )
        if req["profile"] == PROFILE_FLOAT:
            return FlightRow(
                "float",
                lat,
                lon,
                req["launch_altitude"],
                req["launch_datetime"],
                req["ascent_rate"],
                float_alt_m=req["float_altitude"],
                stop_posix_s=req["stop_datetime"],
                ground_alt_m=ground,
                engine=engine,
            )
        return FlightRow(
            "standard",
            lat,
            lon,
            req["launch_altitude"],
            req["launch_datetime"],
            req["ascent_rate"],
            req["burst_altitude"],
            req["descent_rate"],
            ground_alt_m=ground,
            engine=engine,
        )

    def echo(self, req: dict[str, Any]) -> dict[str, Any]:
        out = {k: v for k, v in req.items() if not k.startswith("_")}
        for key in list(out):
            if "datetime" in key:
                out[key] = iso(out[key])
        ds = self._served_of(req).dataset_posix_s
        if ds is None:
            ds = math.floor(req["launch_datetime"] / 3600.0) * 3600.0
        out["dataset"] = iso(ds)
        return out

    def body(self, req: dict[str, Any], out: FlightOut, start: float) -> dict[str, Any]:
        """Tawhiri's response to ``req`` (flown as ``out``) as a dict (csv, kml; the
        JSON answers are :meth:`body_json`, the same document as bytes)."""
        head, out, tail = self._answer(req, out, start)
        return head | {"prediction": stages(out)} | tail

    def body_json(self, req: dict[str, Any], out: FlightOut, start: float) -> bytes:
        """:meth:`body` as JSON bytes, written from the flight's arrays
        (:func:`habjax.server_json.document_json`: no dict per point)."""
        return document_json(*self._answer(req, out, start))

    def _answer(
        self, req: dict[str, Any], out: FlightOut, start: float
    ) -> tuple[dict[str, Any], FlightOut, dict[str, Any]]:
        """The response around the trajectory: the keys before ``prediction``, the
        flight cut to the wind data, and the keys after it."""
        served = self._served_of(req)
        out, left = clip_to_winds(out, served.domain)
        tail: dict[str, Any] = {}
        if out.row.profile == "reverse":
            # The fork reports the request time here; this is the estimated launch time.
            tail["launch_estimate"] = {
                "latitude": float(out.lat_deg[-1]),
                "longitude": float(out.lon_deg[-1] % 360.0),
                "altitude": float(out.alt_m[-1]),
                # naive UTC, written with Z
                "datetime": datetimes(out.row.launch_posix_s + out.t_s[-1:])[0],
            }
        tail["metadata"] = metadata(start) | served.winds_meta(req["launch_datetime"])
        tail["warnings"] = warnings(out, served.domain, left)
        reached = bool(out.ended and out.row.profile != "float")
        if self.terrain is not None:
            model = "terrain"
            ground = float(out.alt_m[-1]) if reached else None  # the terrain where it landed
        else:
            model = "constant" if "ground_altitude" in req else "sea_level"
            ground = float(out.row.ground_alt_m)
        tail["ground"] = {"model": model, "altitude": ground, "reached": reached}
        if self.terrain is not None and reached:
            # Off the DEM the landing is on the fallback (forecast orog or 0 m): flagged.
            lat, lon = np.asarray([out.lat_deg[-1]]), np.asarray([out.lon_deg[-1]])
            tail["ground"]["outside_terrain"] = not bool(self.terrain.covers(lat, lon)[0])
        return {"request": self.echo(req)}, out, tail

    def _unbatched_flight(self, req: dict[str, Any]) -> tuple[Any, Any, float]:
        """The :class:`~habjax.prediction.Launch`, :class:`~habjax.prediction.Flight` and
        ground [m] of a request flown outside the batcher (an ensemble, a learned
        vehicle): on terrain, the ground under the launch."""
        from habjax.prediction import Flight, Launch

        lat, lon = req["launch_latitude"], req["launch_longitude"]
        if self.terrain is not None:
            ground = self.ground_at(lat, lon)
        else:
            ground = req.get("ground_altitude", 0.0)
        launch = Launch(lat, lon, req["launch_altitude"], req["launch_datetime"])
        if "vehicle" in req:  # the physics profile with the vehicle's values
            fl: dict[str, Any] = {
                "profile": "physics",
                "balloon": req["balloon"],
                "gas": req["gas"],
                "payload_mass_kg": req["payload_mass"],
                "ground_altitude_m": ground,
            }
            if "neck_lift" in req:
                fl["neck_lift_kg"] = req["neck_lift"]
            else:
                fl["ascent_rate_m_s"] = req["ascent_rate"]
            return launch, Flight(**fl), ground
        row = self.row(req)
        flight = Flight(
            profile="standard",
            ascent_rate_m_s=row.ascent_rate_m_s,
            burst_altitude_m=row.burst_alt_m,
            descent_rate_m_s=row.descent_rate_m_s,
            ground_altitude_m=ground,
        )
        return launch, flight, ground

    def ensemble(self, req: dict[str, Any], start: float) -> dict[str, Any]:
        """A request flown outside the batcher, one at a time: ``members=N`` (an ensemble
        of the constant-rate flight) or ``vehicle=NAME`` (the learned vehicle's physics
        flight; with ``members``, an ensemble sampling its distributions). Tawhiri's
        response with ``metadata.vehicle`` naming the vehicle and its fit's flights."""
        from habjax.io.formats import tawhiri_response
        from habjax.prediction import predict, predict_ensemble

        served = self._served_of(req)
        vehicle = req.get("_vehicle")
        try:
            launch, flight, ground = self._unbatched_flight(req)
            kw: dict[str, Any] = dict(self.config)
            if vehicle is not None:
                kw["vehicle"] = vehicle  # the physics profile's own time step
            else:
                kw["dt_s"] = self.dt_s
            with self.ensemble_lock:
                if "members" in req:
                    pred: Any = predict_ensemble(
                        launch,
                        flight,
                        served.winds,
                        members=req["members"],
                        seed=req["seed"],
                        chunk_size=self.chunk_size,
                        **kw,
                    )
                else:
                    pred = predict(launch, flight, served.winds, **kw)
        except InputError as exc:
            raise input_error(exc) from None
        except ValueError as exc:  # a wind source's own error: names the data
            raise request_error(f"{exc}.") from None
        body = tawhiri_response(pred, request=self.echo(req), start_posix_s=start)
        body["metadata"] = metadata(start) | served.winds_meta(req["launch_datetime"])
        if vehicle is None:
            body["warnings"] = {}
        else:
            from habjax.learned_flight import describe

            body["metadata"]["vehicle"] = describe(vehicle)
        model = "terrain_at_launch" if self.terrain is not None else "constant"
        body["ground"] = {"model": model, "altitude": ground}
        off = getattr(pred, "geography", {}).get("fraction_outside_terrain")
        if off is not None:  # members that landed on the fallback, off the DEM
            body["ground"]["fraction_outside_terrain"] = off
        return body

    def describe(self) -> dict[str, Any]:
        from habjax import __version__

        served = self.served
        tr = served.winds.time_range_posix_s
        b = self.batcher
        return jsonable(
            served.winds_meta()
            | {
                "service": "habjax",
                "version": __version__,
                "api": "/api/v1/",
                "batch": "/api/v1/batch",
                "winds": served.winds.describe(),
                "time_range": [iso(t) for t in tr] if tr else None,
                "config": self.config,
                "ground": self.ground_text(),
                "limits": self.limits.to_dict(),
                "batch_sizes": list(self.engine.batch_sizes),
                "compiles": served.engine.compiles,
                "pid": os.getpid(),  # which worker process answered (--workers N)
                "xla_threads": xla_pool_threads(),  # habjax serve --xla-threads
                "winds_swaps": self.swaps,
                "refresh_s": self.refresh_s if self.provider is not None else None,
                "compile_s": self.compile_s,
                "batches": b.batches if b else 0,
                "rows": b.rows if b else 0,
            }
        )


def metadata(start: float) -> dict[str, str]:
    """Tawhiri's ``metadata``: when the request arrived and when it was answered."""
    return {"start_datetime": iso(start), "complete_datetime": iso(time.time())}
