"""From a flight's description to the engine's vehicle and time bounds (host side).

* :func:`check_profile`: the profile against the start phase and the stop time;
* :func:`free_balloon`: the physics profile's :class:`~habjax.vehicle.FreeBalloon` of a
  :class:`~habjax.spec.Flight` (catalogue balloon, fill, ascent-drag law, parachute);
* :func:`flight_time_estimate_s`: how long a flight takes, stage by stage (ascent to the
  burst, float to its stop, descent to the ground: steady rates in US76 air), from which
  :func:`habjax.build_flight.build` sets the flight-time bound, so that a slow descent is
  never cut off mid-air;
* :func:`capacity_s`: the compiled scan length of a bound, in buckets, so that new
  bounds do not recompile.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import jax.numpy as jnp
import numpy as np
from jax import Array

from habjax import balloon as bmod
from habjax import drag, parachute
from habjax.aot import aot_jit
from habjax.atmosphere import gravity, standard_atmosphere
from habjax.inputs import InputError, iso, parse_time
from habjax.state import ASCENT, FLOAT
from habjax.vehicle import FloatRates, FreeBalloon, Rates, Vehicle

if TYPE_CHECKING:
    from habjax.spec import Flight, Launch

__all__ = [
    "check_profile",
    "free_balloon",
    "flight_time_estimate_s",
    "capacity_s",
    "BOUND_FACTOR",
    "BOUND_MARGIN_S",
]

# Flight-time bound = stop + BOUND_FACTOR x (ascent + descent time) + BOUND_MARGIN_S: the
# factor covers ensemble members 3 sigma slower than nominal (10 % descent-rate sigma).
BOUND_FACTOR = 1.5
BOUND_MARGIN_S = 3600.0
# Scan-length buckets [h] (x 2^k): a new flight-time bound recompiles only when it
# crosses one (at most 1.5x more steps than needed).
_CAPACITY_BUCKETS_H = (1.0, 1.5)
_N_QUAD = 400  # altitudes of the time quadratures


def check_profile(
    launch: Launch, flight: Flight, t_launch: float, tr: tuple[float, float] | None
) -> float:
    """Check the flight profile against the start (phase, altitude, stop time within the
    winds' time range ``tr``); returns the float stop [s after launch] (inf when the
    flight does not float). ValueError names the field."""
    phase = launch.phase
    assert launch.altitude_m is not None
    ascending = phase in ("launch", "ascent")
    if flight.profile == "standard" and ascending and flight.burst_altitude_m <= launch.altitude_m:
        raise InputError(
            "burst_altitude",
            flight.burst_altitude_m,
            f"above the launch altitude {launch.altitude_m} m",
            f"{flight.burst_altitude_m} m must be above the launch altitude {launch.altitude_m} m",
        )
    floats = flight.profile == "float" or phase == "float"
    if not floats:
        return math.inf
    if flight.profile == "float" and phase == "descent":
        raise InputError(
            "launch_phase", phase, "launch, ascent, float", "the float profile has no descent"
        )
    if flight.stop_time is None:
        raise InputError(
            "stop_datetime", None, "a time", "needed to start floating (the float's end)"
        )
    stop_s = parse_time(flight.stop_time, "stop_datetime") - t_launch
    reach = 0.0
    if flight.profile == "float" and ascending:
        assert flight.float_altitude_m is not None
        if flight.float_altitude_m <= launch.altitude_m:
            raise InputError(
                "float_altitude",
                flight.float_altitude_m,
                f"above the launch altitude {launch.altitude_m} m",
                f"{flight.float_altitude_m} m must be above the launch altitude"
                f" {launch.altitude_m} m",
            )
        reach = (flight.float_altitude_m - launch.altitude_m) / flight.ascent_rate_m_s
    if stop_s <= reach:
        when = "the float altitude is reached" if reach > 0 else "the launch time"
        raise InputError(
            "stop_datetime",
            flight.stop_time,
            f"after {iso(t_launch + reach)}",
            f"must be after {when} ({iso(t_launch + reach)})",
        )
    if tr is not None and t_launch + stop_s > tr[1]:
        raise InputError(
            "stop_datetime",
            flight.stop_time,
            f"up to {iso(tr[1])}",
            f"{iso(t_launch + stop_s)} is after the end of the wind data {iso(tr[1])}",
        )
    return stop_s


def free_balloon(
    flight: Flight,
    start_alt_m: float,
    start_air: tuple[float, float],
    ascending: bool,
    a: Callable[[Any], Array],
    info: dict[str, Any],
    law: drag.AscentDrag | None = None,
    fill: float = 1.0,
) -> FreeBalloon:
    """The physics profile's vehicle of a :class:`~habjax.spec.Flight`.

    Balloon by catalogue key or mass + burst diameter; fill by neck lift, by gas volume
    at the start air ``start_air`` (T [K], p [Pa]) or solved for the flight's ascent
    rate at the start altitude ``start_alt_m`` (at sea level when the flight is picked
    up floating or descending: its fill no longer matters); the ascent-drag law of
    ``balloon_cd_model``; parachute by CdA, by type + diameter, or sized to the
    sea-level descent rate. ``a`` makes the leaves; ``info`` receives the derived
    values (neck and free lift, gas amount, CdA, burst diameter). ``law`` replaces the
    law of ``balloon_cd_model`` and ``fill`` [-] multiplies the gas amount of a neck-lift
    fill (a learned vehicle's: :mod:`habjax.learned_flight`). ValueError names the
    field for an impossible balloon.
    """
    spec = bmod.balloon_spec(flight.balloon) if flight.balloon else None
    m_b = (
        flight.balloon_mass_kg
        if flight.balloon_mass_kg is not None
        else (spec.mass_kg if spec else None)
    )
    d_b = (
        flight.burst_diameter_m
        if flight.burst_diameter_m is not None
        else (spec.burst_diameter_m if spec else None)
    )
    if m_b is None:
        raise InputError(
            ("balloon", "balloon_mass"), None, "a catalogue key or a mass", "give either"
        )
    if d_b is None:
        raise InputError(
            "burst_diameter", None, "> 0 m", f"unknown for balloon {flight.balloon!r}; give it"
        )
    if law is None:
        law = drag.drag_law(flight.balloon_cd_model, flight.balloon_cd)
    std = start_air
    if flight.neck_lift_kg is not None:
        moles = fill * bmod.gas_moles_from_neck_lift(flight.neck_lift_kg, m_b, flight.gas)
    elif flight.gas_volume_m3 is not None:
        moles = bmod.gas_moles_from_volume(
            flight.gas_volume_m3, temperature_k=std[0], pressure_pa=std[1]
        )
    else:
        calc = bmod.burst_calculator(
            bmod.BalloonSpec("custom", "", m_b, d_b, 0.0),
            flight.payload_mass_kg,
            cd=law,
            gas=flight.gas,
            ascent_rate_m_s=flight.ascent_rate_m_s,
            launch_alt_m=start_alt_m if ascending else 0.0,
        )
        moles = calc.gas_moles
    neck = bmod.neck_lift_from_gas_moles(moles, m_b, flight.gas)
    if neck <= flight.payload_mass_kg:
        raise InputError(
            ("neck_lift", "gas_volume"),
            neck,
            f"more than the payload mass {flight.payload_mass_kg} kg",
            f"neck lift {neck:.3f} kg does not lift the payload of"
            f" {flight.payload_mass_kg} kg (free lift must be > 0)",
        )
    if ascending and bmod.volume_diameter(bmod.gas_volume(moles, std[0], std[1])) >= d_b:
        raise InputError(
            "burst_diameter",
            d_b,
            "larger than the filled balloon",
            "smaller than the filled balloon",
        )
    if flight.parachute_cda_m2 is not None:
        cda = flight.parachute_cda_m2
    elif flight.parachute is not None:
        if flight.parachute_diameter_m is None:
            raise InputError("parachute_diameter", None, "> 0 m", "needed with a parachute type")
        cda = float(parachute.parachute_cda(flight.parachute, flight.parachute_diameter_m))
    else:
        cda = float(parachute.descent_rate_to_cda(flight.descent_rate_m_s, flight.payload_mass_kg))
    slope = flight.parachute_cda_slope
    if slope is None:
        slope = parachute.PARACHUTE_CDA_SLOPE_FITTED
    info.update(
        neck_lift_kg=neck,
        free_lift_kg=neck - flight.payload_mass_kg,
        gas_moles=moles,
        parachute_cda_m2=cda,
        burst_diameter_m=d_b,
    )
    return FreeBalloon(
        balloon=bmod.Balloon(a(m_b), a(d_b), a(moles), a(bmod.gas_molar_mass(flight.gas)), law),
        parachute=parachute.Parachute(a(cda), a(slope), a(parachute.DEFAULT_DEPLOYMENT_TIME_S)),
        payload_mass_kg=a(flight.payload_mass_kg),
        spin_rad_s=a(np.zeros(3)),  # host-built: no program
    )


def capacity_s(bound_s: float) -> float:
    """The scan length [s] of a flight-time bound: the next bucket (1, 1.5, 2, 3, 4, 6,
    8, 12 ... hours), so that requests with other bounds share a compiled program."""
    k = 0
    while True:
        for b in _CAPACITY_BUCKETS_H:
            if b * 3600.0 * 2**k >= bound_s - 1e-6:
                return b * 3600.0 * 2**k
        k += 1


def _integral_s(z_lo: float, z_hi: float, speed: Callable[[np.ndarray], np.ndarray]) -> float:
    """``int dz / speed(z)`` [s] from ``z_lo`` to ``z_hi`` (trapezoid on 400 heights)."""
    if not z_hi > z_lo:
        return 0.0
    zs = np.linspace(z_lo, z_hi, _N_QUAD)
    v = np.maximum(np.asarray(speed(zs), np.float64), 1e-3)
    return float(np.trapezoid(1.0 / v, zs))


def _descent_speed(mass_kg: Array, cda_m2: Array, slope: Array, alt_m: Array) -> Array:
    """Terminal speed [m/s] under the parachute in US76 air, ``sqrt(2 m g / (rho CdA))``."""
    rho = standard_atmosphere(alt_m).density
    cda = parachute.cda_at_altitude(cda_m2, alt_m, slope)
    return jnp.sqrt(2.0 * mass_kg * gravity(alt_m) / (rho * cda))


_descent_speed_jit = aot_jit(_descent_speed)  # one kept program, not ~10 eager ops


def flight_time_estimate_s(
    vehicle: Vehicle, start_phase: int, start_alt_m: float, ground_alt_m: float, stop_s: float
) -> float:
    """A flight-time bound [s]: ``stop + 1.5 (ascent + descent) + 1 h`` in US76 air.

    Ascent from the start to the burst (constant rate, or the steady rate of the
    balloon's law to its burst altitude), float to ``stop_s`` (seconds after launch)
    when the flight starts floating, descent from the top to ``ground_alt_m`` (the
    descent-rate law, or the parachute's terminal speed). A balloon that never bursts
    has no finite estimate: inf.
    """
    v = vehicle
    if isinstance(v, FloatRates):
        return stop_s + BOUND_MARGIN_S
    t_float = stop_s if start_phase == FLOAT else 0.0
    if isinstance(v, Rates):
        top = float(v.burst_alt_m) if start_phase == ASCENT else start_alt_m
        t_up = max(top - start_alt_m, 0.0) / float(v.ascent_rate_m_s)
        v0 = float(v.descent_rate_sl_m_s)
        rho0 = parachute.SEA_LEVEL_DENSITY_KG_M3
        t_down = _integral_s(ground_alt_m, top, lambda z: v0 * np.sqrt(rho0 / bmod.us76_air(z)[2]))
    else:
        assert isinstance(v, FreeBalloon)
        b, chute, m = v.balloon, v.parachute, float(v.payload_mass_kg)
        top, t_up = start_alt_m, 0.0
        if start_phase == ASCENT:
            top = bmod.burst_altitude(float(b.gas_moles), float(b.burst_diameter_m))
            if not math.isfinite(top):
                return math.inf
            gas_mm = float(b.gas_molar_mass_kg_mol)
            gas = min(bmod.GASES, key=lambda k: abs(bmod.GASES[k] - gas_mm))
            t_up = _integral_s(
                start_alt_m,
                top,
                lambda z: bmod.ascent_rate(float(b.gas_moles), gas, float(b.mass_kg), m, z, b.drag),
            )

        def down(z: np.ndarray) -> np.ndarray:
            f = jnp.result_type(float)
            args = (v.payload_mass_kg, chute.cda_m2, chute.cda_slope, z)
            return np.asarray(_descent_speed_jit(*(np.asarray(x, f) for x in args)))

        t_down = _integral_s(ground_alt_m, max(top, start_alt_m), down)
    return t_float + BOUND_FACTOR * (t_up + t_down) + BOUND_MARGIN_S
