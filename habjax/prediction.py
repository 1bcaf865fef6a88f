"""The user-facing prediction API: describe a launch and a flight, get a prediction.

    >>> import habjax
    >>> p = habjax.predict(habjax.Launch(52.2, 0.1))     # embedded seed winds
    >>> p.landing
    >>> e = habjax.predict_ensemble(habjax.Launch(52.2, 0.1), members=1000)
    >>> e.dispersion.cep50_m

Everything here is host side: :class:`Launch` and :class:`Flight` (:mod:`habjax.spec`)
validate the inputs (``ValueError`` naming the field and the allowed range, before
anything is compiled), :func:`build` (:mod:`habjax.build_flight`) turns them into the
engine's ``Params``/``Config`` PyTrees, and :func:`predict` / :func:`predict_ensemble`
run :func:`habjax.integrate.simulate` (or the ensemble) and convert the result back to
Python floats and NumPy arrays.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from habjax.aot import aot_jit
from habjax.build_flight import build, default_wind, resolve_launch
from habjax.dispersion import Dispersion, dispersion
from habjax.ensemble import EnsembleRun, Uncertainty, run_ensemble
from habjax.inputs import InputError, iso, parse_time
from habjax.integrate import simulate
from habjax.outcome import (
    check_left_domain,
    dispersion_mask,
    ensemble_warnings,
    flight_warnings,
    outcome,
)
from habjax.spec import Flight, Launch
from habjax.state import FlightResult
from habjax.winds.base import WindField

__all__ = [
    "Launch",
    "Flight",
    "Prediction",
    "EnsemblePrediction",
    "parse_time",
    "iso",
    "default_wind",
    "build",
    "resolve_launch",
    "predict",
    "predict_ensemble",
    "summarise_ensemble",
]

#: ``filter_jit(simulate)``, kept compiled across processes (:mod:`habjax.aot`).
_simulate_jit = aot_jit(simulate)


def _fields(obj: Any) -> dict[str, Any]:
    """A dataclass's fields without ``dataclasses.asdict``'s deep copy (which copies
    every array: a jitted ``copy`` per device array, a second host copy of each)."""
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}


def _host_result(res: FlightResult) -> dict[str, Any]:
    return {
        k: np.asarray(v) for k, v in _fields(res).items() if v is not None and k != "trajectory"
    }


@dataclass
class Prediction:
    """A deterministic prediction (Python floats, NumPy trajectory)."""

    launch: Launch
    flight: Flight
    launch_posix_s: float
    result: dict[str, Any]
    trajectory: dict[str, np.ndarray] | None
    info: dict[str, Any] = field(default_factory=dict)
    wind_source: str = ""
    ground: dict[str, Any] = field(default_factory=dict)  # habjax.terrain.flight
    vehicle: dict[str, Any] | None = None  # habjax.learned_flight.describe: file, flights

    def _point(self, prefix: str) -> dict[str, Any] | None:
        t = float(self.result[f"{prefix}_t_s"])
        if not math.isfinite(t):
            return None
        return {
            "datetime": iso(self.launch_posix_s + t),
            "time_s": t,
            "latitude": float(self.result[f"{prefix}_lat_deg"]),
            "longitude": float(self.result[f"{prefix}_lon_deg"]),
            "altitude": float(self.result[f"{prefix}_alt_m"]),
        }

    @property
    def vehicle_note(self) -> str:
        """The learned vehicle in one line (its file, the flights of its fit); ''."""
        v = self.vehicle
        if not v:
            return ""
        return f"{v['file'] or v['name']} (fit on {', '.join(v['flights']) or 'no flights'})"

    @property
    def burst(self) -> dict[str, Any] | None:
        return self._point("burst")

    @property
    def end(self) -> dict[str, Any] | None:
        """The flight's last point: its landing, its float end, or where the time bound
        stopped it in the air (see :attr:`outcome`)."""
        return self._point("land")

    @property
    def landing(self) -> dict[str, Any] | None:
        """The landing (or a float flight's end at its stop time); None for a flight
        that ended in the air (:mod:`habjax.outcome`): never an invented landing."""
        return self._point("land") if bool(self.result["ended"]) else None

    @property
    def outcome(self) -> str:
        """``landed``, ``float_ended``, ``no_burst`` or ``not_landed``
        (:func:`habjax.outcome.outcome`)."""
        return outcome(self.flags)

    @property
    def warnings(self) -> list[str]:
        """What a reader of the result must know: ended in the air, left the winds."""
        end = self.end
        return flight_warnings(self.flags, self.flight.profile, end["altitude"] if end else 0.0)

    @property
    def flags(self) -> dict[str, bool]:
        return {
            k: bool(self.result[k])
            for k in ("burst", "landed", "ended", "left_domain", "burst_failed")
        }

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "launch": {
                "datetime": iso(self.launch_posix_s),
                "latitude": self.launch.latitude_deg,
                "longitude": self.launch.longitude_deg,
                "altitude": self.launch.altitude_m,
            },
            "flight": dataclasses.asdict(self.flight)
            | {
                "stop_time": str(self.flight.stop_time)
                if self.flight.stop_time is not None
                else None
            },
            "outcome": self.outcome,
            "burst": self.burst,
            "landing": self.landing,
            "end": self.end,
            "flight_time_s": float(self.result["flight_time_s"]),
            "max_altitude_m": float(self.result["max_alt_m"]),
            "flags": self.flags,
            "warnings": self.warnings,
            "winds": self.wind_source,
            "ground": self.ground,
            "vehicle": self.vehicle,
            "info": {k: float(v) for k, v in self.info.items()},
        }
        return out


def predict(
    launch: Launch,
    flight: Flight | None = None,
    winds: WindField | None = None,
    *,
    dt_s: float | None = None,
    save_every: int = 1,
    max_flight_time_s: float | None = None,
    terrain: Any = None,
    vehicle: Any = None,
    **config: Any,
) -> Prediction:
    """One deterministic flight. ``winds`` defaults to the embedded seed profile.

    ``save_every`` keeps the trajectory every k steps (0: none). ``terrain``: a
    :class:`habjax.terrain.Terrain` or a DEM path to land on (an omitted launch altitude
    is then the terrain's height there). Further keyword arguments are
    :class:`~habjax.state.Config` fields (``turbulence``, ``coriolis``...).
    ``vehicle``: a learned vehicle (a ``vehicle.json`` path or a
    :class:`~habjax.learned.LearnedVehicle`) whose nominal values the physics profile
    flies (:mod:`habjax.learned_flight`).
    """
    flight = Flight() if flight is None else flight
    launch, terrain = resolve_launch(launch, terrain)
    vehicle = _load(vehicle)
    b = build(
        launch,
        flight,
        winds,
        dt_s=dt_s,
        save_every=save_every,
        max_flight_time_s=max_flight_time_s,
        terrain=terrain,
        vehicle=vehicle,
        **config,
    )
    res = _simulate_jit(b.params, b.env, b.cfg)
    traj = None
    if res.trajectory is not None:
        traj = {k: np.asarray(v) for k, v in res.trajectory.items()}
        traj = _trim_trajectory(traj, res)
    from habjax.terrain.flight import ground_report

    ground = ground_report(
        terrain, float(res.land_lat_deg), float(res.land_lon_deg), float(b.params.ground_alt_m)
    )
    return Prediction(
        launch,
        flight,
        b.launch_posix_s,
        _host_result(res),
        traj,
        b.info,
        b.env.wind.describe(),
        ground,
        b.vehicle,
    )


def _load(vehicle: Any) -> Any:
    """A learned vehicle read once (None stays None)."""
    if vehicle is None:
        return None
    from habjax.learned_flight import load_vehicle

    return load_vehicle(vehicle)


def _trim_trajectory(traj: dict[str, np.ndarray], res: FlightResult) -> dict[str, np.ndarray]:
    """Drop the repeated frozen samples after landing; append the exact landing point."""
    t = traj["t_s"]
    last = int(np.searchsorted(t, float(res.flight_time_s), side="left"))
    keep = {k: v[: last + 1] for k, v in traj.items()}
    if bool(res.ended) and keep["t_s"][-1] < float(res.land_t_s):
        for k, src in (
            ("t_s", res.land_t_s),
            ("lat_deg", res.land_lat_deg),
            ("lon_deg", res.land_lon_deg),
            ("alt_m", res.land_alt_m),
        ):
            keep[k] = np.append(keep[k], np.asarray(src))
        keep["phase"] = np.append(keep["phase"], keep["phase"][-1])
    return keep


@dataclass
class EnsemblePrediction:
    """An ensemble: the deterministic (nominal) flight, every member, the dispersion."""

    deterministic: Prediction
    run: EnsembleRun
    dispersion: Dispersion
    uncertainty: Uncertainty
    geography: dict[str, Any] = field(default_factory=dict)  # water_probability, ...

    @property
    def members(self) -> dict[str, np.ndarray]:
        return {
            k: v
            for k, v in _fields(self.run.results).items()
            if v is not None and k != "trajectory"
        }

    @property
    def warnings(self) -> list[str]:
        """The deterministic flight's warnings, then the members' (outside the winds,
        ended in the air: both left out of the dispersion)."""
        r = self.run.results
        return self.deterministic.warnings + ensemble_warnings(r.ended, r.left_domain)

    def to_dict(self) -> dict[str, Any]:
        d = self.deterministic.to_dict()
        r = self.run.results
        d["warnings"] = self.warnings
        d["ensemble"] = {
            "members": self.run.n_members,
            "uncertainty": dataclasses.asdict(self.uncertainty),
            "fraction_landed": float(np.mean(r.landed)),
            "fraction_left_domain": float(np.mean(r.left_domain)),
            "fraction_in_dispersion": float(np.mean(dispersion_mask(r.ended, r.left_domain))),
            **self.geography,
            "dispersion": self.dispersion.to_dict(),
        }
        if self.deterministic.vehicle is not None:
            from habjax.learned_flight import REPLACED_UNCERTAINTY

            d["ensemble"]["sampled_from_vehicle"] = [
                "ascent drag parameters (the fit's covariance)",
                "fill",
                "parachute CdA and its slope",
                "burst diameter (Weibull)",
            ]
            d["ensemble"]["uncertainty_replaced_by_vehicle"] = list(REPLACED_UNCERTAINTY)
        return d


def predict_ensemble(
    launch: Launch,
    flight: Flight | None = None,
    winds: WindField | None = None,
    *,
    members: int = 1000,
    seed: int = 0,
    uncertainty: Uncertainty | None = None,
    dt_s: float | None = None,
    chunk_size: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    max_flight_time_s: float | None = None,
    terrain: Any = None,
    vehicle: Any = None,
    **config: Any,
) -> EnsemblePrediction:
    """A Monte Carlo ensemble of ``members`` flights about the nominal one.

    Returns the deterministic flight, the per-member results and the dispersion
    (mean, ellipses, KDE contours, CEP about the mean and about the deterministic run),
    computed over the members that ended inside the winds (:mod:`habjax.outcome`).
    Raises ValueError naming ``winds`` when more than
    :data:`~habjax.outcome.MAX_LEFT_DOMAIN_FRACTION` of the members left the winds.

    ``vehicle`` (a ``vehicle.json`` path or a :class:`~habjax.learned.LearnedVehicle`):
    the nominal flight uses its nominal values and every member draws the drag
    parameters, fill, parachute CdA and slope and burst diameter from its distributions,
    instead of the ``uncertainty`` fractions of those (which must be their defaults or
    0; :mod:`habjax.learned_flight`).
    """
    flight = Flight() if flight is None else flight
    unc = Uncertainty() if uncertainty is None else uncertainty
    launch, terrain = resolve_launch(launch, terrain)
    vehicle = _load(vehicle)
    if vehicle is not None:
        from habjax.learned_flight import vehicle_uncertainty

        unc = vehicle_uncertainty(unc)
    det = predict(
        launch,
        flight,
        winds,
        dt_s=dt_s,
        save_every=1,
        max_flight_time_s=max_flight_time_s,
        terrain=terrain,
        vehicle=vehicle,
        **config,
    )
    cfg_extra = dict(config)
    cfg_extra.setdefault("wind_error", unc.wind_sigma_m_s > 0)
    b = build(
        launch,
        flight,
        winds,
        dt_s=dt_s,
        save_every=0,
        max_flight_time_s=max_flight_time_s,
        terrain=terrain,
        vehicle=vehicle,
        **cfg_extra,
    )
    run = run_ensemble(
        b.params,
        b.env,
        b.cfg,
        members,
        key=seed,
        uncertainty=unc,
        chunk_size=chunk_size,
        progress=progress,
        prior=b.prior,
    )
    return summarise_ensemble(det, run, unc, terrain)


def summarise_ensemble(
    det: Prediction, run: EnsembleRun, unc: Uncertainty, terrain: Any = None
) -> EnsemblePrediction:
    """The :class:`EnsemblePrediction` of a deterministic flight and its members: the
    dispersion over the members that ended inside the winds, the water-landing
    probability and the ground the members landed on. Raises
    :class:`~habjax.inputs.InputError` naming ``winds`` when too many left the winds,
    ``members`` when none ended inside them."""
    r = run.results
    land = det.landing
    check_left_domain(r.left_domain)
    counted = dispersion_mask(r.ended, r.left_domain)
    if not counted.any():
        raise InputError(
            "members",
            counted.size,
            "members that end inside the wind data",
            f"none of the {counted.size} members ended inside the wind data "
            f"({int(np.sum(r.left_domain))} left it, {int(np.sum(~np.asarray(r.ended)))} "
            "ended in the air at the time bound); nothing to summarise",
        )
    disp = dispersion(
        r.land_lat_deg,
        r.land_lon_deg,
        landed=counted,
        burst_alt_m=r.burst_alt_m,
        flight_time_s=r.flight_time_s,
        deterministic_latlon=(land["latitude"], land["longitude"]) if land else None,
    )
    from habjax.terrain.flight import water_probability

    geo: dict[str, Any] = {
        "water_probability": water_probability(r.land_lat_deg, r.land_lon_deg, counted),
        "ground_model": "terrain" if terrain is not None else "constant",
        "ground_altitude_p50_m": float(np.median(r.land_alt_m[counted])),
    }
    if terrain is not None:
        on_dem = terrain.covers(r.land_lat_deg[counted], r.land_lon_deg[counted])
        geo["fraction_outside_terrain"] = float(np.mean(~on_dem))
    return EnsemblePrediction(det, run, disp, unc, geo)
