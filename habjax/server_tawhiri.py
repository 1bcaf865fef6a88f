"""Tawhiri's request and response formats for ``habjax serve`` (parsing and writers).

Requests follow Tawhiri 0.2.0 (``tawhiri/api.py``) as extended by the SondeHub fork that
the live clients use: ``format`` (``json``, ``csv``, ``kml``), ``reverse_profile``, rates
below 0.2 m/s clipped to 0.2 m/s (the fork's ``rate_clip``), and Tawhiri's messages
(``Parameter 'x' not provided in request.``, ``Unable to parse parameter 'x': v.``,
``Invalid value for parameter 'x': v.``). An omitted ``launch_altitude`` is the terrain
height at the launch point (0 m without terrain), as Tawhiri looks it up in its
elevation dataset. Responses: ``request``, ``prediction`` (stages of
``{"datetime", "latitude", "longitude", "altitude"}``, longitudes 0..360), ``metadata``,
``warnings`` (Tawhiri's ``{"name": {"count", "description"}}``, empty when none) and
habjax's ``ground`` (the ground the flight lands on). CSV and KML follow the fork's
``csvformatter.py`` and ``kmlformatter.py`` layouts (longitudes -180..180 there).
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Callable, Collection, Mapping
from datetime import UTC, datetime
from typing import Any

import numpy as np

from habjax.inputs import INPUTS, TIME_RANGE_POSIX_S, InputError, allowed, api_name
from habjax.io.formats import TAWHIRI_API_VERSION
from habjax.server_engine import FlightOut

__all__ = [
    "APIError",
    "request_error",
    "input_error",
    "ParameterError",
    "parse_request",
    "iso",
    "datetimes",
    "Domain",
    "stages",
    "warnings",
    "format_csv",
    "format_kml",
    "filename",
]

PROFILE_STANDARD = "standard_profile"
PROFILE_FLOAT = "float_profile"
PROFILE_REVERSE = "reverse_profile"
LATEST_DATASET = "latest"
FORMATS = ("json", "csv", "kml")
MIN_RATE_M_S = 0.2  # the SondeHub fork's rate_clip
_RFC3339 = re.compile(
    r"^\d{4}-\d{2}-\d{2}[Tt]\d{2}:\d{2}:\d{2}(\.\d+)?([Zz]|[+-]\d{2}:\d{2})$", re.ASCII
)
_ASCII_NUMBER = re.compile(r"^[\x20-\x7e]*$")


class APIError(Exception):
    """A Tawhiri API error: ``type`` names Tawhiri's exception class; ``field`` the
    parameter it is about (None: not one parameter), so callers need not parse
    ``description``."""

    def __init__(
        self,
        type_: str,
        status: int,
        description: str,
        headers: dict | None = None,
        field: str | None = None,
    ):
        super().__init__(description)
        self.type = type_
        self.status = status
        self.description = description
        self.headers = headers or {}
        self.field = field


def request_error(description: str, field: str | None = None) -> APIError:
    return APIError("RequestException", 400, description, field=field)


def _rfc3339(value: str) -> float:
    """POSIX seconds of an RFC 3339 timestamp. A ``+`` offset that arrived as a space
    (an unencoded ``+`` in a query string) is read as ``+``."""
    v = value.strip()
    v = re.sub(r" (\d{2}:\d{2})$", r"+\1", v)
    if not _RFC3339.match(v):
        raise ValueError(value)
    t = datetime.fromisoformat(v.replace("Z", "+00:00").replace("z", "+00:00")).timestamp()
    lo, hi = TIME_RANGE_POSIX_S  # as the CLI: 1900 to 2200, never an overflow later
    if not lo <= t < hi:
        raise ValueError(value)
    return t


def _ascii_float(value: str) -> float:
    """``float`` of an ASCII decimal (``float`` alone accepts Arabic-Indic or fullwidth
    digits)."""
    if not _ASCII_NUMBER.match(value):
        raise ValueError(value)
    return float(value)


def _ascii_int(value: str) -> int:
    if not re.fullmatch(r"\s*[+-]?[0-9]{1,19}\s*", value):  # \d is any Unicode digit
        raise ValueError(value)
    return int(value)


class ParameterError(InputError):
    """A bad API parameter as an :class:`~habjax.inputs.InputError` of the table's input
    ``name``: ``kind`` is ``"missing"``, ``"parse"`` (not a number / time / choice) or
    ``"value"`` (outside the table's or Tawhiri's range); ``raw`` the text given (cut to
    64 characters, as Tawhiri quotes it). :func:`input_error` writes Tawhiri's sentence."""

    def __init__(self, name: str, raw: str, kind: str):
        inp = INPUTS.get(name)
        what = allowed(inp) if inp is not None else "a valid value"
        problem = {
            "missing": "not provided in request",
            "parse": f"unable to parse {raw!r}",
            "value": f"{raw} is not allowed ({what})",
        }[kind]
        super().__init__(name, raw, what, problem)
        self.kind = kind
        self.raw = raw


