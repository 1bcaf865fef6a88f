"""Edge of Space Sciences flight logs and the eosstracker flight summaries."""

from __future__ import annotations

import ast
import csv
import datetime as _dt
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from habjax.io.files import excerpt
from habjax.io.telemetry.table import (
    FT3_TO_M3,
    FT_TO_M,
    HPA_TO_PA,
    LB_TO_KG,
    MILE_TO_M,
    MPH_TO_M_S,
    ZERO_C_K,
    Telemetry,
    _fail,
    _norm_header,
    _numeric,
    _read_csv_strings,
)

_EOSS_COLUMNS = {
    "time": "time",
    "fix": "fix",
    "sats": "sats",
    "baro pressure": "baro_pressure_hpa",
    "baro altitude": "baro_altitude_ft",
    "gps altitude": "gps_altitude_ft",
    "speed (mph)": "speed_mph",
    "heading": "heading_deg",
    "horiz accuracy": "horiz_accuracy",
    "vertical accuracy": "vertical_accuracy",
    "pdop": "pdop",
    "latitude": "lat",
    "longitude": "lon",
    "int temp f": "internal_temp_f",
    "battery v": "battery_v",
}
_EOSS_REQUIRED = ("time", "latitude", "longitude", "gps altitude")
_FLIGHT_RE = re.compile(r"(EOSS-\d+)", re.IGNORECASE)


@dataclass(frozen=True)
class FlightMetadata:
    """One flight of the eosstracker ``metadata.csv``, in SI units.

    Weights are masses [kg] (the file's pounds). ``neck_lift_kg`` is the lift measured at
    the balloon neck; ``gross_lift_kg = neck_lift_kg + balloon_mass_kg`` equals
    ``lift_factor * gross_mass_kg`` in every row (the file's lift factor is total lift over
    total mass). ``h2_fill_m3`` is the hydrogen fill converted from the file's ``h2fill``,
    which is in *standard cubic feet*: the implied lift per unit of fill,
    ``gross_lift_kg / h2_fill_m3``, is 1.185 kg/m^3 in every flight, the net lift of one
    cubic metre of hydrogen at 1 atm and about 5 C (``(M_air - M_H2) p / (R T)`` = 1.203
    kg/m^3 at 0 C, 1.140 at 15 C). Litres or cubic metres would be off by 28x or 35x.
    Distances in the file are statute miles (launch-to-landing great circle agrees).
    """

    flight: str
    date: _dt.date
    beacons: tuple[str, ...]
    balloon_size_g: float  # nominal latex balloon size (its mass) [g]
    lift_factor: float  # total lift / total mass [-]
    h2_fill_m3: float  # hydrogen fill, standard volume [m^3] (file: standard ft^3)
    max_altitude_m: float
    num_points: int  # APRS position packets received
    flight_time_s: float  # launch to landing [s]
    range_distance_m: float
    client_mass_kg: float
    eoss_mass_kg: float
    parachute_mass_kg: float
    neck_load_kg: float  # everything hanging below the neck (client + eoss + parachute)
    balloon_mass_kg: float
    gross_mass_kg: float  # neck load + balloon
    neck_lift_kg: float
    launch_lat_deg: float
    launch_lon_deg: float
    launch_alt_m: float
    landing_lat_deg: float
    landing_lon_deg: float
    landing_alt_m: float
    landing_distance_from_launch_m: float

    @property
    def gross_lift_kg(self) -> float:
        """Total lift of the hydrogen [kg]: neck lift plus the balloon it also carries."""
        return self.neck_lift_kg + self.balloon_mass_kg

    @property
    def free_lift_kg(self) -> float:
        """Neck lift minus neck load [kg] (what makes the balloon climb)."""
        return self.neck_lift_kg - self.neck_load_kg

    @property
    def h2_lift_density_kg_m3(self) -> float:
        """Gross lift per standard cubic metre of hydrogen fill [kg/m^3]."""
        return self.gross_lift_kg / self.h2_fill_m3


def _num(row: Mapping[str, str], key: str, scale: float = 1.0) -> float:
    raw = str(row.get(key, "") or "").strip()
    m = re.match(r"^[-+]?\d*\.?\d+(?:[eE][-+]?\d+)?", raw)
    return float(m.group(0)) * scale if m else math.nan


