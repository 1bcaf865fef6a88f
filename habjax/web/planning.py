"""What the launch-planning page computes: its inputs, one prediction, a launch-time sweep.

The page's fields are Tawhiri's query parameters (``launch_latitude``, ``ascent_rate``,
``dataset``...) plus habjax's (``profile=physics`` with ``balloon``, ``payload_mass``,
``gas``, ``vehicle`` (a learned vehicle the server registered, by name); ``members``,
``seed``; the sweep's ``sweep_hours`` and ``sweep_members``).
Tawhiri's parameters are parsed by :func:`habjax.server.parse_request` (its rules, its
messages); errors name the field they concern (``error.field``) so the page can show
them beside it. Longitudes may be given east-negative (-180..0), as a map click gives
them; they are passed on in Tawhiri's 0..360.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from habjax import balloon as bmod
from habjax.inputs import InputError, api_name
from habjax.io.formats import dispersion_features, jsonable, tawhiri_stages
from habjax.prediction import EnsemblePrediction, Flight, Launch, iso, predict_ensemble
from habjax.server_tawhiri import PROFILE_FLOAT, PROFILE_STANDARD, APIError, parse_request
from habjax.web.cycles import WindsCatalogue, WindsChoice
from habjax.web.jobs import JobError

__all__ = [
    "WebEngine",
    "PROFILE_PHYSICS",
    "MAX_DISPLAY_POINTS",
    "MAX_SWEEP_HOURS",
    "Plan",
    "bad_value",
    "inputs_table",
    "number_field",
    "parse_plan",
    "run_plan",
    "run_sweep",
    "summarise",
    "sweep_times",
    "winds_info",
    "land_mask_available",
]

PROFILE_PHYSICS = "physics"  # habjax's physics mode (buoyancy, drag, a real balloon)
MAX_DISPLAY_POINTS = 1000  # member landings sent to the page (a fixed subsample)
MAX_SWEEP_HOURS = 48
SWEEP_CHUNK = 4096  # member-flights per batched sweep call at least
DEFAULT_BALLOON = "k1200"

Progress = Callable[[str, int, int], None]


def _wrap180(lon_deg: float) -> float:
    return (lon_deg + 180.0) % 360.0 - 180.0


@dataclass
class WebEngine:
    """What the page needs from the server: its winds cycles (:mod:`habjax.web.cycles`),
    the prediction settings (:class:`~habjax.state.Config` fields, time step [s] of the
    constant-rate profiles, ensemble chunk size), the largest ensemble, the lock that
    runs one ensemble at a time and the ground height [m] under a point."""

    catalogue: WindsCatalogue
    config: dict[str, Any]
    dt_s: float | None
    chunk_size: int
    max_members: int
    lock: Any
    ground_at: Callable[[float, float], float]
    terrain: Any = None  # habjax.terrain.Terrain: flights land on it (None: flat ground)
    vehicles: Mapping[str, Any] = field(default_factory=dict)  # learned vehicles by name

    @classmethod
    def from_server(cls, srv: Any) -> WebEngine:
        """From :class:`habjax.server`'s shared state (its winds read at each request:
        a refresh swaps them)."""

        def current() -> tuple[Any, float | None, Any]:
            served = srv.served
            return served.winds, served.dataset_posix_s, served.forecast

        return cls(
            catalogue=WindsCatalogue(current, getattr(srv, "provider", None)),
            config=dict(srv.config),
            dt_s=srv.dt_s,
            chunk_size=srv.chunk_size,
            max_members=srv.limits.max_members,
            lock=srv.ensemble_lock,
            ground_at=srv.ground_at,
            terrain=getattr(srv, "terrain", None),
            vehicles=getattr(srv, "vehicles", {}),
        )

    @property
    def winds(self) -> Any:
        """The wind field in use now."""
        return self.catalogue.in_use().load()


def inputs_table(engine: WebEngine) -> list[dict[str, Any]]:
    """The page's inputs: name (the query parameter), label, unit, kind (number, int,
    datetime, select), range, default, the profiles it applies to (None: all) and its
    group. The form is generated from this table (``GET /web/api/inputs``)."""
    choices = engine.catalogue.choices()
    winds = choices[0].load()
    lat_r = getattr(winds, "lat_range_deg", None)
    lon_r = getattr(winds, "lon_range_deg", None)
    lat0 = round(0.5 * (lat_r[0] + lat_r[1]), 4) if lat_r else 52.2
    lon0 = round(_wrap180(0.5 * (lon_r[0] + lon_r[1])), 4) if lon_r else 0.0
    tr = winds.time_range_posix_s
    t0 = tr[0] if tr is not None else math.floor(time.time() / 3600.0) * 3600.0
    std, flo, phy = PROFILE_STANDARD, PROFILE_FLOAT, PROFILE_PHYSICS
    num = lambda name, label, unit, lo, hi, default, step, profiles=None, group="flight": {
        "name": name,
        "label": label,
        "unit": unit,
        "kind": "number",
        "min": lo,
        "max": hi,
        "step": step,
        "default": default,
        "profiles": profiles,
        "group": group,
    }
    sel = lambda name, label, choices, default, profiles=None, group="flight": {
        "name": name,
        "label": label,
        "unit": "",
        "kind": "select",
        "choices": choices,
        "default": default,
        "profiles": profiles,
        "group": group,
    }
    dt = lambda name, label, default, profiles=None, group="launch": {
        "name": name,
        "label": label,
        "unit": "UTC",
        "kind": "datetime",
        "min": iso(tr[0]) if tr else None,
        "max": iso(tr[1]) if tr else None,
        "default": default,
        "profiles": profiles,
        "group": group,
    }
    balloons = [
        {"value": k, "label": f"{k} ({b.manufacturer} {b.mass_kg * 1000:.0f} g)"}
        for k, b in bmod.BALLOONS.items()
        if b.burst_diameter_m is not None
    ]
    # The learned vehicles ``habjax serve --vehicle NAME=FILE`` registered (a blank
    # value: the catalogue balloon's physics, no vehicle); choosing one flies physics.
    vehicles = [{"value": "", "label": "Catalogue balloon (no learned vehicle)"}] + [
        {"value": k, "label": f"{k} (learned vehicle)"} for k in sorted(engine.vehicles)
    ]
    return [
        num("launch_latitude", "Latitude", "deg", -90.0, 90.0, lat0, 0.0001, group="launch"),
        num("launch_longitude", "Longitude", "deg E", -180.0, 360.0, lon0, 0.0001, group="launch"),
        num("launch_altitude", "Launch altitude", "m", -500.0, 10000.0, 0.0, 1, group="launch"),
        dt("launch_datetime", "Launch time", iso(t0 + (3600.0 if tr else 0.0))),
        sel(
            "profile",
            "Profile",
            [
                {"value": std, "label": "Standard (constant rates, Tawhiri)"},
                {"value": flo, "label": "Float (Tawhiri)"},
                {"value": phy, "label": "Physics (balloon + parachute)"},
            ],
            std,
        ),
        sel("vehicle", "Vehicle", vehicles, ""),
        num("ascent_rate", "Ascent rate", "m/s", 0.1, 50.0, 5.0, 0.1),
        num("burst_altitude", "Burst altitude", "m", 0.0, 60000.0, 30000.0, 100, [std]),
        num("descent_rate", "Descent rate at sea level", "m/s", 0.1, 100.0, 5.0, 0.1, [std, phy]),
        num("float_altitude", "Float altitude", "m", 0.0, 60000.0, 20000.0, 100, [flo]),
        dt("stop_datetime", "Float until", iso(t0 + 7 * 3600.0), [flo], "flight"),
        sel("balloon", "Balloon", balloons, DEFAULT_BALLOON, [phy]),
        num("payload_mass", "Payload mass", "kg", 0.001, 1000.0, 1.0, 0.01, [phy]),
        sel("gas", "Lifting gas", [{"value": g, "label": g} for g in bmod.GASES], "helium", [phy]),
        num("members", "Ensemble members", "", 1, engine.max_members, 500, 1, group="ensemble"),
        num("seed", "Random seed", "", 0, 2**31 - 1, 0, 1, group="ensemble"),
        sel(
            "dataset",
            "Winds cycle",
            [{"value": c.cycle or "latest", "label": c.label} for c in choices],
            choices[0].cycle or "latest",
            group="ensemble",
        ),
        num("sweep_hours", "Sweep: hours", "h", 1, MAX_SWEEP_HOURS, 6, 1, group="sweep"),
        num(
            "sweep_members",
            "Sweep: members / hour",
            "",
            1,
            engine.max_members,
            500,
            1,
            group="sweep",
        ),
    ]


@dataclass(frozen=True)
class Plan:
    """A parsed page request: the echo of its inputs and what to run."""

    request: dict[str, Any]
    launch: Launch
    flight: Flight
    members: int
    seed: int
    winds: WindsChoice  # the cycle it flies on
    vehicle: Any = None  # a learned vehicle the server registered (vehicle=NAME)


def bad_value(name: str, value: Any, allowed: str) -> JobError:
    return JobError(
        "RequestException",
        400,
        f"Invalid value for parameter '{name}': {value}. Allowed: {allowed}.",
        name,
    )


def number_field(data: Mapping[str, str], name: str, lo: float, hi: float, default: float) -> float:
    if name not in data:
        return default
    try:
        v = float(data[name])
    except ValueError:
        raise JobError(
            "RequestException", 400, f"Unable to parse parameter '{name}': {data[name]}.", name
        ) from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise bad_value(name, data[name], f"{lo:g} to {hi:g}")
    return v


def parse_plan(raw: Mapping[str, Any], engine: WebEngine) -> Plan:
    """Parse the page's fields (strings; blanks are absent) into a :class:`Plan`.

    Raises :class:`JobError` (400, Tawhiri's wording) naming the field."""
    data = {k: str(v).strip() for k, v in raw.items() if v is not None and str(v).strip() != ""}
    lon = data.get("launch_longitude")
    try:
        if lon is not None and -180.0 <= float(lon) < 0.0:
            data["launch_longitude"] = repr(float(lon) + 360.0)
    except ValueError:
        pass  # parse_request reports it
    profile = data.get("profile", PROFILE_STANDARD)
    physics = profile == PROFILE_PHYSICS
    if physics:
        data["profile"] = PROFILE_STANDARD  # Tawhiri's checks of the shared rates
        data.setdefault("burst_altitude", "30000")  # unused: the balloon bursts by size
    members = int(number_field(data, "members", 1, engine.max_members, 500))
    seed = int(number_field(data, "seed", 0, 2**31 - 1, 0))
    if members != float(data.get("members", members)):
        raise bad_value("members", data["members"], f"a whole number 1 to {engine.max_members}")
    # The page picks its vehicle itself (below), for the physics profile.
    tawhiri = {k: v for k, v in data.items() if k not in ("members", "seed", "vehicle")}
    try:
        req = parse_request(tawhiri, max_members=engine.max_members, terrain=engine.ground_at)
    except APIError as err:
        raise JobError(err.type, err.status, err.description, err.field) from None
    req |= {"members": members, "seed": seed}
    req.pop("format", None)
    ground = req.get(
        "ground_altitude", engine.ground_at(req["launch_latitude"], req["launch_longitude"])
    )
    fl: dict[str, Any] = {"ground_altitude_m": ground}
    if physics:
        req["profile"] = PROFILE_PHYSICS
        key = data.get("balloon", DEFAULT_BALLOON).lower()
        spec = bmod.BALLOONS.get(key)
        if spec is None or spec.burst_diameter_m is None:
            raise bad_value("balloon", data.get("balloon"), "a catalogue key with a burst diameter")
        gas = data.get("gas", "helium")
        if gas not in bmod.GASES:
            raise bad_value("gas", gas, ", ".join(bmod.GASES))
        req |= {
            "balloon": key,
            "gas": gas,
            "payload_mass": number_field(data, "payload_mass", 0.001, 1000.0, 1.0),
        }
        req.pop("burst_altitude", None)
        fl |= dict(
            profile="physics",
            ascent_rate_m_s=req["ascent_rate"],
            descent_rate_m_s=req["descent_rate"],
            balloon=key,
            gas=gas,
            payload_mass_kg=req["payload_mass"],
        )
    elif req["profile"] == PROFILE_FLOAT:
        fl |= dict(
            profile="float",
            ascent_rate_m_s=req["ascent_rate"],
            float_altitude_m=req["float_altitude"],
            stop_time=req["stop_datetime"],
        )
    else:
        fl |= dict(
            profile="standard",
            ascent_rate_m_s=req["ascent_rate"],
            burst_altitude_m=req["burst_altitude"],
            descent_rate_m_s=req["descent_rate"],
        )
    try:
        launch = Launch(
            req["launch_latitude"],
            req["launch_longitude"],
            req["launch_altitude"],
            req["launch_datetime"],
        )
        flight = Flight(**fl)
    except ValueError as exc:
        raise _value_error(exc) from None
    vehicle = None
    if "vehicle" in data:  # a registered name, never a file (habjax serve --vehicle)
        from habjax.learned_flight import pick_vehicle

        if not physics:
            raise bad_value("vehicle", data["vehicle"], "only with profile physics")
        try:
            vehicle = pick_vehicle(engine.vehicles, data["vehicle"])
        except ValueError as exc:
            raise _value_error(exc) from None
        req["vehicle"] = data["vehicle"]
    choice = engine.catalogue.pick(None if req["dataset"] == "latest" else req["dataset"])
    if choice is None:
        have = ", ".join(c.cycle or "latest" for c in engine.catalogue.choices())
        raise JobError(
            "InvalidDatasetException",
            404,
            f"No matching dataset found. Available: {have}.",
            "dataset",
        )
    return Plan(req, launch, flight, members, seed, choice, vehicle)


def _value_error(exc: ValueError) -> JobError:
    """A habjax ValueError as a 400; an :class:`~habjax.inputs.InputError` names its
    field (the API parameter of the table of inputs)."""
    if isinstance(exc, InputError):
        name = api_name(exc.field)
        text = f"Invalid value for parameter '{name}': {exc.problem}"
        return JobError("RequestException", 400, text, name)
    return JobError("RequestException", 400, str(exc), None)


def _ensemble(
    plan: Plan, engine: WebEngine, launch: Launch, members: int, progress: Any
) -> EnsemblePrediction:
    # The physics mode keeps its own (finer) default time step.
    dt_s = None if plan.flight.profile == "physics" else engine.dt_s
    try:
        with engine.lock:
            return predict_ensemble(
                launch,
                plan.flight,
                plan.winds.load(),
                members=members,
                seed=plan.seed,
                dt_s=dt_s,
                chunk_size=engine.chunk_size,
                progress=progress,
                terrain=engine.terrain,
                vehicle=plan.vehicle,
                **engine.config,
            )
    except ValueError as exc:
        raise _value_error(exc) from None


def _point(p: Mapping[str, Any] | None) -> dict[str, Any] | None:
    if p is None:
        return None
    return {
        "latitude": p["latitude"],
        "longitude": _wrap180(p["longitude"]),
        "altitude": p["altitude"],
        "datetime": p["datetime"],
    }


def winds_info(choice: WindsChoice) -> dict[str, Any]:
    """The winds a prediction used: source, cycle (RFC 3339), its age [s] now, its
    time range and whether it is the server's winds in use."""
    return choice.info()


def _finite(x: Any) -> float | None:
    """A probability for the page: None when unknown (no land mask) or undefined."""
    return float(x) if x is not None and math.isfinite(float(x)) else None


def land_mask_available() -> bool:
    """True when habjax's offline land mask (GLOBE, :mod:`habjax.terrain.landmask`)
    answers: the page then has a coastline layer and water-landing probabilities."""
    try:
        from habjax.terrain.landmask import is_water

        is_water(0.0, 0.0)
    except (ImportError, RuntimeError, OSError):
        return False
    return True


def _echo(req: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(req)
    for key in list(out):
        if "datetime" in key and isinstance(out[key], float):
            out[key] = iso(out[key])
    return out


def summarise(ens: EnsemblePrediction, plan: Plan, engine: WebEngine) -> dict[str, Any]:
    """The page's view of an ensemble prediction: the deterministic path by stage
    ([lat, lon, alt m] points, lon in -180..180), launch / burst / landing, the dispersion
    (mean, CEP, ellipses, KDE contours, a subsample of member landings, as GeoJSON
    features), the water-landing probability (None: no land mask), and the winds."""
    det = ens.deterministic
    stages = [
        {
            "stage": s["stage"],
            "points": [
                [p["latitude"], _wrap180(p["longitude"]), p["altitude"]] for p in s["trajectory"]
            ],
        }
        for s in tawhiri_stages(det)
    ]
    d = ens.dispersion
    r = ens.run.results
    return jsonable(
        {
            "request": _echo(plan.request),
            "vehicle": det.vehicle,
            "stages": stages,
            "launch": {
                "latitude": det.launch.latitude_deg,
                "longitude": _wrap180(det.launch.longitude_deg),
                "altitude": det.launch.altitude_m,
                "datetime": iso(det.launch_posix_s),
            },
            "burst": _point(det.burst),
            "landing": _point(det.landing),
            "end": _point(det.end),
            "outcome": det.outcome,
            "warnings": ens.warnings,
            "flight_time_s": float(det.result["flight_time_s"]),
            "max_altitude_m": float(det.result["max_alt_m"]),
            "flags": det.flags,
            "info": {k: float(v) for k, v in det.info.items()},
            "ensemble": {
                "members": ens.run.n_members,
                "landed": d.n_landed,
                "fraction_left_domain": float(np.mean(r.left_domain)),
                "mean": {"latitude": d.mean_lat_deg, "longitude": _wrap180(d.mean_lon_deg)},
                "cep50_m": d.cep50_m,
                "cep90_m": d.cep90_m,
                "cep50_about_deterministic_m": d.cep50_about_deterministic_m,
                "ellipses": [
                    {
                        "label": e.label,
                        "semi_major_m": e.semi_major_m,
                        "semi_minor_m": e.semi_minor_m,
                        "azimuth_deg": e.azimuth_deg,
                    }
                    for e in d.ellipses
                ],
                "flight_time_percentiles_s": d.flight_time_percentiles_s,
                "burst_altitude_percentiles_m": d.burst_alt_percentiles_m,
                "water_probability": _finite(ens.geography.get("water_probability")),
                "features": dispersion_features(ens, MAX_DISPLAY_POINTS),
            },
            "winds": winds_info(plan.winds),
        }
    )


def run_plan(plan: Plan, engine: WebEngine, progress: Progress) -> EnsemblePrediction:
    """The deterministic flight and the ensemble of ``plan`` (progress by chunk)."""
    progress("ensemble", 0, plan.members)
    return _ensemble(
        plan, engine, plan.launch, plan.members, lambda d, n: progress("ensemble", d, n)
    )


def sweep_times(plan: Plan, hours: int, engine: WebEngine) -> list[float]:
    """Launch times [POSIX s] of an hourly sweep from the plan's launch time; every one
    must lie inside the winds' time range."""
    t0 = float(plan.request["launch_datetime"])
    times = [t0 + 3600.0 * h for h in range(hours)]
    tr = plan.winds.time_range_posix_s
    if tr is not None and times[-1] > tr[1]:
        most = int((tr[1] - t0) // 3600.0) + 1
        raise bad_value("sweep_hours", hours, f"1 to {most} h (the winds end at {iso(tr[1])})")
    return times


def run_sweep(
    plan: Plan, hours: int, members: int, engine: WebEngine, progress: Progress
) -> dict[str, Any]:
    """Landing mean, deterministic landing, CEP, water probability and 90 % KDE contour
    for a launch every hour of the next ``hours`` hours (``members`` each), as one
    batched ensemble (:func:`habjax.sweep.predict_sweep`: hours x members through the
    engine in one vmapped call per chunk, one compiled program)."""
    from habjax.sweep import predict_sweep

    times = sweep_times(plan, hours, engine)
    # The physics mode keeps its own (finer) default time step.
    dt_s = None if plan.flight.profile == "physics" else engine.dt_s
    progress("sweep", 0, hours * members)
    try:
        with engine.lock:
            sweep = predict_sweep(
                plan.launch,
                times,
                plan.flight,
                plan.winds.load(),
                members=members,
                seed=plan.seed,
                dt_s=dt_s,
                # a page-sized sweep (up to 4096 member-flights) is one call; larger
                # ones run in chunks, with progress
                chunk_size=max(engine.chunk_size, SWEEP_CHUNK),
                progress=lambda d, n: progress("sweep", d, n),
                terrain=engine.terrain,
                vehicle=plan.vehicle,
                **engine.config,
            )
    except ValueError as exc:
        raise _value_error(exc) from None
    out = []
    for t, ens in zip(times, sweep, strict=True):
        d = ens.dispersion
        c90 = [c for c in d.contours if abs(c.probability - 0.9) < 1e-9]
        out.append(
            {
                "launch_datetime": iso(t),
                "landing": _point(ens.deterministic.landing),
                "mean": {"latitude": d.mean_lat_deg, "longitude": _wrap180(d.mean_lon_deg)},
                "landed": d.n_landed,
                "cep50_m": d.cep50_m,
                "cep90_m": d.cep90_m,
                "water_probability": _finite(ens.geography.get("water_probability")),
                "contour90": [p.tolist() for p in c90[0].polygons_latlon] if c90 else [],
            }
        )
    return jsonable(
        {
            "request": _echo(plan.request) | {"sweep_hours": hours, "sweep_members": members},
            "vehicle": sweep[0].deterministic.vehicle,
            "hours": out,
            "winds": winds_info(plan.winds),
        }
    )
