"""Prediction writers: habjax JSON, Tawhiri JSON, GeoJSON, KML, CSV, and atomic files.

Every writer takes a :class:`habjax.prediction.Prediction` (one deterministic flight) or an
:class:`habjax.prediction.EnsemblePrediction` (the nominal flight plus its members and
landing dispersion) and returns text; :func:`render` picks one by name (``png`` goes
through :mod:`habjax.plot`). Conventions:

* ``json``: habjax's own document, :meth:`Prediction.to_dict` /
  :meth:`EnsemblePrediction.to_dict` plus the trajectory, with ``format`` and
  ``format_version`` keys. Non-finite numbers become ``null`` (strict JSON).
* ``tawhiri-json``: the response of CUSF Tawhiri's ``GET /api/v1/`` (Tawhiri 0.2.0
  ``tawhiri/api.py`` and ``docs/api.rst``, "Responses"): ``request`` (the request with
  defaults filled in, ``version`` 1, RFC 3339 datetimes, ``dataset``), ``prediction`` (a
  list of stages ``{"stage", "trajectory"}``, ``ascent`` + ``descent`` for the standard
  profile, ``ascent`` + ``float`` for the float profile, each a list of
  ``{"datetime", "latitude", "longitude", "altitude"}`` points, consecutive stages
  sharing their boundary point, longitudes in 0..360 as Tawhiri's solver writes them)
  and ``metadata`` (``start_datetime``, ``complete_datetime``). For an ensemble an extra
  ``ensemble`` key holds the landing dispersion as GeoJSON (Tawhiri clients ignore it).
* ``geojson`` (RFC 7946): a FeatureCollection of the trajectory (LineString of
  ``[lon, lat, alt]``), launch / burst / landing points and, for ensembles, the member
  landing points (MultiPoint), the mean, the covariance ellipses and the KDE contours
  (Polygon / MultiPolygon, closed counter-clockwise rings).
* ``kml`` (OGC KML 2.2): the same content for Google Earth (absolute altitudes),
  written by :mod:`habjax.io.kml`.
* ``csv``: one row per member (one row for a deterministic flight).

:func:`atomic_write` (from :mod:`habjax.io.files`, the one home of safe writes) writes a
file through a temporary file in the same directory and ``os.replace``, so a reader (or a
crash) never sees a half-written file.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from habjax.catalogue import FORMATS
from habjax.io.files import atomic_write
from habjax.outcome import dispersion_mask, outcome
from habjax.state import ASCENT, FLOAT

if TYPE_CHECKING:
    from habjax.prediction import EnsemblePrediction, Prediction

__all__ = [
    "FORMATS",
    "SUFFIX_FORMATS",
    "TAWHIRI_API_VERSION",
    "jsonable",
    "dumps",
    "atomic_write",
    "prediction_json",
    "tawhiri_stages",
    "tawhiri_request",
    "tawhiri_response",
    "dispersion_features",
    "geojson",
    "members_csv",
    "render",
]

SUFFIX_FORMATS = {
    ".json": "json",
    ".geojson": "geojson",
    ".kml": "kml",
    ".csv": "csv",
    ".png": "png",
}
TAWHIRI_API_VERSION = 1
TAWHIRI_PROFILES = {"standard": "standard_profile", "float": "float_profile"}
JSON_FORMAT_VERSION = 1
MAX_MEMBER_POINTS = 10_000  # member landings written to GeoJSON (a fixed subsample above)


# --------------------------------------------------------------------------------------
# Plumbing
# --------------------------------------------------------------------------------------


def jsonable(obj: Any) -> Any:
    """A copy of ``obj`` that :func:`json.dumps` writes as strict JSON: NumPy scalars and
    arrays become Python numbers and lists, non-finite floats become None."""
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.bool_ | bool):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        x = float(obj)
        return x if math.isfinite(x) else None
    return obj


def dumps(obj: Any, indent: int | None = 2) -> str:
    """Strict JSON text of ``obj`` (see :func:`jsonable`), newline-terminated."""
    return json.dumps(jsonable(obj), indent=indent, allow_nan=False) + "\n"


def _split(pred: Prediction | EnsemblePrediction) -> tuple[Prediction, EnsemblePrediction | None]:
    from habjax.prediction import EnsemblePrediction

    if isinstance(pred, EnsemblePrediction):
        return pred.deterministic, pred
    return pred, None


def _wrap180(lon: Any) -> Any:
    return (np.asarray(lon, np.float64) + 180.0) % 360.0 - 180.0


def _trajectory_arrays(det: Prediction) -> dict[str, np.ndarray]:
    """t [s since launch], lat, lon [-180, 180), alt [m], phase of the saved path; when no
    trajectory was saved, the launch / burst / end points stand in for it."""
    if det.trajectory is not None and len(det.trajectory["t_s"]) > 0:
        tr = det.trajectory
        return {
            "t_s": np.asarray(tr["t_s"], np.float64),
            "lat": np.asarray(tr["lat_deg"], np.float64),
            "lon": _wrap180(tr["lon_deg"]),
            "alt": np.asarray(tr["alt_m"], np.float64),
            "phase": np.asarray(tr["phase"]),
        }
    pts = [(0.0, det.launch.latitude_deg, det.launch.longitude_deg, det.launch.altitude_m, 0)]
    for p, ph in ((det.burst, 2), (det.end, 3)):
        if p is not None:
            pts.append((p["time_s"], p["latitude"], p["longitude"], p["altitude"], ph))
    a = np.array(pts, np.float64)
    return {
        "t_s": a[:, 0],
        "lat": a[:, 1],
        "lon": _wrap180(a[:, 2]),
        "alt": a[:, 3],
        "phase": a[:, 4].astype(int),
    }


def _iso(t_posix_s: float) -> str:
    from habjax.prediction import iso

    return iso(t_posix_s)


# --------------------------------------------------------------------------------------
# habjax JSON
# --------------------------------------------------------------------------------------


def prediction_json(pred: Prediction | EnsemblePrediction, *, trajectory: bool = True) -> dict:
    """habjax's JSON document: inputs, burst, landing, flight time, flags, and for an
    ensemble its dispersion (mean, ellipses, contours, CEP); plus the trajectory as
    parallel arrays (seconds since launch, deg, deg, m) when ``trajectory``."""
    det, ens = _split(pred)
    out: dict[str, Any] = {"format": "habjax", "format_version": JSON_FORMAT_VERSION}
    out |= ens.to_dict() if ens is not None else det.to_dict()
    if trajectory:
        tr = _trajectory_arrays(det)
        out["trajectory"] = {
            "time_s": tr["t_s"],
            "latitude": tr["lat"],
            "longitude": tr["lon"],
            "altitude": tr["alt"],
        }
    return jsonable(out)


# --------------------------------------------------------------------------------------
# Tawhiri JSON
# --------------------------------------------------------------------------------------


def _tawhiri_point(t_posix_s: float, lat: float, lon: float, alt: float) -> dict[str, Any]:
    return {
        "datetime": _iso(t_posix_s),
        "latitude": float(lat),
        "longitude": float(lon) % 360.0,
        "altitude": float(alt),
    }


def tawhiri_stages(det: Prediction) -> list[dict[str, Any]]:
    """Tawhiri's ``prediction`` fragment of a deterministic flight: a list of
    ``{"stage": name, "trajectory": [points]}`` where consecutive stages share their
    boundary point (burst, or reaching the float altitude). Only stages flown are
    listed: a flight that did not burst has no ``descent`` stage."""
    tr = _trajectory_arrays(det)
    t0 = det.launch_posix_s
    pts = [
        _tawhiri_point(t0 + t, la, lo, al)
        for t, la, lo, al in zip(tr["t_s"], tr["lat"], tr["lon"], tr["alt"], strict=True)
    ]
    if det.flight.profile == "float":
        first = np.nonzero(tr["phase"] != ASCENT)[0]
        cut = int(first[0]) if first.size else len(pts) - 1
        reached = np.nonzero(tr["phase"] == FLOAT)[0]
        cut = int(reached[0]) if reached.size else cut
        return [
            {"stage": "ascent", "trajectory": pts[: cut + 1]},
            {"stage": "float", "trajectory": pts[cut:]},
        ]
    burst = det.burst
    if burst is None:  # no burst within the time bound: only the ascent was flown
        return [{"stage": "ascent", "trajectory": pts}]
    tb = burst["time_s"]
    bpt = _tawhiri_point(t0 + tb, burst["latitude"], burst["longitude"], burst["altitude"])
    ascent = [p for p, t in zip(pts, tr["t_s"], strict=True) if t < tb - 1e-6] + [bpt]
    descent = [bpt] + [p for p, t in zip(pts, tr["t_s"], strict=True) if t > tb + 1e-6]
    return [
        {"stage": "ascent", "trajectory": ascent},
        {"stage": "descent", "trajectory": descent},
    ]


def tawhiri_request(det: Prediction, dataset_posix_s: float | None = None) -> dict[str, Any]:
    """Tawhiri's ``request`` fragment for a flight: the launch and profile parameters
    under Tawhiri's names, ``version`` 1 and the dataset time (hour, RFC 3339)."""
    f = det.flight
    req: dict[str, Any] = {
        "version": TAWHIRI_API_VERSION,
        "launch_latitude": float(det.launch.latitude_deg),
        "launch_longitude": float(det.launch.longitude_deg) % 360.0,
        "launch_datetime": _iso(det.launch_posix_s),
        "launch_altitude": float(det.launch.altitude_m or 0.0),
        "profile": TAWHIRI_PROFILES.get(f.profile, f"{f.profile}_profile"),
        "ascent_rate": float(f.ascent_rate_m_s),
    }
    if f.profile == "float":
        from habjax.prediction import parse_time

        assert f.float_altitude_m is not None and f.stop_time is not None
        req["float_altitude"] = float(f.float_altitude_m)
        req["stop_datetime"] = _iso(parse_time(f.stop_time, "stop time"))
    else:
        req["burst_altitude"] = float(f.burst_altitude_m)
        req["descent_rate"] = float(f.descent_rate_m_s)
    t_ds = det.launch_posix_s if dataset_posix_s is None else dataset_posix_s
    req["dataset"] = _iso(math.floor(t_ds / 3600.0) * 3600.0)
    return req