def _read(
    data: Mapping[str, Any],
    name: str,
    cast: Callable[[str], Any],
    *,
    default: Any = None,
    optional: bool = False,
    valid: Callable[[Any], bool] | None = None,
) -> Any:
    """Tawhiri's ``_extract_parameter`` rules; raises :class:`ParameterError`."""
    if name not in data:
        if default is None and not optional:
            raise ParameterError(name, "", "missing")
        return default
    raw = data[name]
    try:
        value = cast(str(raw))
    except Exception:
        raise ParameterError(name, str(raw)[:64], "parse") from None
    if isinstance(value, float) and not math.isfinite(value):
        raise ParameterError(name, str(raw)[:64], "value")
    if valid is not None and not valid(value):
        raise ParameterError(name, str(raw)[:64], "value")
    return value


def _extract(
    data: Mapping[str, Any],
    name: str,
    cast: Callable[[str], Any],
    *,
    default: Any = None,
    optional: bool = False,
    valid: Callable[[Any], bool] | None = None,
) -> Any:
    """Tawhiri's ``_extract_parameter``: same rules, same messages (an :class:`APIError`)."""
    try:
        return _read(data, name, cast, default=default, optional=optional, valid=valid)
    except ParameterError as exc:
        raise input_error(exc) from None


_CASTS: dict[str, Callable[[str], Any]] = {
    "float": _ascii_float,
    "int": _ascii_int,
    "time": _rfc3339,
    "choice": str,
    "text": str,
}


def _api_valid(name: str) -> Callable[[Any], bool]:
    """The table's rule for API parameter ``name``: Tawhiri's own range where the table
    gives one (``api_range``), else the input's ``lo``/``hi``."""
    inp = INPUTS[name]
    if inp.api_range is not None:
        lo, hi, lo_open, hi_open = inp.api_range
    else:
        lo = -math.inf if inp.lo is None else inp.lo
        hi = math.inf if inp.hi is None else inp.hi
        lo_open = hi_open = False
    if inp.kind not in ("float", "int"):
        return lambda x: True
    return lambda x: (lo < x if lo_open else lo <= x) and (x < hi if hi_open else x <= hi)


def _param(
    data: Mapping[str, Any],
    name: str,
    *,
    also: Callable[[Any], bool] | None = None,
    optional: bool = False,
    default: Any = None,
) -> Any:
    """Parameter ``name`` of :data:`habjax.inputs.INPUTS`: its cast and range from the
    table (``also``: Tawhiri's rules that involve other parameters). Required unless
    ``optional`` (then ``default`` when absent), as Tawhiri's parameters are."""
    rule = _api_valid(name)
    valid = rule if also is None else (lambda x: rule(x) and also(x))
    cast = _CASTS[INPUTS[name].kind]
    return _read(data, name, cast, default=default, optional=optional, valid=valid)


def _rate(data: Mapping[str, Any], name: str) -> float:
    return max(_param(data, name), MIN_RATE_M_S)


def parse_request(
    data: Mapping[str, Any],
    *,
    max_members: int = 100_000,
    terrain: Callable[[float, float], float] | None = None,
    vehicles: Collection[str] = (),
) -> dict[str, Any]:
    """Parse a ``/api/v1/`` query (or one item of a batch) as Tawhiri does (POSIX
    seconds for datetimes), plus habjax's ``members``, ``seed`` and ``ground_altitude``.
    Casts and ranges come from :mod:`habjax.inputs` (Tawhiri's own where it differs);
    ``terrain(lat, lon) -> m`` gives the default launch altitude (0 m without it).
    ``vehicles``: the learned-vehicle names a ``vehicle`` parameter may pick (the
    server's registry; none by default).
    Raises :class:`APIError` (from the :class:`ParameterError` of the input, by
    :func:`input_error`)."""
    try:
        return _parse(data, max_members, terrain, vehicles)
    except ParameterError as exc:
        raise input_error(exc) from None


