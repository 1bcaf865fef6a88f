"""The PyTrees of a flight: ``Config`` (static), ``Params`` (per member), ``Env``, ``State``.

Data are PyTrees, physics are pure functions. ``Params`` holds what an ensemble member
may vary or a fit may learn (one member; the ensemble vmaps over it), among them the
vehicle (:mod:`habjax.vehicle`: a PyTree of models whose types pick the flight profile
and the drag laws); ``Env`` holds what all members share (the wind field and ground
model); ``Config`` holds the static switches (step size, which forces are on) and is
hashed into the compiled program; ``State`` is the scan carry of one member.

Phases are integers inside one scan: ``ASCENT``, ``FLOAT``, ``DESCENT``, ``LANDED`` (the
flight has ended: landed, or the float profile reached its stop time). A flight starts in
``Params.start_phase`` (any of the first three) at the launch point and altitude.
Time ``t_s`` is seconds since launch; the wind is looked up at
``params.launch_time_s + t_s`` (seconds since the wind field's epoch), so float32 keeps
sub-second resolution (never absolute POSIX seconds in float32, which resolve 128 s).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax.numpy as jnp
from jax import Array

from habjax.geodesy import wrap_lon
from habjax.vehicle import FloatRates, FreeBalloon, Rates, Vehicle
from habjax.winds.base import WindField

__all__ = [
    "ASCENT",
    "FLOAT",
    "DESCENT",
    "LANDED",
    "HELD",
    "PHASES",
    "STRATOSPHERE_ALT_M",
    "Config",
    "Params",
    "Env",
    "State",
    "Events",
    "FlightResult",
    "Rates",
    "FloatRates",
    "FreeBalloon",
    "Vehicle",
]

ASCENT, FLOAT, DESCENT, LANDED = 0, 1, 2, 3
# A member in descent waiting, at its step's start, for the engine's second pass on a
# ground function (habjax.integrate.simulate); never in a result. The phases below
# LANDED are the flying ones.
HELD = 4
PHASES = {"ascent": ASCENT, "float": FLOAT, "descent": DESCENT}  # start phases by name
STRATOSPHERE_ALT_M = 15000.0  # above it the physics ascent may take longer steps [m]


class Config(eqx.Module):
    """Static switches of a flight. Changing any field recompiles.

    The flight profile is not here: it is the type of ``Params.vehicle``.

    Attributes:
        dt_s: time step [s]. The physics integrator is stable for any dt (exponential
            drag update); 2-10 s is usual.
        ascent_dt_s: time step [s] of the constant-rate ascent (``Rates``,
            ``FloatRates``), where the vertical motion is exact and the wind changes
            slowly along the climb; the climb then takes its wind at the step's two
            Gauss-Legendre nodes (two lookups a step). None (default): ``dt_s``
            throughout, as Tawhiri. Physics mode ignores it. Accuracy against ``dt_s``
            60 s and Tawhiri: ``benchmarks/PROFILE.md`` step 5.
        stratosphere_step_factor: physics mode: the ascent above
            :data:`STRATOSPHERE_ALT_M` (15 km) steps ``stratosphere_step_factor * dt_s``
            [s], where the balloon climbs at its terminal speed through a wind that
            changes slowly with height (the GFS levels are kilometres apart there); 1
            (default here): ``dt_s`` throughout; :func:`habjax.prediction.build` uses 3
            for the physics profile. The descent keeps ``dt_s`` (the fall after burst).
            Accuracy: ``benchmarks/physics_dt.py``, ``benchmarks/PROFILE.md`` step 5,
            physics.
        max_flight_time_s: the longest flight the compiled program can fly [s] (its scan
            length; :func:`habjax.prediction.build` rounds it up to a few buckets so that
            requests do not recompile). The flight's own bound is the runtime
            ``Params.max_flight_time_s``; members still flying then are reported as not
            landed.
        save_every: keep the trajectory every ``save_every`` steps (0: no trajectory).
        turbulence: Dryden gusts (physics mode); their strength is the runtime
            ``Params.turbulence_intensity``.
        coriolis, magnus, ground_effect, added_mass: switch the physics-mode forces.
        wind_error: per-member correlated wind perturbation (see :mod:`habjax.ensemble`);
            its sizes are in ``Params``.
        earth_model: ``"wgs84"`` (ellipsoid, default) or ``"sphere"`` (radius 6371009 m,
            CUSF Tawhiri's Earth, for like-for-like comparisons).
        density_model: descent-rate density scaling of the constant-rate profile:
            ``"us76"`` (default) or ``"tawhiri"`` (NASA Glenn fit and Tawhiri's 1.1045
            constant). ``earth_model="sphere", density_model="tawhiri"`` reproduces
            Tawhiri.
        early_exit: stop the loop once every member has ended (a ``while_loop``).
            Reverse-mode differentiation (``jax.grad``) needs a fixed-length scan: set
            False for fits. Forward mode (``jax.jvp``/``jacfwd``) works either way.
    """

    dt_s: float = 20.0
    ascent_dt_s: float | None = None
    stratosphere_step_factor: float = 1.0
    max_flight_time_s: float = 8.0 * 3600.0
    save_every: int = 0
    turbulence: bool = False
    coriolis: bool = False
    magnus: bool = False
    ground_effect: bool = False
    added_mass: bool = True
    wind_error: bool = False
    earth_model: str = "wgs84"
    density_model: str = "us76"
    early_exit: bool = True

    def __check_init__(self) -> None:
        allowed = {
            "earth_model": ("wgs84", "sphere"),
            "density_model": ("us76", "tawhiri"),
        }
        for name, values in allowed.items():
            if getattr(self, name) not in values:
                raise ValueError(
                    f"{name}: unknown {getattr(self, name)!r}; allowed: {', '.join(values)}"
                )
        if not (self.dt_s > 0 and self.max_flight_time_s > 0 and self.save_every >= 0):
            raise ValueError("config: dt_s and max_flight_time_s must be > 0, save_every >= 0")
        if self.ascent_dt_s is not None and not (0 < self.ascent_dt_s <= 600.0):
            raise ValueError(f"ascent_dt: must be 0-600 s, got {self.ascent_dt_s}")
        f = self.stratosphere_step_factor
        if not (1.0 <= f <= 10.0 and (f == 1.0 or f * self.dt_s <= 600.0)):
            raise ValueError(
                f"stratosphere step factor: must be 1-10 with factor x dt <= 600 s, got {f}"
            )

    @property
    def n_steps(self) -> int:
        """Scan length: the flight-time capacity plus room for the two event steps."""
        dt = min(self.dt_s, self.ascent_dt_s or self.dt_s)
        return int(-(-self.max_flight_time_s // dt)) + 3


class Params(eqx.Module):
    """What one member may vary (ensemble) or a fit may learn. Leaves are arrays.

    Units are in the names. ``vehicle`` is what flies (:mod:`habjax.vehicle`); its type
    is the flight profile. ``start_phase`` (int32: ``ASCENT``, ``FLOAT`` or ``DESCENT``)
    is the phase at the launch point (a flight picked up in the air: ``DESCENT`` means
    "burst now"); ``float_stop_s`` ends a float (seconds after launch; inf: never);
    ``max_flight_time_s`` is the flight-time bound [s]. All three are runtime values:
    they do not recompile. ``key`` is the member's PRNG key (turbulence, wind error);
    ``member`` indexes the wind source's forecast-ensemble axis.
    """

    launch_lat_deg: Array
    launch_lon_deg: Array
    launch_alt_m: Array  # altitude of the start point (the ground, or in the air)
    launch_time_s: Array  # seconds since the wind field's epoch
    ground_alt_m: Array  # constant ground elevation (used unless Env.ground_fn is set)
    vehicle: Vehicle
    start_phase: Array  # int32
    float_stop_s: Array
    max_flight_time_s: Array
    # wind error (ensemble): OU in time and altitude
    wind_error_sigma_m_s: Array
    wind_error_tau_s: Array
    wind_error_length_m: Array
    # Dryden gust multiplier, the seed's (1 light, 2 moderate, 4 severe) [-]: a runtime
    # leaf, so a new intensity does not recompile (used when Config.turbulence is on)
    turbulence_intensity: Array
    member: Array  # int: forecast-ensemble member of the wind source
    key: Array  # PRNG key (uint32[2])


class Env(eqx.Module):
    """What all members share: the wind field and, optionally, a ground-height function.

    ``ground_fn(lat_deg, lon_deg) -> elevation_m`` must be jnp-traceable; when None the
    ground is the constant ``Params.ground_alt_m`` (the launch elevation by default). It
    is a PyTree field: a :class:`habjax.terrain.Terrain` (an ``eqx.Module``) passes its
    height grid as a traced leaf, so a new DEM window of the same shape does not
    recompile; a plain function is a static leaf under ``eqx.filter_jit``.
    """

    wind: WindField
    ground_fn: Callable[[Array, Array], Array] | None = None
    # Upper bounds [m] of ``ground_fn`` (a habjax.ground_lookup.GroundBound; None:
    # unknown). Set by the engine's loop (:func:`habjax.integrate.simulate`) so that the
    # ground is looked up only for members that can reach it (:mod:`habjax.ground_lookup`).
    ground_bound: Any = None
    # Set by the engine's loop on a terrain (habjax.integrate.simulate): the ground is not
    # looked up inside the step. A habjax.ground_lookup.HoldBox (the first pass): a member
    # in descent whose step could end at or below its bound is held (phase HELD) for the
    # second. A habjax.ground_lookup.NoLookup (the second pass): nobody is held, and the
    # ground is looked up after each block (habjax.ground_lookup.land_block).
    hold_bound: Any = None

    def ground(self, params: Params, lat_deg: Array, lon_deg: Array) -> Array:
        if self.ground_fn is None:
            return params.ground_alt_m
        return jnp.asarray(self.ground_fn(lat_deg, lon_deg), params.ground_alt_m.dtype)


class Events(eqx.Module):
    """Burst and landing (or end-of-float) points, recorded inside the step."""

    burst_t_s: Array
    burst_lat_deg: Array
    burst_lon_deg: Array
    burst_alt_m: Array
    land_t_s: Array
    land_lat_deg: Array
    land_lon_deg: Array
    land_alt_m: Array


class State(eqx.Module):
    """Scan carry of one member."""

    t_s: Array  # seconds since launch
    lat0_deg: Array  # launch point (constant)
    lon0_deg: Array
    dlat_deg: Array  # offset from the launch point: float32 keeps ~1 cm resolution
    dlon_deg: Array  # (wrapped to [-180, 180)), where absolute degrees would round to ~1 m
    alt_m: Array
    pos_comp: Array  # (3,) Kahan compensation of (dlat, dlon, alt): float32 steps of
    # a few metres would otherwise lose ~0.2 % of each increment to rounding
    vel_m_s: Array  # (3,) ground velocity east, north, up
    # (3,) velocity [m/s] of the air (wind + wind error + gust) the member moved in over
    # its last step; the physics mode carries the relative velocity vel - air across steps
    air_m_s: Array
    gust_m_s: Array  # (3,) turbulence (Dryden / OU)
    wind_err_m_s: Array  # (2,) correlated wind error east, north
    phase: Array  # int32: ASCENT, FLOAT, DESCENT, LANDED (HELD inside the engine's loop)
    step: Array  # int32 step counter (the step noise: habjax.step_noise.step_normals)
    max_alt_m: Array
    left_domain: Array  # bool: the member met winds outside the source's domain
    events: Events

    @property
    def lat_deg(self) -> Array:
        return self.lat0_deg + self.dlat_deg

    @property
    def lon_deg(self) -> Array:
        return wrap_lon(self.lon0_deg + self.dlon_deg)


class FlightResult(eqx.Module):
    """Per-member outcome (arrays with a leading member axis after vmap).

    ``land_*`` hold the landing point, or for the float profile the end-of-float point
    (``landed`` False, ``ended`` True). ``trajectory`` is None unless
    ``Config.save_every > 0``: then arrays (n_saved,) of t_s, lat, lon, alt, phase.
    """

    burst_t_s: Array
    burst_lat_deg: Array
    burst_lon_deg: Array
    burst_alt_m: Array
    land_t_s: Array
    land_lat_deg: Array
    land_lon_deg: Array
    land_alt_m: Array
    flight_time_s: Array
    max_alt_m: Array
    burst: Array  # bool: burst happened
    landed: Array  # bool: reached the ground
    ended: Array  # bool: landed, or float profile reached its stop time
    left_domain: Array  # bool
    burst_failed: Array  # bool: physics/standard mode, no burst before the time bound
    trajectory: dict[str, Array] | None = None