def tawhiri_response(
    pred: Prediction | EnsemblePrediction,
    *,
    request: Mapping[str, Any] | None = None,
    dataset_posix_s: float | None = None,
    start_posix_s: float | None = None,
    complete_posix_s: float | None = None,
) -> dict[str, Any]:
    """The body of Tawhiri's ``GET /api/v1/`` response for this prediction (see the
    module docstring). ``request`` replaces the generated request fragment (the server
    passes the parsed query); times default to the launch time."""
    det, ens = _split(pred)
    req = dict(request) if request is not None else tawhiri_request(det, dataset_posix_s)
    start = det.launch_posix_s if start_posix_s is None else start_posix_s
    done = start if complete_posix_s is None else complete_posix_s
    out: dict[str, Any] = {
        "request": req,
        "prediction": tawhiri_stages(det),
        "metadata": {"start_datetime": _iso(start), "complete_datetime": _iso(done)},
    }
    if det.vehicle is not None:  # a learned vehicle: which file, fitted on which flights
        out["metadata"]["vehicle"] = det.vehicle
    warnings = (ens or det).warnings
    if warnings:  # as SondeHub's Tawhiri reports them: {type: {"description": ...}}
        out["warnings"] = {
            w.split(":", 1)[0]: {"description": w.split(":", 1)[1].strip()} for w in warnings
        }
    if ens is not None:
        out["ensemble"] = {"type": "FeatureCollection", "features": dispersion_features(ens)}
    return jsonable(out)


