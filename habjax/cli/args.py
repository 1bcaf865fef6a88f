"""The command line's arguments, built from :mod:`habjax.inputs`, and the shared pieces.

Every flag that sets a habjax input comes from the table: ``--`` + the input's name, its
type, default, choices, metavar and help (with the unit and range appended). The few
flags that are not inputs of a flight (the winds, engine switches, caches, progress) are
declared here. :func:`flag_error` turns an :class:`~habjax.inputs.InputError` into the
message with the flag, by the error's field, never by parsing its text.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any, NoReturn, overload

from habjax.cli.progress import add_progress, progress_bar, show_progress
from habjax.inputs import INPUTS, Input, InputError, allowed, flag, inputs_of, parse_time

__all__ = [
    "UsageError",
    "Parser",
    "add_input",
    "add_inputs",
    "add_common",
    "add_launch",
    "add_flight",
    "add_engine",
    "add_ensemble",
    "add_progress",
    "launch_from_args",
    "flight_from_args",
    "config_from_args",
    "vehicle_from_args",
    "uncertainty_from_args",
    "winds_from_args",
    "flag_error",
    "check_args",
    "TAWHIRI_COMPAT_CONFIG",
]

TAWHIRI_COMPAT_CONFIG = {"earth_model": "sphere", "density_model": "tawhiri"}


class UsageError(Exception):
    """A user error: printed as one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """argparse, but a bad argument is one line (``habjax predict: error: ...``), and
    every negative number (``-1e6``, ``-.5``, ``-inf``) is a value, never taken for a
    flag (argparse's own test knows only ``-1`` and ``-1.5``)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(
            r"^-(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE
        )

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: error: {message}")


def flag_error(exc: InputError) -> str:
    """``"--launch-latitude: 91.0 is outside ..."``: the flags of the error's fields."""
    return f"{'/'.join(flag(f) for f in exc.fields)}: {exc.problem}"


# --------------------------------------------------------------------------------------
# Flags from the table
# --------------------------------------------------------------------------------------


def _ascii_float(text: str) -> float:
    """``float``, but of ASCII text only (``float`` alone reads Arabic-Indic and fullwidth
    digits: a typo must not become a latitude)."""
    if not text.isascii():
        raise ValueError(text)
    return float(text)


def _ascii_int(text: str) -> int:
    if not text.isascii():
        raise ValueError(text)
    return int(text)


_ascii_float.__name__ = "float"  # argparse names the type in "invalid float value"
_ascii_int.__name__ = "int"
_TYPES: dict[str, Callable[[str], Any]] = {"float": _ascii_float, "int": _ascii_int}


def _help(inp: Input) -> str:
    text = inp.help
    if inp.kind in ("float", "int") and (inp.lo is not None or inp.hi is not None):
        text += f" [{allowed(inp)}]"
    elif inp.unit:
        text += f" [{inp.unit}]"
    if inp.default is not None:
        text += f" (default {inp.default})"
    return text.replace("%", "%%")


class LazyChoices(Sequence[str]):
    """A choice input's allowed values, read from their module when argparse first asks
    (checking a value, printing help): building the parser imports no jax."""

    def __init__(self, inp: Input) -> None:
        self._inp = inp
        self._values: tuple[str, ...] | None = None

    def _all(self) -> tuple[str, ...]:
        if self._values is None:
            self._values = self._inp.allowed_choices()
        return self._values

    def __contains__(self, value: object) -> bool:
        return value in self._all()

    def __iter__(self) -> Iterator[str]:
        return iter(self._all())

    def __len__(self) -> int:
        return len(self._all())

    @overload
    def __getitem__(self, i: int) -> str: ...
    @overload
    def __getitem__(self, i: slice) -> Sequence[str]: ...
    def __getitem__(self, i: int | slice) -> str | Sequence[str]:
        return self._all()[i]


def add_input(g: Any, name: str, **override: Any) -> None:
    """Add the flag of the table input ``name`` to a parser or group (``override``:
    argparse keywords, e.g. ``required``, ``default``)."""
    inp = INPUTS[name]
    kw: dict[str, Any] = {"help": _help(inp), "default": inp.default}
    if inp.kind in _TYPES:
        kw["type"] = _TYPES[inp.kind]
    if inp.kind == "choice":
        kw["choices"] = LazyChoices(inp)
    if inp.metavar is not None:
        kw["metavar"] = inp.metavar
    kw.update(override)
    g.add_argument(inp.flag, dest=name, **kw)


