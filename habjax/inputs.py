"""The one table of habjax's inputs, and :class:`InputError`.

Every input a user can give habjax (a launch, a flight, an engine or ensemble setting, a
batch option) is declared here once, as an :class:`Input`: its name (Tawhiri's API name
where Tawhiri has one, ``launch_latitude``), unit, allowed range or choices, help text,
default, the attribute of :class:`~habjax.prediction.Launch` / :class:`~habjax.prediction.Flight`
it feeds, and whether ``habjax serve`` accepts it. Everything else is derived:

* the validation of ``Launch`` and ``Flight`` (:func:`check_fields`);
* the ``habjax`` command's flags (``--`` + the name with ``-`` for ``_``: see
  :mod:`habjax.cli.args`), their help, metavar, type, choices and defaults;
* the server's query parsing (:mod:`habjax.server_tawhiri`, Tawhiri's messages);
* the per-row columns of a batch sites CSV (:data:`CSV_COLUMNS`: every flight input;
  :data:`ROW_COLUMNS`: the run inputs a row may set, ``vehicle``).

A bad value raises :class:`InputError` (a ``ValueError``) carrying the input's name, the
value and what is allowed. The command line shows the flag (``--launch-latitude: 91.0
is outside the allowed range -90.0 to 90.0 degrees``, exit status 2), the server the
parameter (HTTP 400, ``Invalid value for parameter 'launch_latitude': ...``), each by
looking the name up here, never by parsing the message.

Adding an input
---------------
Add one :class:`Input` to ``_TABLE`` below, with ``field=`` naming the ``Launch`` /
``Flight`` attribute it feeds (add that attribute to the dataclass; the physics reads it
there), ``owner=`` the object it belongs to, and ``api=True`` if the server should
accept it. The flag, its help, the range check, the CLI and server error mapping and the
tests of ``tests/test_inputs.py`` (a bad value through the CLI and the server, generated
from this table) follow from that entry alone.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

__all__ = [
    "Input",
    "InputError",
    "INPUTS",
    "CSV_COLUMNS",
    "ROW_COLUMNS",
    "inputs_of",
    "check",
    "check_fields",
    "flag",
    "api_name",
    "allowed",
    "parse_time",
    "iso",
]

KINDS = ("float", "int", "time", "choice", "text")


class InputError(ValueError):
    """A bad input: ``field`` (a name of :data:`INPUTS`, or several when a combination is
    wrong), the ``value`` given and what is ``allowed``.

    ``str()`` is ``"<label>: <problem>"`` (``"launch latitude: 91.0 is outside the
    allowed range -90.0 to 90.0 degrees"``); front ends replace the label with their own
    name for ``fields`` (:func:`flag`, or the API name) and keep ``problem``.
    """

    def __init__(
        self,
        field: str | Sequence[str],
        value: Any,
        allowed: str,
        problem: str | None = None,
        label: str | None = None,
    ):
        self.fields: tuple[str, ...] = (field,) if isinstance(field, str) else tuple(field)
        self.field = self.fields[0]
        self.value = value
        self.allowed = allowed
        self.problem = problem or f"{value} is outside the allowed range {allowed}"
        inp = INPUTS.get(self.field)
        self.label = label or (inp.label if inp is not None else self.field.replace("_", " "))
        super().__init__(f"{self.label}: {self.problem}")


@dataclass(frozen=True)
class Input:
    """One input of habjax (see the module docstring).

    Attributes:
        name: the key; Tawhiri's query name where Tawhiri has the input. The CLI flag is
            ``--`` + ``name`` with ``-`` for ``_``.
        unit: unit of the value (``"deg"``, ``"m"``, ``"m/s"``, ``""`` ...).
        help: one line for ``--help`` (unit, range and default are appended).
        kind: ``"float"``, ``"int"``, ``"time"`` (ISO 8601 / RFC 3339 string, datetime or
            POSIX seconds), ``"choice"`` or ``"text"``.
        default: default value (``None``: optional, or chosen by habjax).
        lo, hi: inclusive range of a number (``None``: unbounded on that side).
        choices: the allowed values of a ``"choice"`` (a callable, so a lazy import).
        field: the ``Launch`` / ``Flight`` attribute fed by this input.
        owner: ``"launch"``, ``"flight"``, ``"run"`` (engine / ensemble) or ``"batch"``.
        api: accepted by ``habjax serve``'s ``/api/v1/``.
        api_name_: the server's name for it where that differs from ``name`` (errors about
            the winds name Tawhiri's ``dataset``).
        api_range: Tawhiri's own rule where it differs from ``lo``/``hi`` (``"x op y"``
            pieces as ``(lo, hi, lo_open, hi_open)``), e.g. longitudes ``[0, 360)``.
        label: the name in library messages (default: ``name`` with spaces).
        metavar: the value name shown in the CLI's help (default from the unit).
        group: the ``--help`` section.
        per_row: a run input that a batch sites CSV row may also set (a column of
            :data:`ROW_COLUMNS`; flight inputs are columns anyway).
    """

    name: str
    unit: str
    help: str
    kind: str = "float"
    default: Any = None
    lo: float | None = None
    hi: float | None = None
    choices: Callable[[], Sequence[str]] | None = None
    field: str | None = None
    owner: str = "flight"
    api: bool = False
    api_range: tuple[float, float, bool, bool] | None = None
    api_name_: str | None = None
    label_: str | None = None
    metavar: str | None = None
    group: str = "flight profile"
    per_row: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"Input {self.name}: kind must be one of {KINDS}")

    @property
    def label(self) -> str:
        return self.label_ or self.name.replace("_", " ")

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")

    @property
    def api_name(self) -> str:
        return self.api_name_ or self.name

    def allowed_choices(self) -> tuple[str, ...]:
        return tuple(self.choices()) if self.choices is not None else ()


def _gases() -> Sequence[str]:
    from habjax.catalogue import GASES

    return tuple(GASES)


def _balloons() -> Sequence[str]:
    from habjax.catalogue import BALLOON_CATALOGUE

    return tuple(sorted(BALLOON_CATALOGUE))


def _parachutes() -> Sequence[str]:
    from habjax.catalogue import PARACHUTE_TYPES

    return tuple(PARACHUTE_TYPES)


def _profiles() -> Sequence[str]:
    return ("standard", "float", "physics")


def _start_phases() -> Sequence[str]:
    return ("launch", "ascent", "float", "descent")


def _drag_laws() -> Sequence[str]:
    from habjax.catalogue import BALLOON_MODELS

    return BALLOON_MODELS


def _formats() -> Sequence[str]:
    from habjax.catalogue import FORMATS

    return tuple(FORMATS)


_LAUNCH = "launch (Tawhiri's parameter names)"
_PHYS = "physics profile"
_ENGINE = "winds and engine"
_ENS = "ensemble (Monte Carlo)"

# fmt: off
_TABLE: tuple[Input, ...] = (
    # --- launch ---------------------------------------------------------------------
    Input("launch_latitude", "deg", "launch latitude", lo=-90.0, hi=90.0,
          field="latitude_deg", owner="launch", api=True, group=_LAUNCH, metavar="DEG"),
    Input("launch_longitude", "deg", "launch longitude (either convention)", lo=-180.0,
          hi=360.0, field="longitude_deg", owner="launch", api=True,
          api_range=(0.0, 360.0, False, True), group=_LAUNCH, metavar="DEG"),
    Input("launch_altitude", "m", "launch site altitude above sea level (default: the "
          "terrain's height there with --terrain, else 0)",
          lo=-500.0, hi=60000.0, field="altitude_m", owner="launch", api=True,
          api_range=(-500.0, 60000.0, False, False), group=_LAUNCH, metavar="M"),
    Input("launch_phase", "", "where the flight starts: launch (a release from the ground, "
          "up to 10 km), or a flight already in the air at --launch-altitude (up to 60 km): "
          "ascent, float (until --stop-datetime) or descent (burst now)", kind="choice",
          default="launch", choices=_start_phases, field="phase", owner="launch",
          group=_LAUNCH, metavar="PHASE"),
    Input("launch_datetime", "", "launch time, RFC 3339 / ISO 8601 (naive = UTC; default: "
          "the wind data's first time, or now for time-less winds)", kind="time",
          field="time", owner="launch", api=True, label_="launch time", group=_LAUNCH,
          metavar="ISO"),
    # --- flight ---------------------------------------------------------------------
    Input("profile", "", "standard: constant rates (Tawhiri); float: ascent to a float "
          "altitude until --stop-datetime; physics: buoyancy, gravity, drag",
          kind="choice", default="standard", choices=_profiles, field="profile"),
    Input("ascent_rate", "m/s", "ascent rate (physics: the fill target when no "
          "--neck-lift / --gas-volume)", default=5.0, lo=0.1, hi=50.0,
          field="ascent_rate_m_s", api=True, api_range=(0.0, math.inf, True, True), metavar="M_S"),
    Input("burst_altitude", "m", "burst altitude (standard profile)", default=30000.0,
          lo=0.0, hi=60000.0, field="burst_altitude_m", api=True, metavar="M"),
    Input("descent_rate", "m/s", "sea-level descent rate (physics: sizes the parachute "
          "when no --parachute / --parachute-cda)", default=5.0, lo=0.1, hi=100.0,
          field="descent_rate_m_s", api=True, api_range=(0.0, math.inf, True, True), metavar="M_S"),
    Input("float_altitude", "m", "float altitude (float profile)", lo=0.0, hi=60000.0,
          field="float_altitude_m", api=True, metavar="M"),
    Input("stop_datetime", "", "end of the float (float profile), ISO 8601", kind="time",
          field="stop_time", api=True, label_="stop time", metavar="ISO"),
    Input("ground_altitude", "m", "landing elevation (default: the launch altitude; "
          "Tawhiri without an elevation dataset lands at 0 m)", lo=-500.0, hi=10000.0,
          field="ground_altitude_m", api=True, metavar="M"),
    # --- physics profile ------------------------------------------------------------
    Input("balloon", "", "catalogue balloon, e.g. h1200, k1000, p800", kind="choice",
          choices=_balloons, field="balloon", group=_PHYS, metavar="KEY"),
    Input("balloon_mass", "kg", "balloon mass", lo=1e-3, hi=100.0, field="balloon_mass_kg",
          group=_PHYS, metavar="KG"),
    Input("burst_diameter", "m", "burst diameter", lo=0.1, hi=100.0,
          field="burst_diameter_m", group=_PHYS, metavar="M"),
    Input("balloon_cd_model", "", "balloon ascent-drag law (fitted: the drag-crisis "
          "Cd(Re) fitted to real flights; constant: --balloon-cd; ultra-low: the seed's 0.05)",
          kind="choice", default="fitted", choices=_drag_laws, field="balloon_cd_model",
          group=_PHYS, metavar="LAW"),
    Input("balloon_cd", "", "balloon ascent drag coefficient of the constant (or "
          "ultra-low) law: needs --balloon-cd-model constant", lo=0.01, hi=2.0,
          field="balloon_cd", group=_PHYS, metavar="CD"),
    Input("gas", "", "lifting gas", kind="choice", default="helium", choices=_gases,
          field="gas", group=_PHYS),
    Input("neck_lift", "kg", "neck lift", lo=1e-3, hi=1000.0, field="neck_lift_kg",
          group=_PHYS, metavar="KG"),
    Input("gas_volume", "m^3", "gas volume at launch", lo=1e-3, hi=1e5,
          field="gas_volume_m3", group=_PHYS, metavar="M3"),
    Input("payload_mass", "kg", "payload mass incl. parachute", default=1.0, lo=1e-3,
          hi=1000.0, field="payload_mass_kg", group=_PHYS, metavar="KG"),
    Input("parachute", "", "parachute type", kind="choice", choices=_parachutes,
          field="parachute", group=_PHYS, metavar="TYPE"),
    Input("parachute_diameter", "m", "parachute diameter", lo=0.01, hi=50.0,
          field="parachute_diameter_m", group=_PHYS, metavar="M"),
    Input("parachute_cda", "m^2", "parachute Cd*A", lo=1e-4, hi=1000.0,
          field="parachute_cda_m2", group=_PHYS, metavar="M2"),
    Input("parachute_cda_slope", "per 10 km", "relative change of the parachute's CdA "
          "per 10 km of altitude (default: the fitted -0.179; 0: a constant CdA)",
          lo=-2.0, hi=2.0, field="parachute_cda_slope", group=_PHYS, metavar="K"),
    Input("vehicle", "", "a learned vehicle file (habjax fit writes it; schema "
          "habjax-vehicle/1): the physics profile flies its drag law, fill correction, "
          "parachute CdA and slope and burst diameter, and an ensemble samples their fitted "
          "distributions (implies --profile physics; the server takes a registered name; "
          "a batch row's vehicle column overrides it for that row)",
          kind="text", owner="run", api=True, group=_PHYS, metavar="FILE", per_row=True),
    Input("turbulence_intensity", "", "Dryden gust multiplier of --turbulence (the seed's "
          "1 light, 2 moderate, 4 severe)", default=1.0, lo=0.0, hi=10.0, owner="run",
          group=_PHYS, metavar="X"),
    # --- engine and ensemble --------------------------------------------------------
    Input("winds", "", "GRIB2 / NetCDF file, CUSF .dat directory, sounding (Wyoming CSV, "
          "Iowa JSON, IGRA2) or telemetry log (EOSS, auto_rx, SondeHub); or a forecast: "
          "gfs, gfs-0p50, gefs, ecmwf, aifs (the newest cycle covering the flight, from the "
          "cache or fetched); default: the embedded analytic profile", kind="text",
          owner="run", api_name_="dataset", group=_ENGINE, metavar="PATH|MODEL"),
    Input("terrain", "", "land on this DEM: a file (SRTM .hgt, GeoTIFF, NetCDF, GRIB orog), "
          "a directory of tiles, or 'cache' (the tiles of habjax terrain fetch) (default: "
          "$HABJAX_TERRAIN; without one the ground is flat)", kind="text", owner="run",
          group=_ENGINE, metavar="PATH"),
    Input("terrain_fallback", "", "the ground outside the --terrain DEM and at its voids: "
          "a coarse grid such as the forecast's surface height (GFS GRIB orog, ERA5 "
          "surface geopotential) or any DEM (default: $HABJAX_TERRAIN_FALLBACK; without "
          "one: 0 m); landings there are flagged outside_terrain", kind="text",
          owner="run", group=_ENGINE, metavar="PATH"),
    Input("dt", "s", "time step (default: standard 60, float 60, physics 30)", lo=0.01,
          hi=120.0, owner="run", group=_ENGINE, metavar="S"),
    Input("max_flight_time", "s", "flight-time bound (default 8 h; float: stop + 10 min)",
          lo=1.0, hi=30 * 86400.0, owner="run", group=_ENGINE, metavar="S"),
    Input("members", "", "ensemble members (0: one deterministic flight)", kind="int",
          lo=0, hi=10_000_000, owner="run", api=True, api_range=(1, math.inf, False, True),
          group=_ENS, metavar="N"),
    Input("seed", "", "random seed", kind="int", default=0, lo=0, hi=2**63 - 1,
          owner="run", api=True, group=_ENS, metavar="S"),
    Input("chunk_size", "", "members per compiled call (progress per chunk; default: "
          "all members up to 10000, else 10000 per call)", kind="int", lo=1,
          hi=10_000_000, owner="run", group=_ENS, metavar="N"),
    # --- output ---------------------------------------------------------------------
    Input("format", "", "output format (default: from the --out suffix, else json); "
          "tawhiri-json is Tawhiri's /api/v1/ response", kind="choice", choices=_formats,
          owner="output", group="output"),
    Input("width", "px", "png width", kind="int", default=1200, lo=16, hi=20000,
          owner="output", group="output", metavar="PX"),
    Input("height", "px", "png height", kind="int", default=800, lo=16, hi=20000,
          owner="output", group="output", metavar="PX"),
    Input("dpi", "dots per inch", "png resolution", default=100.0, lo=10.0, hi=1200.0,
          owner="output", group="output", metavar="DPI"),
    Input("out", "", "output file (written atomically; default stdout)", kind="text",
          owner="output", group="output", metavar="FILE"),
    # --- batch ----------------------------------------------------------------------
    Input("sites", "", "CSV of sites: name, latitude, longitude, altitude [, datetime, "
          "and per-row columns of the flight table]", kind="text", owner="batch",
          group="launches", metavar="CSV"),
    Input("start", "", "first launch time", kind="time", owner="batch", group="launches",
          metavar="ISO"),
    Input("end", "", "last launch time (inclusive)", kind="time", owner="batch",
          group="launches", metavar="ISO"),
    Input("every", "", "launch interval: 3600, 30m, 6h, 1d", kind="text", default="6h",
          owner="batch", group="launches"),
)
# fmt: on

#: name -> :class:`Input`, in the table's order.
INPUTS: dict[str, Input] = {inp.name: inp for inp in _TABLE}
#: Per-row columns of a batch sites CSV (every flight input): column -> ``Flight`` field.
CSV_COLUMNS: dict[str, str] = {
    inp.name: inp.field for inp in _TABLE if inp.owner == "flight" and inp.field is not None
}
#: Run inputs a batch sites CSV row may set for itself (``vehicle``: a learned vehicle
#: file, or a name: ``NAME.json`` beside the CSV); rows without one use the run's.
ROW_COLUMNS: tuple[str, ...] = tuple(
    inp.name for inp in _TABLE if inp.owner == "run" and inp.per_row
)


def inputs_of(owner: str) -> tuple[Input, ...]:
    """The inputs of one owner (``"launch"``, ``"flight"``, ``"run"``, ``"output"``)."""
    return tuple(inp for inp in _TABLE if inp.owner == owner)


def allowed(inp: Input) -> str:
    """What ``inp`` allows, in words: ``"-90.0 to 90.0 degrees"``, ``"one of a, b"``."""
    if inp.kind == "choice":
        return "one of " + ", ".join(inp.allowed_choices())
    unit = {"deg": "degrees"}.get(inp.unit, inp.unit)
    lo = "-inf" if inp.lo is None else str(inp.lo)
    hi = "inf" if inp.hi is None else str(inp.hi)
    return f"{lo} to {hi} {unit}".rstrip()


def api_name(field: str) -> str:
    """The server's parameter name of an input (its table ``api_name``; the name itself
    for names outside the table)."""
    inp = INPUTS.get(field)
    return inp.api_name if inp is not None else field


def flag(field: str) -> str:
    """The CLI flag of an input name (also for names outside the table, such as the
    ensemble's ``unc_*`` inputs): ``--`` + the name with ``-`` for ``_``."""
    return "--" + field.replace("_", "-")


def check(name: str, value: Any) -> Any:
    """Check ``value`` for the input ``name`` (``None`` passes: not given); returns it.

    Raises:
        InputError: outside the range, not one of the choices, not a number or not a
            time.
    """
    inp = INPUTS[name]
    if value is None:
        return None
    if inp.kind == "choice":
        if str(value).lower() not in inp.allowed_choices():
            raise InputError(name, value, allowed(inp), f"unknown {value!r}; {allowed(inp)}")
        return value
    if inp.kind == "time":
        parse_time(value, name)
        return value
    if inp.kind == "text":
        return value
    ok_type = isinstance(value, int | float) and not isinstance(value, bool)
    if inp.kind == "int" and not (isinstance(value, int) and not isinstance(value, bool)):
        ok_type = False
    lo = -math.inf if inp.lo is None else inp.lo
    hi = math.inf if inp.hi is None else inp.hi
    if not (ok_type and math.isfinite(value) and lo <= value <= hi):
        raise InputError(name, value, allowed(inp))
    return value


FLOAT_ONLY = ("float_altitude", "stop_datetime")  # inputs only the float profile reads


def ignored_inputs(profile: str, values: dict[str, Any]) -> list[str]:
    """The flight inputs among ``values`` (name -> value, None = not given) that
    ``profile`` does not read: the physics profile's (group "physics profile") under
    another profile, the float profile's under the standard one. The CLI warns about
    each rather than ignore them without a word."""
    out = []
    for name, value in values.items():
        inp = INPUTS.get(name)
        if inp is None or value is None or value == inp.default:
            continue
        if (inp.group == _PHYS and profile != "physics") or (
            name in FLOAT_ONLY and profile == "standard"
        ):
            out.append(name)
    return out


def check_fields(obj: Any, owner: str) -> None:
    """Check every table input of ``owner`` on the attributes of ``obj`` (``Launch`` or
    ``Flight``). Raises :class:`InputError`."""
    for inp in inputs_of(owner):
        if inp.field is not None:
            check(inp.name, getattr(obj, inp.field))


TIME_RANGE_POSIX_S = (
    datetime(1900, 1, 1, tzinfo=UTC).timestamp(),
    datetime(2200, 1, 1, tzinfo=UTC).timestamp(),
)  # times habjax accepts (a flight of up to 30 days after 2200 stays representable)


def _in_time_range(t_posix_s: float, given: Any, field: str) -> float:
    lo, hi = TIME_RANGE_POSIX_S
    if not lo <= t_posix_s < hi:
        raise InputError(
            field,
            given,
            "1900-01-01T00:00:00Z to 2200-01-01T00:00:00Z",
            f"{given} is outside the allowed range 1900-01-01T00:00:00Z to 2200-01-01T00:00:00Z",
        )
    return t_posix_s


def parse_time(value: str | datetime | float | int, field: str = "launch_datetime") -> float:
    """POSIX seconds [s] of an ISO 8601 string (``Z`` or offset; naive = UTC), a datetime
    (naive = UTC) or a number (POSIX seconds). Raises :class:`InputError` for ``field``."""
    allowed = "an ISO 8601 date-time (e.g. 2026-05-01T18:00:00Z) or POSIX seconds"
    given = value
    if isinstance(value, int | float) and not isinstance(value, bool):
        if not math.isfinite(value):
            raise InputError(field, value, allowed, f"must be finite, got {value}")
        return _in_time_range(float(value), value, field)
    if isinstance(value, str):
        try:
            value = datetime.fromisoformat(value.strip().replace("Z", "+00:00"))
        except ValueError:
            raise InputError(
                field,
                value,
                allowed,
                f"{value!r} is not an ISO 8601 date-time (e.g. 2026-05-01T18:00:00Z)",
            ) from None
    if isinstance(value, datetime):
        if value.tzinfo is None:
            value = value.replace(tzinfo=UTC)
        return _in_time_range(value.timestamp(), given, field)
    raise InputError(
        field, value, allowed, "expected an ISO 8601 string, datetime or POSIX seconds"
    )


def iso(t_posix_s: float) -> str:
    """ISO 8601 UTC string with a ``Z`` of POSIX seconds."""
    return datetime.fromtimestamp(t_posix_s, UTC).isoformat().replace("+00:00", "Z")