# --------------------------------------------------------------------------------------
# GeoJSON
# --------------------------------------------------------------------------------------


def _ring(latlon: np.ndarray) -> list[list[float]] | None:
    """A closed counter-clockwise GeoJSON ring ``[[lon, lat], ...]`` of an (n, 2) lat, lon
    polygon, or None when it has fewer than three distinct points."""
    a = np.asarray(latlon, np.float64)
    a = a[np.all(np.isfinite(a), axis=1)]
    if len(a) < 3:
        return None
    lon, lat = _wrap180(a[:, 1]), a[:, 0]
    if lon[0] != lon[-1] or lat[0] != lat[-1]:
        lon, lat = np.append(lon, lon[0]), np.append(lat, lat[0])
    if len(lon) < 4:
        return None
    area2 = np.sum(lon[:-1] * lat[1:] - lon[1:] * lat[:-1])  # shoelace, > 0: CCW
    if area2 < 0:
        lon, lat = lon[::-1], lat[::-1]
    return [[float(x), float(y)] for x, y in zip(lon, lat, strict=True)]


def _feature(geometry: dict | None, **properties: Any) -> dict[str, Any]:
    return {"type": "Feature", "geometry": geometry, "properties": properties}


def _point(lon: float, lat: float, alt: float | None = None) -> dict[str, Any]:
    c = [float(_wrap180(lon)), float(lat)]
    if alt is not None:
        c.append(float(alt))
    return {"type": "Point", "coordinates": c}