def _parse(
    data: Mapping[str, Any],
    max_members: int,
    terrain: Callable[[float, float], float] | None,
    vehicles: Collection[str] = (),
) -> dict[str, Any]:
    req: dict[str, Any] = {"version": TAWHIRI_API_VERSION}
    req["launch_latitude"] = _param(data, "launch_latitude")
    req["launch_longitude"] = _param(data, "launch_longitude")
    req["launch_datetime"] = _param(data, "launch_datetime")
    req["launch_altitude"] = _param(data, "launch_altitude", optional=True)
    req["format"] = _read(data, "format", str, default="json", valid=lambda f: f in FORMATS)
    if req["launch_altitude"] is None:
        lat, lon = req["launch_latitude"], req["launch_longitude"]
        req["launch_altitude"] = float(terrain(lat, lon)) if terrain is not None else 0.0
    req["profile"] = _read(data, "profile", str, default=PROFILE_STANDARD)
    alt = req["launch_altitude"]
    above = lambda x: alt < x  # noqa: E731
    if "vehicle" in data:
        _vehicle_flight(data, req, vehicles)
    elif req["profile"] == PROFILE_STANDARD:
        req["ascent_rate"] = _rate(data, "ascent_rate")
        req["burst_altitude"] = _param(data, "burst_altitude", also=above)
        req["descent_rate"] = _rate(data, "descent_rate")
    elif req["profile"] == PROFILE_FLOAT:
        req["ascent_rate"] = _rate(data, "ascent_rate")
        req["float_altitude"] = _param(data, "float_altitude", also=above)
        req["stop_datetime"] = _param(
            data, "stop_datetime", also=lambda x: x > req["launch_datetime"]
        )
    elif req["profile"] == PROFILE_REVERSE:
        req["ascent_rate"] = _rate(data, "ascent_rate")
    else:
        raise request_error(f"Unknown profile '{str(req['profile'])[:64]}'.", "profile")
    req["dataset"] = _read(data, "dataset", _rfc3339, default=LATEST_DATASET)
    # habjax extensions
    if "members" in data:
        if req["profile"] != PROFILE_STANDARD:
            raise request_error(
                "Invalid value for parameter 'members': standard_profile only.", "members"
            )
        req["members"] = _param(data, "members", also=lambda n: n <= max_members)
        req["seed"] = _param(data, "seed", optional=True, default=INPUTS["seed"].default)
    if "ground_altitude" in data:
        req["ground_altitude"] = _param(data, "ground_altitude", also=lambda x: x <= alt)
    return req


def _vehicle_flight(data: Mapping[str, Any], req: dict[str, Any], names: Collection[str]) -> None:
    """The physics flight of a learned vehicle (``vehicle=NAME``, a name the server
    registered): ``standard_profile`` only; ``balloon`` (a catalogue key with a burst
    diameter) and ``payload_mass`` [kg] required, ``gas`` (helium) and ``neck_lift`` [kg]
    optional (without it the fill is solved for ``ascent_rate`` [m/s]). The vehicle
    sets the burst (its burst-diameter law) and the descent (its parachute CdA), so
    ``burst_altitude`` and ``descent_rate`` are refused, never silently ignored."""
    from habjax.balloon import BALLOONS, GASES

    req["vehicle"] = str(data["vehicle"])[:64]
    if req["vehicle"] not in names:  # a registered name, never a file
        have = ", ".join(sorted(names)) or "none (the server has no --vehicle)"
        raise request_error(
            f"Invalid value for parameter 'vehicle': unknown {req['vehicle']!r}; allowed: {have}.",
            "vehicle",
        )
    if req["profile"] != PROFILE_STANDARD:
        raise request_error(
            "Invalid value for parameter 'vehicle': a learned vehicle flies standard_profile "
            f"only, not {str(req['profile'])[:64]!r}.",
            "vehicle",
        )
    for name, what in (("burst_altitude", "the burst"), ("descent_rate", "the descent")):
        if name in data:
            raise request_error(
                f"Invalid value for parameter '{name}': the vehicle sets {what}; drop "
                f"{name} (or vehicle).",
                name,
            )
    key = str(_param(data, "balloon")).lower()
    spec = BALLOONS.get(key)
    if spec is None or spec.burst_diameter_m is None:
        keys = ", ".join(k for k, b in BALLOONS.items() if b.burst_diameter_m is not None)
        raise request_error(
            f"Invalid value for parameter 'balloon': {key[:64]!r}; allowed: {keys}.", "balloon"
        )
    gas = str(_param(data, "gas", optional=True, default=INPUTS["gas"].default))
    if gas not in GASES:
        raise request_error(
            f"Invalid value for parameter 'gas': {gas[:64]!r}; allowed: {', '.join(GASES)}.",
            "gas",
        )
    req |= {"balloon": key, "gas": gas, "payload_mass": _param(data, "payload_mass")}
    if "neck_lift" in data:
        req["neck_lift"] = _param(data, "neck_lift")
    else:
        req["ascent_rate"] = _rate(data, "ascent_rate")