def add_inputs(p: argparse.ArgumentParser, inputs: Sequence[Input], **override: Any) -> None:
    """Add the flags of ``inputs`` to ``p``, one argument group per table ``group``."""
    groups: dict[str, Any] = {}
    for inp in inputs:
        if inp.group not in groups:
            groups[inp.group] = p.add_argument_group(inp.group)
        add_input(groups[inp.group], inp.name, **override)


def add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--debug", action="store_true", help="show the traceback of an error")


def add_launch(p: argparse.ArgumentParser, required: bool) -> None:
    """The launch inputs; latitude and longitude required when ``required``."""
    g = p.add_argument_group(inputs_of("launch")[0].group)
    for inp in inputs_of("launch"):
        req = required and inp.name in ("launch_latitude", "launch_longitude")
        add_input(g, inp.name, required=req)


def add_flight(p: argparse.ArgumentParser) -> None:
    """Every flight input of the table, and ``--vehicle`` (a learned vehicle file).
    ``--profile`` defaults to physics with ``--vehicle``, else standard
    (:func:`flight_from_args`)."""
    add_inputs(p, inputs_of("flight"))
    add_input(p, "vehicle")
    p.set_defaults(profile=None)


def add_cache(g: Any) -> None:
    g.add_argument(
        "--no-wind-cache",
        action="store_true",
        help="read and resample the winds afresh, without the memory-mapped grid cache "
        "in the user cache directory (env HABJAX_NO_WIND_CACHE=1 does the same)",
    )
    g.add_argument(
        "--no-compile-cache",
        action="store_true",
        help="compile afresh, without JAX's persistent compilation cache in the user "
        "cache directory (env HABJAX_NO_COMPILE_CACHE=1 does the same)",
    )


def add_winds(g: Any) -> None:
    from habjax.winds import TELEMETRY_PHASES, WIND_KINDS

    add_input(g, "winds")
    g.add_argument(
        "--no-fetch",
        action="store_true",
        help="--winds MODEL: use only cycles already in the cache (habjax winds fetch)",
    )
    g.add_argument(
        "--winds-base-url",
        metavar="URL",
        help="--winds MODEL: server root to fetch from (default: the public source)",
    )
    g.add_argument(
        "--winds-radius-km",
        type=float,
        default=800.0,
        metavar="KM",
        help="--winds MODEL: load the forecast within this distance of the launch "
        "site(s) (default 800 km)",
    )
    g.add_argument(
        "--winds-bbox",
        metavar="LAT_MIN,LAT_MAX,LON_WEST,LON_EAST",
        help="--winds MODEL: load this box [deg] instead (required for serve)",
    )
    g.add_argument(
        "--winds-kind",
        choices=WIND_KINDS,
        default="auto",
        help="how to read --winds (auto: wind data, else telemetry)",
    )
    g.add_argument(
        "--telemetry-phase",
        choices=TELEMETRY_PHASES,
        default="ascent",
        help="telemetry winds: which part of the flight measures them",
    )
    g.add_argument(
        "--tawhiri-compat",
        action="store_true",
        help="Tawhiri's Earth and air: spherical Earth (R = 6371009 m) and "
        "Tawhiri's descent density model (NASA Glenn fit, 1.1045 factor); "
        "reproduces CUSF Tawhiri to about 20 m on the same winds",
    )