def _member_subsample(n: int, limit: int) -> np.ndarray:
    if n <= limit:
        return np.arange(n)
    return np.sort(np.random.default_rng(0).choice(n, limit, replace=False))


def dispersion_features(ens: EnsemblePrediction, max_points: int = MAX_MEMBER_POINTS) -> list[dict]:
    """GeoJSON features of an ensemble's landing: mean point (with CEP and counts),
    member landings (MultiPoint, at most ``max_points``, a fixed subsample), the
    covariance ellipses and the KDE highest-density contours."""
    d = ens.dispersion
    feats = [
        _feature(
            _point(d.mean_lon_deg, d.mean_lat_deg),
            kind="landing_mean",
            members=d.n_members,
            landed=d.n_landed,
            cep50_m=d.cep50_m,
            cep90_m=d.cep90_m,
            cep50_about_deterministic_m=d.cep50_about_deterministic_m,
            cep90_about_deterministic_m=d.cep90_about_deterministic_m,
        )
    ]
    r = ens.run.results
    ok = dispersion_mask(r.ended, r.left_domain)
    ok &= np.isfinite(r.land_lat_deg) & np.isfinite(r.land_lon_deg)
    lat, lon = np.asarray(r.land_lat_deg)[ok], np.asarray(r.land_lon_deg)[ok]
    sel = _member_subsample(len(lat), max_points)
    if sel.size:
        feats.append(
            _feature(
                {
                    "type": "MultiPoint",
                    "coordinates": [
                        [float(x), float(y)]
                        for x, y in zip(_wrap180(lon[sel]), lat[sel], strict=True)
                    ],
                },
                kind="member_landings",
                count=int(sel.size),
                of=int(len(lat)),
            )
        )
    for e in d.ellipses:
        ring = _ring(e.polygon_latlon)
        if ring is None:
            continue
        feats.append(
            _feature(
                {"type": "Polygon", "coordinates": [ring]},
                kind="ellipse",
                label=e.label,
                probability=e.probability,
                semi_major_m=e.semi_major_m,
                semi_minor_m=e.semi_minor_m,
                azimuth_deg=e.azimuth_deg,
            )
        )
    for c in d.contours:
        rings = [rg for rg in (_ring(p) for p in c.polygons_latlon) if rg is not None]
        if not rings:
            continue
        feats.append(
            _feature(
                {"type": "MultiPolygon", "coordinates": [[rg] for rg in rings]},
                kind="contour",
                probability=c.probability,
            )
        )
    return feats


def geojson(pred: Prediction | EnsemblePrediction, max_points: int = MAX_MEMBER_POINTS) -> dict:
    """RFC 7946 FeatureCollection of a prediction (see the module docstring)."""
    det, ens = _split(pred)
    tr = _trajectory_arrays(det)
    coords = [
        [float(lo), float(la), float(al)]
        for lo, la, al in zip(tr["lon"], tr["lat"], tr["alt"], strict=True)
    ]
    if len(coords) == 1:
        coords.append(list(coords[0]))
    feats = [
        _feature(
            {"type": "LineString", "coordinates": coords},
            kind="trajectory",
            profile=det.flight.profile,
            outcome=det.outcome,
            warnings=(ens or det).warnings,
            winds=det.wind_source,
            vehicle=det.vehicle,
            flight_time_s=float(det.result["flight_time_s"]),
        ),
        _feature(
            _point(det.launch.longitude_deg, det.launch.latitude_deg, det.launch.altitude_m),
            kind="launch",
            datetime=_iso(det.launch_posix_s),
        ),
    ]
    end_kind = {"landed": "landing", "float_ended": "float_end"}.get(det.outcome, "flight_end")
    for kind, p in (("burst", det.burst), (end_kind, det.end)):
        if p is not None:
            feats.append(
                _feature(
                    _point(p["longitude"], p["latitude"], p["altitude"]),
                    kind=kind,
                    datetime=p["datetime"],
                    time_s=p["time_s"],
                    **({"outcome": det.outcome} if kind == "flight_end" else {}),
                )
            )
    if ens is not None:
        feats += dispersion_features(ens, max_points)
    return jsonable({"type": "FeatureCollection", "features": feats})


# --------------------------------------------------------------------------------------
# CSV
# --------------------------------------------------------------------------------------