def input_error(exc: InputError) -> APIError:
    """A 400 naming the API parameter of an :class:`~habjax.inputs.InputError`'s field
    (Tawhiri's sentences for a :class:`ParameterError`)."""
    name = api_name(exc.field)
    if isinstance(exc, ParameterError):
        text = {
            "missing": f"Parameter '{name}' not provided in request.",
            "parse": f"Unable to parse parameter '{name}': {exc.raw}.",
            "value": f"Invalid value for parameter '{name}': {exc.raw}.",
        }[exc.kind]
        return request_error(text, name)
    return request_error(f"Invalid value for parameter '{name}': {exc.problem}.", name)


# --- times ------------------------------------------------------------------------------


def iso(t_posix_s: float) -> str:
    """RFC 3339 UTC with a ``Z`` (microseconds only when not whole seconds): the text of
    ``datetime.fromtimestamp(round(t, 6), UTC).isoformat()`` (its microseconds rounded
    half to even as it rounds them), with the whole seconds' text cached (a request
    writes 4-5 times, most within the same second)."""
    frac, whole = math.modf(round(t_posix_s, 6))
    us = round(frac * 1e6)
    if us >= 1_000_000:
        whole, us = whole + 1.0, us - 1_000_000
    elif us < 0:
        whole, us = whole - 1.0, us + 1_000_000
    head = _iso_seconds(int(whole))
    return f"{head}.{us:06d}Z" if us else head + "Z"


@functools.lru_cache(maxsize=1024)
def _iso_seconds(t_posix_s: int) -> str:
    return datetime.fromtimestamp(t_posix_s, UTC).isoformat()[:-6]  # without "+00:00"


def datetimes(t_posix_s: np.ndarray) -> list[datetime]:
    """Naive-UTC datetimes (microseconds) of many POSIX times at once; the server writes
    them as RFC 3339 with a ``Z`` (orjson ``OPT_NAIVE_UTC | OPT_UTC_Z``), as :func:`iso`."""
    us = np.round(np.asarray(t_posix_s, np.float64) * 1e6).astype(np.int64)
    return us.astype("datetime64[us]").tolist()


def _text(t: datetime | str) -> str:
    return t if isinstance(t, str) else t.isoformat() + "Z"


# --- trajectories -----------------------------------------------------------------------


class Domain:
    """A wind field's extent, read once on the host (latitude and longitude ranges [deg],
    time range [POSIX s], top of the wind data [m]; None where unbounded)."""

    def __init__(self, winds: Any):
        self.lat = getattr(winds, "lat_range_deg", None)
        self.lon = getattr(winds, "lon_range_deg", None)
        self.time = winds.time_range_posix_s
        self.top_m = _wind_top_m(winds)
        self.text = winds.describe_domain() if hasattr(winds, "describe_domain") else ""

    def contains(self, lat: float, lon: float) -> bool:
        if self.lat is not None and not (self.lat[0] - 1e-9 <= lat <= self.lat[1] + 1e-9):
            return False
        if self.lon is not None:
            return (lon - self.lon[0]) % 360.0 <= (self.lon[1] - self.lon[0]) + 1e-9
        return True

    def inside(self, out: FlightOut) -> np.ndarray:
        """Per point of a flight: inside the latitude, longitude and time ranges."""
        ok = np.ones(out.t_s.shape, bool)
        if self.lat is not None:
            ok &= (out.lat_deg >= self.lat[0] - 1e-6) & (out.lat_deg <= self.lat[1] + 1e-6)
        if self.lon is not None:
            rel = (out.lon_deg - self.lon[0]) % 360.0
            ok &= rel <= (self.lon[1] - self.lon[0]) + 1e-6
        if self.time is not None:
            t = out.row.launch_posix_s + out.t_s
            ok &= (t >= self.time[0] - 1e-3) & (t <= self.time[1] + 1e-3)
        return ok