def read_eoss_metadata(path: str | Path) -> dict[str, FlightMetadata]:
    """Read an eosstracker flight ``metadata.csv`` into ``{flight name: FlightMetadata}``.

    Columns as transcribed in ``../shared/data/flights/eoss/metadata.csv`` (PROVENANCE.md):
    weights in pounds, altitudes in feet, distances in miles, ``h2fill`` in standard cubic
    feet (see :class:`FlightMetadata` for how that was established).

    Raises:
        TelemetryError: unreadable file, or no ``flight`` / ``day`` column.
    """
    path = Path(path)
    src = str(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise _fail(src, f"cannot read metadata: {exc}") from exc
    if not rows or "flight" not in rows[0] or "day" not in rows[0]:
        raise _fail(src, "not an EOSS metadata file (needs 'flight' and 'day' columns)")
    out: dict[str, FlightMetadata] = {}
    for row in rows:
        name = str(row["flight"]).strip()
        try:
            day = _dt.date.fromisoformat(str(row["day"]).strip())
        except ValueError as exc:
            raise _fail(src, f"flight {name}: bad day {row['day']!r}") from exc
        try:
            beacons = tuple(str(b) for b in ast.literal_eval(row.get("beacons", "[]") or "[]"))
        except (ValueError, SyntaxError):
            beacons = tuple(b.strip(" '\"") for b in str(row.get("beacons", "")).split(","))
        num_points = _num(row, "numpoints")
        out[name] = FlightMetadata(
            flight=name,
            date=day,
            beacons=beacons,
            balloon_size_g=_num(row, "balloonsize"),
            lift_factor=_num(row, "liftfactor"),
            h2_fill_m3=_num(row, "h2fill", FT3_TO_M3),
            max_altitude_m=_num(row, "maxaltitude", FT_TO_M),
            num_points=int(num_points) if math.isfinite(num_points) else -1,
            flight_time_s=_num(row, "flighttime_secs"),
            range_distance_m=_num(row, "range_distance_traveled", MILE_TO_M),
            client_mass_kg=_num(row, "weights.client", LB_TO_KG),
            eoss_mass_kg=_num(row, "weights.eoss", LB_TO_KG),
            parachute_mass_kg=_num(row, "weights.parachute", LB_TO_KG),
            neck_load_kg=_num(row, "weights.neckload", LB_TO_KG),
            balloon_mass_kg=_num(row, "weights.balloon", LB_TO_KG),
            gross_mass_kg=_num(row, "weights.gross", LB_TO_KG),
            neck_lift_kg=_num(row, "weights.necklift", LB_TO_KG),
            launch_lat_deg=_num(row, "launch_location.latitude"),
            launch_lon_deg=_num(row, "launch_location.longitude"),
            launch_alt_m=_num(row, "launch_location.altitude", FT_TO_M),
            landing_lat_deg=_num(row, "landing_location.latitude"),
            landing_lon_deg=_num(row, "landing_location.longitude"),
            landing_alt_m=_num(row, "landing_location.altitude", FT_TO_M),
            landing_distance_from_launch_m=_num(
                row, "landing_location.distance_from_launch", MILE_TO_M
            ),
        )
    return out


def _as_date(date: str | _dt.date | _dt.datetime, src: str) -> _dt.date:
    if isinstance(date, _dt.datetime):
        return date.date()
    if isinstance(date, _dt.date):
        return date
    try:
        return _dt.date.fromisoformat(str(date).strip()[:10])
    except ValueError as exc:
        raise _fail(src, f"date must be YYYY-MM-DD, got {date!r}") from exc


def _header_row(path: Path) -> list[str] | None:
    """The first non-blank CSV row of ``path`` (None when unreadable: the full read
    reports why). A file that is no CSV (a one-line JSON log has 10^5 "columns", which
    pandas takes a minute to de-duplicate) is told from its header alone."""
    try:
        with path.open(encoding="utf-8-sig", newline="") as fh:
            return next((row for row in csv.reader(fh) if row), [])
    except (OSError, UnicodeDecodeError, csv.Error):
        return None


def _eoss_columns(names: list[str], src: str) -> dict[str, str]:
    """EOSS column key -> header name among ``names``; TelemetryError naming the missing
    required columns."""
    cols: dict[str, str] = {}
    for c in names:
        key = _norm_header(c)
        if key in _EOSS_COLUMNS and _EOSS_COLUMNS[key] not in cols:
            cols[_EOSS_COLUMNS[key]] = c
    missing = [m for m in _EOSS_REQUIRED if _EOSS_COLUMNS[m] not in cols]
    if missing:
        raise _fail(src, f"missing EOSS columns {missing} (found {excerpt(list(names), 80)})")
    return cols


def read_eoss_csv(
    path: str | Path,
    date: str | _dt.date | _dt.datetime | None = None,
    metadata: str | Path | Mapping[str, FlightMetadata] | None = None,
    *,
    max_pdop: float = 6.0,
    max_accuracy: float = 50.0,
) -> Telemetry:
    """Read an EOSS 1 Hz flight log (CSV with a UTF-8 BOM) into a :class:`Telemetry`.

    Columns (header spellings vary, normalised by lower-casing, ``_`` -> space): ``Time``
    (``HH:MM:SS`` UTC), ``Fix``, ``Sats``, ``Baro Pressure`` [hPa], ``Baro altitude`` and
    ``GPS altitude`` [ft], ``Speed (MPH)``, ``Heading``, ``Horiz``/``Vertical accuracy``,
    ``pDOP``, ``Latitude``, ``Longitude``, ``Int Temp F`` [F], ``battery V``.

    Args:
        path: the CSV file.
        date: UTC date of the first row (YYYY-MM-DD, ``date`` or ``datetime``). When None
            it is looked up by the flight name in the file name (``EOSS-322-22.csv`` ->
            ``EOSS-322``) in ``metadata`` (a path or the dict of :func:`read_eoss_metadata`)
            or, when that is None, in ``metadata.csv`` beside the file. Times that fall
            back by more than 12 h roll over to the next day.
        max_pdop: fixes with a larger position dilution of precision are dropped [-].
        max_accuracy: fixes whose logged horizontal or vertical accuracy exceeds this are
            dropped (units as logged by the tracker; EOSS does not document them).

    Returns:
        ``alt_m`` from GPS altitude; ``pressure_pa`` from the barometer (invalid readings,
        e.g. 0 or negative, are NaN); ``temperature_k`` None: the logged temperature is
        inside the payload box (heated electronics), not air temperature, so it is kept as
        ``extra["internal_temperature_k"]`` and nothing uses it as air temperature.
        Other extras: ``baro_altitude_m``, ``ground_speed_m_s``, ``heading_deg``, ``sats``,
        ``pdop``, ``battery_v``. ``meta`` holds ``flight``, ``date`` and ``metadata``
        (the flight's :class:`FlightMetadata`, or None).

    Raises:
        TelemetryError: unreadable file, missing columns, no date, no valid fix, garbage.
    """
    path = Path(path)
    src = str(path)
    head = _header_row(path)
    if head is not None:  # not an EOSS log: refused before pandas reads it
        _eoss_columns(head, src)
    df = _read_csv_strings(path)
    cols = _eoss_columns(list(df.columns), src)

    flight_m = _FLIGHT_RE.search(path.name)
    flight = flight_m.group(1).upper() if flight_m else None
    meta_entry: FlightMetadata | None = None
    table: Mapping[str, FlightMetadata] | None = None
    if isinstance(metadata, Mapping):
        table = metadata
    elif metadata is not None:
        table = read_eoss_metadata(metadata)
    elif (path.parent / "metadata.csv").exists():
        table = read_eoss_metadata(path.parent / "metadata.csv")
    if table is not None and flight is not None:
        meta_entry = table.get(flight)
    if date is None:
        if meta_entry is None:
            raise _fail(
                src,
                "no date: the log has HH:MM:SS only; pass date= or a metadata.csv "
                f"listing flight {flight or '(no EOSS-NNN in the file name)'}",
            )
        day = meta_entry.date
    else:
        day = _as_date(date, src)

    def col(key: str) -> np.ndarray:
        if key not in cols:
            return np.full(len(df), np.nan)
        return _numeric(df[cols[key]])

    tstr = df[cols["time"]].str.strip()
    parts = tstr.str.extract(r"^(\d{1,2}):(\d{2}):(\d{2}(?:\.\d*)?)$")
    hh = pd.to_numeric(parts[0], errors="coerce").to_numpy(np.float64)
    mm = pd.to_numeric(parts[1], errors="coerce").to_numpy(np.float64)
    ss = pd.to_numeric(parts[2], errors="coerce").to_numpy(np.float64)
    sod = hh * 3600.0 + mm * 60.0 + ss
    sod[~((hh < 24) & (mm < 60) & (ss < 61))] = np.nan
    nonblank = tstr.to_numpy() != ""
    if not np.isfinite(sod[nonblank]).any():
        raise _fail(src, "no row has a readable HH:MM:SS time")
    # Day rollover: in file order, a fall of more than 12 h means the clock passed midnight.
    good = np.isfinite(sod)
    days = np.zeros(sod.size)
    steps = np.diff(sod[good], prepend=sod[good][0])
    days[good] = np.cumsum(steps < -43200.0)
    midnight = _dt.datetime(day.year, day.month, day.day, tzinfo=_dt.UTC).timestamp()
    t = midnight + days * 86400.0 + sod

    lat, lon = col("lat"), col("lon")
    alt = col("gps_altitude_ft") * FT_TO_M
    valid = np.ones(len(df), dtype=bool)
    if "fix" in cols:
        valid &= col("fix") >= 3.0  # NMEA/u-blox fix type 3 = 3-D fix
    if "pdop" in cols:
        valid &= ~(col("pdop") > max_pdop)
    for key in ("horiz_accuracy", "vertical_accuracy"):
        if key in cols:
            valid &= ~(col(key) > max_accuracy)
    extra = {
        "baro_altitude_m": col("baro_altitude_ft") * FT_TO_M,
        "ground_speed_m_s": col("speed_mph") * MPH_TO_M_S,
        "heading_deg": col("heading_deg"),
        "sats": col("sats"),
        "pdop": col("pdop"),
        "internal_temperature_k": (col("internal_temp_f") - 32.0) * (5.0 / 9.0) + ZERO_C_K,
        "battery_v": col("battery_v"),
    }
    meta = {
        "format": "eoss",
        "flight": flight,
        "date": day.isoformat(),
        "metadata": meta_entry,
        "note": "extra['internal_temperature_k'] is inside the payload, not air temperature",
    }
    pressure = col("baro_pressure_hpa") * HPA_TO_PA if "baro_pressure_hpa" in cols else None
    return Telemetry.from_samples(
        t, lat, lon, alt, pressure, None, source=src, meta=meta, extra=extra, valid=valid
    )