CSV_COLUMNS = (
    "member",
    "outcome",
    "ended",
    "landed",
    "left_domain",
    "burst",
    "burst_failed",
    "land_latitude",
    "land_longitude",
    "land_altitude_m",
    "land_time_s",
    "end_latitude",
    "end_longitude",
    "end_altitude_m",
    "flight_time_s",
    "burst_latitude",
    "burst_longitude",
    "burst_altitude_m",
    "burst_time_s",
    "max_altitude_m",
)
_CSV_SOURCES = {
    "end_latitude": "land_lat_deg",
    "end_longitude": "land_lon_deg",
    "end_altitude_m": "land_alt_m",
    "land_latitude": "land_lat_deg",
    "land_longitude": "land_lon_deg",
    "land_altitude_m": "land_alt_m",
    "land_time_s": "land_t_s",
    "burst_latitude": "burst_lat_deg",
    "burst_longitude": "burst_lon_deg",
    "burst_altitude_m": "burst_alt_m",
    "burst_time_s": "burst_t_s",
    "max_altitude_m": "max_alt_m",
}


def _csv_value(x: Any) -> str:
    if isinstance(x, bool | np.bool_):
        return "1" if x else "0"
    if isinstance(x, int | np.integer):
        return str(int(x))
    v = float(x)
    return "" if not math.isfinite(v) else repr(round(v, 7))


def members_csv(pred: Prediction | EnsemblePrediction) -> str:
    """One CSV row per member (a single row, member 0, for a deterministic flight).
    Times are seconds since that member's own launch; empty cells are "not reached":
    ``land_*`` only for a member that ended (landed, or a float at its stop time),
    ``end_*`` always (the last point), ``outcome`` as :func:`habjax.outcome.outcome`."""
    det, ens = _split(pred)
    src: Mapping[str, Any] = ens.members if ens is not None else det.result
    n = len(np.atleast_1d(src["land_lat_deg"]))
    names = [c for c in CSV_COLUMNS[1:] if c != "outcome"]
    cols = {c: np.atleast_1d(np.asarray(src[_CSV_SOURCES.get(c, c)])) for c in names}
    ended = cols["ended"].astype(bool)
    for c in ("land_latitude", "land_longitude", "land_altitude_m", "land_time_s"):
        cols[c] = np.where(ended, cols[c], np.nan)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for i in range(n):
        flags = {k: cols[k][i] for k in ("landed", "ended", "burst", "burst_failed")}
        row = {c: _csv_value(cols[c][i]) for c in names} | {"outcome": outcome(flags)}
        w.writerow([str(i)] + [row[c] for c in CSV_COLUMNS[1:]])
    return buf.getvalue()


# --------------------------------------------------------------------------------------
# Dispatch
# --------------------------------------------------------------------------------------


def render(
    pred: Prediction | EnsemblePrediction,
    fmt: str,
    *,
    width_px: int = 1200,
    height_px: int = 800,
    dpi: float = 100.0,
    tawhiri_times: Sequence[float] | None = None,
    dataset_posix_s: float | None = None,
    terrain: Any = None,
) -> str | bytes:
    """The prediction in format ``fmt`` (one of :data:`FORMATS`): text, or PNG bytes.

    ``width_px``/``height_px``/``dpi`` size the PNG (``terrain``: its hillshade on the
    maps, :func:`habjax.plot.plot_prediction`); ``tawhiri_times`` is the
    ``(start, complete)`` POSIX pair for Tawhiri's metadata; ``dataset_posix_s`` the
    wind dataset's time for its request fragment.
    """
    if fmt == "json":
        return dumps(prediction_json(pred))
    if fmt == "tawhiri-json":
        st = tawhiri_times or (None, None)
        return dumps(
            tawhiri_response(
                pred, dataset_posix_s=dataset_posix_s, start_posix_s=st[0], complete_posix_s=st[1]
            )
        )
    if fmt == "geojson":
        return dumps(geojson(pred), indent=None)
    if fmt == "kml":
        from habjax.io.kml import kml

        return kml(pred)
    if fmt == "csv":
        return members_csv(pred)
    if fmt == "png":
        from habjax.plot import png_bytes

        return png_bytes(pred, width_px=width_px, height_px=height_px, dpi=dpi, terrain=terrain)
    raise ValueError(f"format: unknown {fmt!r}; allowed: {', '.join(FORMATS)}")