def clip_to_winds(out: FlightOut, domain: Domain) -> tuple[FlightOut, bool]:
    """The flight cut at its last point inside the wind data, and whether it left it
    (or stopped at the end of the data before landing)."""
    ok = domain.inside(out)
    left = out.left_domain or out.time_bound or not bool(ok.all())
    if ok.all() or not ok[0]:
        return out, left
    n = int(np.argmin(ok))  # first point outside
    cut = FlightOut(
        out.row,
        out.t_s[:n],
        out.lat_deg[:n],
        out.lon_deg[:n],
        out.alt_m[:n],
        out.phase[:n],
        out.split if out.split is not None and out.split < n else None,
        False,
        True,
        out.time_bound,
    )
    return cut, True


def _points(out: FlightOut) -> list[dict[str, Any]]:
    t = datetimes(out.row.launch_posix_s + out.t_s)
    lat = out.lat_deg.tolist()
    lon = (out.lon_deg % 360.0).tolist()
    alt = out.alt_m.tolist()
    return [
        {"datetime": d, "latitude": a, "longitude": o, "altitude": z}
        for d, a, o, z in zip(t, lat, lon, alt, strict=True)
    ]


def stages(out: FlightOut) -> list[dict[str, Any]]:
    """Tawhiri's ``prediction``: ``ascent`` + ``descent`` (standard) or ``ascent`` +
    ``float``, sharing the burst / float-reached point. A flight that never burst (or
    never reached its float) has everything in ``ascent`` and a one-point second stage."""
    second = "float" if out.row.profile == "float" else "descent"
    n = len(out.t_s)
    cut = out.split if out.split is not None else n - 1
    pts = _points(out)
    return [
        {"stage": "ascent", "trajectory": pts[: cut + 1]},
        {"stage": second, "trajectory": pts[cut:n]},
    ]


ALTITUDE_TOO_HIGH = (
    "The altitude went too high, above the max forecast wind. Wind data will be unreliable"
)
LEFT_WIND_DATA = (
    "The flight left the wind data (its area or its time range) before it {what}; the "
    "trajectory ends at its last point inside the data"
)


def warnings(out: FlightOut, domain: Domain, left: bool) -> dict[str, Any]:
    """Tawhiri's ``warnings`` object: ``altitude_too_high`` (points above the wind data's
    top, as Tawhiri counts them) and habjax's ``left_wind_data``; absent when zero."""
    w: dict[str, Any] = {}
    top = domain.top_m
    if top is not None:
        n = int(np.count_nonzero(out.alt_m > top + 1e-3))
        if n:
            w["altitude_too_high"] = {"count": n, "description": ALTITUDE_TOO_HIGH}
    if left:
        what = {"float": "reached its stop time", "reverse": "reached the ground"}.get(
            out.row.profile, "landed"
        )
        w["left_wind_data"] = {"count": 1, "description": LEFT_WIND_DATA.format(what=what)}
    return w


def _wind_top_m(winds: Any) -> float | None:
    shape = getattr(winds, "shape", None)
    if not isinstance(shape, dict) or "altitudes" not in shape or shape["altitudes"] < 2:
        return None
    z0 = float(np.asarray(winds.z0_m))
    dz = float(np.asarray(winds.dz_m))
    return z0 + (shape["altitudes"] - 1) * dz


# --- CSV and KML (the SondeHub fork's layouts) --------------------------------------------


def _lon180(x: float) -> float:
    return x - 360.0 if x > 180.0 else x


def filename(doc: Mapping[str, Any], ext: str) -> str:
    """The fork's attachment name: ``YYYYmmdd-HHMMSSZ_lat_lon_profile_YYYYmmddHHZ.ext``."""
    req = doc["request"]
    start = datetime.fromisoformat(req["launch_datetime"].replace("Z", "+00:00"))
    ds = datetime.fromisoformat(req["dataset"].replace("Z", "+00:00"))
    return (
        f"{start:%Y%m%d-%H%M%SZ}_{req['launch_latitude']:.4f}_{req['launch_longitude']:.4f}_"
        f"{req['profile']}_{ds:%Y%m%d%HZ}.{ext}"
    )