def add_engine(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("winds and engine")
    add_cache(g)
    add_winds(g)
    for name in ("dt", "max_flight_time", "terrain", "terrain_fallback"):
        add_input(g, name)
    g.add_argument("--turbulence", action="store_true", help="Dryden gusts (physics profile)")
    add_input(g, "turbulence_intensity")
    g.add_argument("--coriolis", action="store_true", help="Coriolis force (physics profile)")
    g.add_argument("--float64", action="store_true", help="compute in float64 (slower)")


def add_ensemble(p: argparse.ArgumentParser, default_members: int) -> None:
    from habjax.uncertainty import Uncertainty

    g = p.add_argument_group("ensemble (Monte Carlo)")
    add_input(g, "members", default=default_members)
    add_input(g, "seed")
    add_input(g, "chunk_size")
    g.add_argument(
        "--no-uncertainty",
        action="store_true",
        help="no perturbations (every member equals the nominal flight)",
    )
    # The ensemble's uncertainty inputs are the fields of Uncertainty (its own checks
    # raise InputError("unc_<field>")): one flag each, --unc-<field>.
    for f in dataclasses.fields(Uncertainty):
        default = f.default
        if isinstance(default, bool):
            g.add_argument(
                flag("unc_" + f.name),
                action=argparse.BooleanOptionalAction,
                default=None,
                help=f"uncertainty {f.name} (default {default})",
            )
        else:
            g.add_argument(
                flag("unc_" + f.name),
                type=float,
                metavar="X",
                default=None,
                help=f"uncertainty {f.name} (default {default:g})",
            )


# --------------------------------------------------------------------------------------
# Parsed arguments -> habjax objects
# --------------------------------------------------------------------------------------


def check_args(args: argparse.Namespace) -> None:
    """Check every parsed table input (ranges, choices, times). Raises InputError."""
    from habjax.inputs import check

    for name in INPUTS:
        if hasattr(args, name):
            check(name, getattr(args, name))


def _fields(args: argparse.Namespace, owner: str) -> dict[str, Any]:
    return {inp.field: getattr(args, inp.name) for inp in inputs_of(owner) if inp.field}


def launch_from_args(args: argparse.Namespace) -> Any:
    from habjax.prediction import Launch

    return Launch(**_fields(args, "launch"))


def flight_from_args(args: argparse.Namespace) -> Any:
    """The :class:`~habjax.prediction.Flight` of every flight flag (one per table input)."""
    import warnings

    from habjax.inputs import ignored_inputs
    from habjax.prediction import Flight

    if args.profile is None:  # a learned vehicle flies the physics profile
        args.profile = "physics" if getattr(args, "vehicle", None) else INPUTS["profile"].default
    given = {inp.name: getattr(args, inp.name, None) for inp in inputs_of("flight")}
    ignored = [flag(name) for name in ignored_inputs(args.profile, given)]
    if args.profile != "physics":  # the physics step's forces (motion.physics_motion)
        ignored += [f"--{k}" for k in ("turbulence", "coriolis") if getattr(args, k, False)]
    for name in ignored:
        warnings.warn(
            f"{name} is not used by --profile {args.profile}; ignored",
            UserWarning,
            stacklevel=2,
        )
    return Flight(**_fields(args, "flight"))


def vehicle_from_args(args: argparse.Namespace) -> Any:
    """The learned vehicle of ``--vehicle FILE`` (read once, before the winds), or None.
    Raises :class:`~habjax.inputs.InputError` naming ``--vehicle`` and why."""
    if not getattr(args, "vehicle", None):
        return None
    from habjax.learned_flight import load_vehicle

    return load_vehicle(args.vehicle)


def config_from_args(args: argparse.Namespace) -> dict[str, Any]:
    cfg: dict[str, Any] = {}
    if args.tawhiri_compat:
        cfg |= TAWHIRI_COMPAT_CONFIG
    if getattr(args, "turbulence", False):
        cfg["turbulence"] = True
        cfg["turbulence_intensity"] = args.turbulence_intensity
    elif (
        getattr(args, "turbulence_intensity", INPUTS["turbulence_intensity"].default)
        != INPUTS["turbulence_intensity"].default
    ):  # a command without the flag warns of nothing
        import warnings

        warnings.warn(
            "--turbulence-intensity is not used without --turbulence; ignored",
            UserWarning,
            stacklevel=2,
        )
    if getattr(args, "coriolis", False):
        cfg["coriolis"] = True
    return cfg


def uncertainty_from_args(args: argparse.Namespace) -> Any:
    from habjax.uncertainty import Uncertainty

    base = Uncertainty.none() if args.no_uncertainty else Uncertainty()
    changes = {}
    for f in dataclasses.fields(Uncertainty):
        v = getattr(args, "unc_" + f.name)
        if v is not None:
            changes[f.name] = v
    return dataclasses.replace(base, **changes) if changes else base


def terrain_from_args(args: argparse.Namespace) -> Any:
    """The ground to land on, a :class:`habjax.terrain.TerrainSetting`: ``--terrain``
    (else ``$HABJAX_TERRAIN``) with ``--terrain-fallback`` (else
    ``$HABJAX_TERRAIN_FALLBACK``) outside it; None without a DEM (flat ground)."""
    from habjax.terrain.load import setting

    return setting(getattr(args, "terrain", None), getattr(args, "terrain_fallback", None))


def launch_time(args: argparse.Namespace) -> float | None:
    if args.launch_datetime is None:
        return None
    return parse_time(args.launch_datetime)


def flight_span_s(args: argparse.Namespace, t_launch: float) -> float:
    """Seconds after launch the flight may need winds for (loads that much of a file)."""
    if args.max_flight_time is not None:
        return float(args.max_flight_time)
    if args.profile == "float" and args.stop_datetime:
        return parse_time(args.stop_datetime, "stop_datetime") - t_launch + 600.0
    return 8.0 * 3600.0


def is_forecast(winds: str | None) -> bool:
    """``--winds gfs|gefs|ecmwf|...`` names a forecast (unless such a path exists)."""
    from pathlib import Path

    from habjax.winds.forecast import forecast_model

    return (
        bool(winds)
        and forecast_model(str(winds)) is not None
        and not Path(str(winds)).expanduser().exists()
    )


def forecast_box(args: argparse.Namespace) -> tuple[float, ...]:
    """The region of a forecast to load: ``--winds-bbox``, else the launch sites in
    ``args.forecast_points`` widened by ``--winds-radius-km`` (a 0.25 deg global grid
    would not fit in memory)."""
    from habjax.geodesy import box_around

    if args.winds_bbox:
        try:
            box = tuple(float(x) for x in args.winds_bbox.split(","))
        except ValueError:
            box = ()
        if len(box) != 4:
            raise UsageError(f"{args.prog}: error: --winds-bbox: expected 4 numbers")
        return box
    points = getattr(args, "forecast_points", None)
    if not points:
        raise UsageError(
            f"{args.prog}: error: --winds-bbox: needed with --winds {args.winds} here "
            "(which region of the forecast to load)"
        )
    boxes = [box_around(la, lo, args.winds_radius_km) for la, lo in points]
    west = min(b[2] for b in boxes)
    east = max(b[3] for b in boxes)
    if east - west >= 360.0:
        west, east = -180.0, 180.0
    return (min(b[0] for b in boxes), max(b[1] for b in boxes), west, east)


def _forecast_winds(args: argparse.Namespace, t_first: float | None, t_last: float | None) -> Any:
    """The newest cycle of ``--winds MODEL`` covering the flight (fetched when allowed);
    names the cycle and its age on stderr and keeps it in ``args.forecast``."""
    from habjax.winds.forecast import WindsProvider, resolve_forecast

    warn = lambda msg: print(f"{args.prog}: warning: {msg}", file=sys.stderr)  # noqa: E731
    kw = dict(fetch=not args.no_fetch, base_url=args.winds_base_url, bbox=forecast_box(args))
    try:
        if t_first is None or t_last is None:  # serve: the next day from now
            provider = WindsProvider(args.winds, warn=warn, **kw)
            fw = provider.current()
            args.winds_provider = provider
        else:
            shown = show_progress(args) if hasattr(args, "progress") else False
            with progress_bar(shown, f"{args.winds} download", "bytes", lazy=True) as bar:
                fw = resolve_forecast(args.winds, t_first, t_last, warn=warn, progress=bar, **kw)
    except ValueError as exc:
        raise UsageError(f"{args.prog}: error: --winds: {exc}") from None
    args.forecast = fw
    print(f"{args.prog}: winds: {fw.describe(t_first)}", file=sys.stderr)
    return fw.wind


def winds_from_args(args: argparse.Namespace, t_first: float | None, t_last: float | None) -> Any:
    """The wind field of ``--winds`` (None: the embedded profile), read for the launch
    times ``t_first..t_last`` [POSIX s] when given. Raises :class:`UsageError` naming
    ``--winds``."""
    from habjax.winds.source import load_wind_source

    if not args.winds:
        return None
    if is_forecast(args.winds):
        return _forecast_winds(args, t_first, t_last)
    tr = None
    if t_first is not None and t_last is not None:
        tr = (t_first - 3600.0, t_last + 3600.0)
    cache = not getattr(args, "no_wind_cache", False)
    try:
        wind = load_wind_source(
            args.winds,
            kind=args.winds_kind,
            time_range_posix_s=tr,
            telemetry_phase=args.telemetry_phase,
            cache=cache,
        )
        have = wind.time_range_posix_s
        if tr is not None and have is not None and not (have[0] <= t_first <= have[1]):
            # Outside the part that was read: read it all, so that the error about the
            # launch time quotes the file's whole time range.
            wind = load_wind_source(
                args.winds, kind=args.winds_kind, telemetry_phase=args.telemetry_phase, cache=cache
            )
        return wind
    except ValueError as exc:
        raise UsageError(f"{args.prog}: error: --winds: {exc}") from None


# --------------------------------------------------------------------------------------
# Progress and output
# --------------------------------------------------------------------------------------


def write_output(out: str | None, data: str | bytes) -> None:
    """Write ``data`` to ``out`` atomically (stdout for None or ``-``)."""
    from habjax.io.files import atomic_write

    if out is None or out == "-":
        if isinstance(data, bytes):
            sys.stdout.flush()
            sys.stdout.buffer.write(data)
            sys.stdout.buffer.flush()
        else:
            sys.stdout.write(data)
            sys.stdout.flush()
        return
    try:
        atomic_write(out, data)
    except OSError as exc:
        raise InputError(
            "out", out, "a writable file", f"cannot write {out}: {exc.strerror or exc}"
        ) from None
