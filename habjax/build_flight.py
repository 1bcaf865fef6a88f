"""From a launch and a flight to the engine's inputs (host side): :func:`build` checks
them against the winds (time range, domain) and the start, and makes the engine's
``Params``, ``Config`` and ``Env``; :func:`resolve_launch` fills an omitted launch
altitude from the terrain. Importable from :mod:`habjax.prediction` and :mod:`habjax`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import jax.numpy as jnp
from jax import Array

from habjax.aot import aot_jit
from habjax.assemble import capacity_s, check_profile, flight_time_estimate_s, free_balloon
from habjax.inputs import INPUTS, InputError, check, iso, parse_time
from habjax.spec import Flight, Launch
from habjax.startup import device_array, prng_key
from habjax.state import Config, Env, Params
from habjax.vehicle import FloatRates, Rates, Vehicle
from habjax.winds.base import WindField

__all__ = ["build", "resolve_launch", "default_wind", "DEFAULT_DT_S", "DEFAULT_FLIGHT_BOUND_S"]

DEFAULT_FLIGHT_BOUND_S = 8.0 * 3600.0  # the flight-time bound is never below this [s]
DEFAULT_DT_S = {"standard": 60.0, "float": 60.0, "physics": 30.0}
#: Physics profile: the ascent above 15 km in steps of this many dt (Config field
#: ``stratosphere_step_factor``; benchmarks/PROFILE.md step 5, physics).
PHYSICS_STRATOSPHERE_STEP_FACTOR = 3.0


def default_wind() -> WindField:
    """The embedded default: the seed wind profile (5 m/s surface wind from the west)."""
    from habjax.winds.analytic import SeedProfileWind

    return SeedProfileWind()


def _float_dtype() -> Any:
    return jnp.result_type(float)


@dataclass(frozen=True)
class _Built:
    params: Params
    cfg: Config
    env: Env
    launch_posix_s: float
    info: dict[str, Any]
    prior: Any = None  # habjax.learned.VehiclePrior of a learned vehicle, else None
    vehicle: dict[str, Any] | None = None  # habjax.learned_flight.describe of it


def build(
    launch: Launch,
    flight: Flight,
    wind: WindField | None = None,
    *,
    dt_s: float | None = None,
    max_flight_time_s: float | None = None,
    save_every: int = 0,
    ground_fn: Callable | None = None,
    terrain: Any = None,
    vehicle: Any = None,
    **config: Any,
) -> _Built:
    """Validate and convert a launch + flight into the engine's ``Params``, ``Config``
    and ``Env``. ``config`` passes further :class:`Config` fields (turbulence, coriolis,
    ...; the physics profile's ``stratosphere_step_factor`` is 3 unless given).
    ``terrain`` (a :class:`habjax.terrain.Terrain` or a DEM path) is the
    ground the flight lands on (it replaces ``ground_fn``). Raises ValueError naming the
    field for anything out of range."""
    if "balloon_cd_model" in config:  # taken as the flight's
        flight = dataclasses.replace(flight, balloon_cd_model=config.pop("balloon_cd_model"))
    learned = None
    if vehicle is not None:  # a learned vehicle: its nominal values (habjax.learned_flight)
        from habjax.learned_flight import load_vehicle, nominal

        learned = nominal(load_vehicle(vehicle), flight, _float_dtype())
        flight = learned.flight
    launch, terrain = resolve_launch(launch, terrain)
    if terrain is not None:
        ground_fn = terrain
    wind = default_wind() if wind is None else wind
    dtype = _float_dtype()
    tr = wind.time_range_posix_s
    if launch.time is None:
        t_launch = tr[0] if tr is not None else datetime.now(UTC).timestamp()
    else:
        t_launch = parse_time(launch.time)
    if tr is not None and not (tr[0] <= t_launch <= tr[1]):
        raise InputError(
            "launch_datetime",
            iso(t_launch),
            f"{iso(tr[0])} to {iso(tr[1])}",
            f"{iso(t_launch)} is outside the wind data's time range {iso(tr[0])} to {iso(tr[1])}",
        )
    if not wind.contains(launch.latitude_deg, launch.longitude_deg):
        raise InputError(
            ("launch_latitude", "launch_longitude"),
            (launch.latitude_deg, launch.longitude_deg),
            wind.describe_domain(),
            f"({launch.latitude_deg}, {launch.longitude_deg}) is outside the"
            f" wind data's domain: {wind.describe_domain()} ({wind.describe()})",
            label="launch position",
        )
    launch_time_s = (t_launch - wind.epoch_posix_s) if tr is not None else 0.0
    assert launch.altitude_m is not None
    on_ground = launch.phase == "launch"
    ground = flight.ground_altitude_m
    if ground is None:
        ground = launch.altitude_m if on_ground else 0.0
    if ground > launch.altitude_m + 1e-6 and terrain is None:
        raise InputError(
            "ground_altitude",
            ground,
            f"at most the launch altitude {launch.altitude_m} m",
            f"{ground} m is above the launch altitude {launch.altitude_m} m",
        )
    info: dict[str, Any] = {}
    # The profile against the start and the stop time: one home, assemble.check_profile.
    stop_s = check_profile(launch, flight, t_launch, tr)
    a = lambda x: device_array(x, dtype)  # host-built: no conversion program
    phase = launch.start_phase
    veh: Vehicle
    if flight.profile == "standard":
        veh = Rates(
            a(flight.ascent_rate_m_s), a(flight.burst_altitude_m), a(flight.descent_rate_m_s)
        )
    elif flight.profile == "float":
        assert flight.float_altitude_m is not None
        veh = FloatRates(a(flight.ascent_rate_m_s), a(flight.float_altitude_m))
    else:
        # the air of a gas-volume fill and of the check that the balloon is not filled
        # past its burst diameter
        std = _launch_air(wind, launch_time_s, launch)
        ascending = launch.phase in ("launch", "ascent")
        if learned is None:
            veh = free_balloon(flight, launch.altitude_m, std, ascending, a, info)
        else:
            veh = free_balloon(
                flight, launch.altitude_m, std, ascending, a, info, learned.law, learned.fill
            )
            info["fill_correction"] = learned.fill

    dt = DEFAULT_DT_S[flight.profile] if dt_s is None else float(dt_s)
    check("dt", dt)
    if max_flight_time_s is None:
        if flight.profile == "float":
            max_flight_time_s = stop_s + 600.0
        else:
            est = flight_time_estimate_s(veh, phase, launch.altitude_m, ground, stop_s)
            finite = math.isfinite(est)
            max_flight_time_s = max(DEFAULT_FLIGHT_BOUND_S, est if finite else 0.0)
    elif not (math.isfinite(max_flight_time_s) and max_flight_time_s > 0):
        raise ValueError(f"max flight time: must be > 0 s, got {max_flight_time_s}")
    config = dict(config)
    intensity = config.pop("turbulence_intensity", INPUTS["turbulence_intensity"].default)
    with contextlib.suppress(TypeError, ValueError):  # not a number: check names the field
        intensity = float(intensity)
    intensity = check("turbulence_intensity", intensity)  # the table's range
    if flight.profile == "physics":
        config.setdefault("stratosphere_step_factor", PHYSICS_STRATOSPHERE_STEP_FACTOR)
    cfg = Config(
        dt_s=dt,
        max_flight_time_s=capacity_s(float(max_flight_time_s)),
        save_every=save_every,
        **config,
    )
    params = Params(
        launch_lat_deg=a(launch.latitude_deg),
        launch_lon_deg=a(((launch.longitude_deg + 180.0) % 360.0) - 180.0),
        launch_alt_m=a(launch.altitude_m),
        launch_time_s=a(launch_time_s),
        ground_alt_m=a(ground),
        vehicle=veh,
        start_phase=device_array(phase, jnp.int32),
        float_stop_s=a(stop_s),
        max_flight_time_s=a(max_flight_time_s),
        wind_error_sigma_m_s=a(0.0),
        wind_error_tau_s=a(6 * 3600.0),
        wind_error_length_m=a(3000.0),
        turbulence_intensity=a(intensity),
        member=device_array(0, jnp.int32),
        key=prng_key(0),
    )
    prior = learned.prior if learned is not None else None
    about = learned.about if learned is not None else None
    return _Built(params, cfg, Env(wind, ground_fn), t_launch, info, prior, about)


def resolve_launch(launch: Launch, terrain: Any) -> tuple[Launch, Any]:
    """The launch with its altitude filled in (the terrain's height at the launch point
    when omitted, else 0 m) and the terrain resolved to a Terrain (or None)."""
    from habjax.terrain.flight import resolve_terrain

    t = resolve_terrain(terrain, launch.latitude_deg, launch.longitude_deg)
    if launch.altitude_m is None:
        alt = 0.0
        if t is not None:
            alt = float(t.height(launch.latitude_deg, launch.longitude_deg))
        launch = dataclasses.replace(launch, altitude_m=alt)
    return launch, t


def _air_at(wind: WindField, t_s: Array, lat_deg: Array, lon_deg: Array, alt_m: Array) -> Any:
    s = wind(t_s, lat_deg, lon_deg, alt_m)
    return s.temperature, s.pressure


#: The wind field's air at the launch in one kept program (:mod:`habjax.aot`), not the
#: ~45 eager ops of a wind look-up (each lowered and looked up in every process).
_air_at_jit = aot_jit(_air_at)


def _launch_air(wind: WindField, launch_time_s: float, launch: Launch) -> tuple[float, float]:
    """Temperature [K] and pressure [Pa] of the winds at the launch point and time (one
    kept program: a warm process lowers nothing)."""
    f = jnp.result_type(float)  # float64 with x64; each converted to the grid's dtype inside
    args = (launch_time_s, launch.latitude_deg, launch.longitude_deg, launch.altitude_m or 0.0)
    temperature, pressure = _air_at_jit(wind, *(device_array(x, f) for x in args))
    return float(temperature), float(pressure)
