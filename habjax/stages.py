"""The flight as a chain of stages, each ended by a small event function.

As in CUSF Tawhiri's ``models.py`` (``make_linear_model`` of (model, terminator) pairs),
a flight is a chain of stages: ascent, float, descent. A :class:`Stage` names the phase
the vehicle flies in (its motion: :func:`habjax.integrate.step`), the terminator that
ends it and the phase that follows. A terminator is a pure function of the step
(:class:`StepEnd`) returning a :class:`Crossing`: whether the event happens inside the
step and where (the fraction ``num / den`` of it: linear interpolation of the
crossing), so the step ends exactly on the event. The chains, by vehicle type
(:mod:`habjax.vehicle`):

============  ===================================  ====================  ===================
vehicle       ascent ends on                       float ends on         descent ends on
============  ===================================  ====================  ===================
Rates         :func:`burst_altitude` -> descent    :func:`stop_time`     :func:`ground`
                                                   -> descent
FloatRates    :func:`float_altitude` -> float      :func:`stop_time`     (no descent)
                                                   -> end
FreeBalloon   :func:`burst_diameter` -> descent    :func:`stop_time`     :func:`ground`
                                                   -> descent
============  ===================================  ====================  ===================

A flight starts in any stage (``Params.start_phase``); the flight-time bound
(``Params.max_flight_time_s``) ends every stage. Adding a terminator is one function
here and one entry in :func:`stages` (e.g. a cut-down at a geofence).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from habjax.state import ASCENT, DESCENT, FLOAT, LANDED, Params
from habjax.vehicle import FloatRates, FreeBalloon, Rates, Vehicle

__all__ = [
    "StepEnd",
    "Crossing",
    "Stage",
    "Terminator",
    "burst_altitude",
    "float_altitude",
    "burst_diameter",
    "stop_time",
    "ground",
    "stages",
    "end_of_step",
]


class StepEnd(NamedTuple):
    """What a terminator sees of one step: start (``0``) and end (``1``) values."""

    params: Params
    t0_s: Array
    t1_s: Array
    alt0_m: Array
    alt1_m: Array
    dalt_m: Array  # alt1 - alt0 as stepped (not re-rounded)
    ground1_m: Array  # ground elevation under the end point
    diameter0_m: Array  # balloon diameter at the start and end altitudes (physics)
    diameter1_m: Array
    ground_deferred: bool  # static: a ground function; the landing is located later


class Crossing(NamedTuple):
    """A terminator's event over one step: ``hit`` (it happens inside the step) at the
    fraction ``fraction(num, den)`` of the step."""

    hit: Array
    num: Array
    den: Array


Terminator = Callable[[StepEnd], Crossing]


def fraction(num: Array, den: Array) -> Array:
    """Crossing fraction ``num / den`` clipped to [0, 1], safe when ``den`` is 0 and when
    ``num`` is infinite (an event that never comes: finite value and gradient)."""
    num = jnp.clip(num, -2.0 * jnp.abs(den), 2.0 * jnp.abs(den))
    den_safe = jnp.where(jnp.abs(den) > 1e-12, den, 1.0)
    return jnp.clip(jnp.where(jnp.abs(den) > 1e-12, num / den_safe, 1.0), 0.0, 1.0)


def _altitude_reached(top_m: Array, s: StepEnd) -> Crossing:
    return Crossing(s.alt1_m >= top_m, top_m - s.alt0_m, s.dalt_m)


def burst_altitude(s: StepEnd) -> Crossing:
    """The vehicle's burst altitude is reached (:class:`Rates`)."""
    v = s.params.vehicle
    assert isinstance(v, Rates)
    return _altitude_reached(v.burst_alt_m, s)


def float_altitude(s: StepEnd) -> Crossing:
    """The float altitude is reached (:class:`FloatRates`)."""
    v = s.params.vehicle
    assert isinstance(v, FloatRates)
    return _altitude_reached(v.float_alt_m, s)


def burst_diameter(s: StepEnd) -> Crossing:
    """The balloon's diameter reaches its burst diameter (:class:`FreeBalloon`)."""
    v = s.params.vehicle
    assert isinstance(v, FreeBalloon)
    d_burst = v.balloon.burst_diameter_m
    return Crossing(
        s.diameter1_m >= d_burst, d_burst - s.diameter0_m, s.diameter1_m - s.diameter0_m
    )


def stop_time(s: StepEnd) -> Crossing:
    """The float's stop time ``Params.float_stop_s`` (seconds after launch) is reached."""
    stop = s.params.float_stop_s
    return Crossing(s.t1_s >= stop, stop - s.t0_s, s.t1_s - s.t0_s)


def ground(s: StepEnd) -> Crossing:
    """The vehicle meets the ground. Flat ground: the exact crossing. A ground function
    (terrain): the whole step, located after the loop by
    :func:`habjax.integrate.settle_landing` (a root search along the landing step)."""
    hit = s.alt1_m <= s.ground1_m
    if s.ground_deferred:
        one = jnp.ones_like(s.alt1_m)
        return Crossing(hit, one, one)  # fraction 1: the whole step
    return Crossing(hit, s.alt0_m - s.ground1_m, s.alt0_m - s.alt1_m)


class Stage(NamedTuple):
    """A phase, the event that ends it and the phase that follows."""

    phase: int
    until: Terminator
    then: int


def stages(vehicle: Vehicle) -> tuple[Stage, ...]:
    """The chain of stages a vehicle flies (static: from its type)."""
    if isinstance(vehicle, FloatRates):
        return (Stage(ASCENT, float_altitude, FLOAT), Stage(FLOAT, stop_time, LANDED))
    top = burst_diameter if isinstance(vehicle, FreeBalloon) else burst_altitude
    return (
        Stage(ASCENT, top, DESCENT),
        Stage(FLOAT, stop_time, DESCENT),
        Stage(DESCENT, ground, LANDED),
    )


def end_of_step(phase: Array, s: StepEnd) -> tuple[Array, Array, Array]:
    """``(hit, fraction, next_phase)`` of a member in ``phase`` over the step ``s``.

    Every stage's terminator is evaluated (one member is in one phase; under ``vmap``
    the phase is a traced value) and the member's own crossing is selected before the
    one division of :func:`fraction`: XLA copies this event logic into each of the
    step's ~15 outputs, so its cost counts many times over (benchmarks/PROFILE.md).
    """
    hit = jnp.zeros((), bool)
    one = jnp.ones_like(s.alt1_m)
    num, den = one, one
    nxt = phase
    for stage in stages(s.params.vehicle):
        here = phase == stage.phase
        c = stage.until(s)
        h = here & c.hit
        hit = hit | h
        num = jnp.where(here, c.num, num)
        den = jnp.where(here, c.den, den)
        nxt = jnp.where(h, stage.then, nxt)
    frac = jnp.where(hit, fraction(num, den), one)
    return hit, frac, nxt.astype(jnp.int32)