def format_csv(doc: Mapping[str, Any]) -> str:
    """``datetime,latitude,longitude,altitude`` rows of every stage (5, 5, 1 decimals)."""
    rows = ["datetime,latitude,longitude,altitude"]
    for stage in doc["prediction"]:
        for p in stage["trajectory"]:
            rows.append(
                f"{_text(p['datetime'])},{p['latitude']:.5f},{_lon180(p['longitude']):.5f},"
                f"{p['altitude']:.1f}"
            )
    return "\n".join(rows) + "\n"


def _placemark(name: str, what: str, p: Mapping[str, Any]) -> str:
    lon = _lon180(p["longitude"])
    return (
        f"\n<Placemark>\n<name>{name}</name>\n<description>{what} at {p['latitude']:.5f},"
        f"{lon:.5f}, at {_text(p['datetime'])}.</description>\n<Point><altitudeMode>absolute"
        f"</altitudeMode><coordinates>{lon:.5f},{p['latitude']:.5f},{p['altitude']:.1f}"
        "</coordinates></Point>\n</Placemark>\n"
    )


def format_kml(doc: Mapping[str, Any]) -> str:
    """KML 2.2: the flight path (LineString, absolute altitudes) and the launch, burst /
    float start / prediction end (or, reverse: start and predicted launch) placemarks."""
    req, pred = doc["request"], doc["prediction"]
    coords = "".join(
        f"{_lon180(p['longitude']):.5f},{p['latitude']:.5f},{p['altitude']:.1f}\n"
        for s in pred
        for p in s["trajectory"]
    )
    site = f"{req['launch_latitude']:.4f},{req['launch_longitude']:.4f}"
    first, top, last = (
        pred[0]["trajectory"][0],
        pred[0]["trajectory"][-1],
        pred[-1]["trajectory"][-1],
    )
    if req["profile"] == PROFILE_FLOAT:
        line = f"Ascent rate: {req['ascent_rate']:.1f}, with float at {req['float_altitude']:.1f}m."
        info = (
            f"Flight Data for start time {req['launch_datetime']}, at site: {site}, float "
            f"profile, with {req['float_altitude']:.1f}m float."
        )
        marks = (
            _placemark("Balloon Launch", "Balloon launch", first)
            + _placemark("Float Start", "Float start", top)
            + _placemark("Prediction End", "Prediction end", last)
        )
    elif req["profile"] == PROFILE_REVERSE:
        line = (
            f"Reverse Prediction with ascent rate: {req['ascent_rate']:.1f}, with start "
            f"altitude at {req['launch_altitude']:.1f}m."
        )
        info = (
            f"Reverse prediction for start time {req['launch_datetime']}, at start point: "
            f"{site} at {req['launch_altitude']:.4f}m altitude."
        )
        marks = _placemark("Start", "Start", first) + _placemark(
            "Launch Prediction", "Launch predicted", last
        )
    else:
        line = (
            f"Ascent rate: {req['ascent_rate']:.1f}, descent rate: {req['descent_rate']:.1f}, "
            f"with burst at {req['burst_altitude']:.1f}m."
        )
        info = (
            f"Flight Data for start time {req['launch_datetime']}, at site: {site}, standard "
            "flight profile."
        )
        marks = (
            _placemark("Balloon Launch", "Balloon launch", first)
            + _placemark("Balloon Burst", "Balloon burst", top)
            + _placemark("Balloon Landing", "Balloon landing", last)
        )
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n<kml xmlns="http://www.opengis.net/kml/2.2">\n'
        f"<Document>\n<name>Flight Path</name>\n<description>{info}</description>\n"
        '<Style id="yellowPoly">\n<LineStyle>\n<color>7f00ffff</color>\n<width>4</width>\n'
        "</LineStyle>\n<PolyStyle>\n<color>7f00ff00</color>\n</PolyStyle>\n</Style>\n"
        f"<Placemark>\n<name>Flight path</name>\n<description>{line}</description>\n"
        "<styleUrl>#yellowPoly</styleUrl>\n<LineString>\n<extrude>1</extrude>\n"
        "<tesselate>1</tesselate>\n<altitudeMode>absolute</altitudeMode>\n<coordinates>\n"
        f"{coords}\n</coordinates>\n</LineString></Placemark>\n{marks}\n</Document></kml>\n"
    )
