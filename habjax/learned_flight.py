"""Predicting with a learned vehicle (``vehicle.json``, :mod:`habjax.learned`).

``habjax predict/batch/serve --vehicle FILE`` and ``habjax.predict(..., vehicle=...)``
fly the physics profile with what the fit learned instead of catalogue defaults:

* the deterministic flight uses the vehicle's nominal values (:func:`nominal`): its
  ascent drag law with the fitted parameters, the median fill correction (on a neck-lift
  fill: the gas amount is the neck-lift amount times it), the median parachute CdA (the
  canopy's; per kilogram of payload times the payload for a file of that earlier
  population) and its altitude slope, and the median of the burst law's normal part
  (its family's: Weibull, log-normal or normal, :mod:`habjax.burst_law`; relative to
  the catalogue balloon's nominal burst diameter, or the vehicle's absolute law for a
  balloon given by mass);
* an ensemble draws these quantities per member from the vehicle's distributions
  (:meth:`habjax.learned.VehiclePrior.draw`, applied by :func:`perturb_member`): the drag
  parameters from the fit's covariance, fill, CdA, slope and burst diameter from their
  populations. Exactly the hand-set :class:`~habjax.ensemble.Uncertainty` fractions
  of those quantities (:data:`REPLACED_UNCERTAINTY`) are switched off; the others
  (ascent-rate target, payload mass, launch time, wind error) keep theirs.

What the vehicle sets may not also be given (:data:`VEHICLE_SETS`): a flight with
``balloon_cd_model``, ``balloon_cd``, ``burst_diameter_m`` or a parachute is an
:class:`~habjax.inputs.InputError` naming both, never a silent override. A vehicle
flies the physics profile only.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

from habjax import balloon as bmod
from habjax import drag
from habjax.inputs import INPUTS, InputError
from habjax.learned import (
    DRAG_NAMES,
    LearnedVehicle,
    VehiclePrior,
    free_lift_fraction,
    read_vehicle,
)

__all__ = [
    "VEHICLE_SETS",
    "REPLACED_UNCERTAINTY",
    "VehicleNominal",
    "load_vehicle",
    "describe",
    "nominal",
    "vehicle_uncertainty",
    "perturb_member",
    "load_registry",
    "pick_vehicle",
]

#: Flight inputs (table names) whose values a learned vehicle sets.
VEHICLE_SETS = (
    "balloon_cd_model",
    "balloon_cd",
    "burst_diameter",
    "parachute",
    "parachute_diameter",
    "parachute_cda",
    "parachute_cda_slope",
)
#: Uncertainty fields whose hand-set spreads a vehicle's distributions replace.
REPLACED_UNCERTAINTY = ("fill_frac", "burst_diameter_frac", "balloon_cd_frac", "parachute_cda_frac")


def load_vehicle(value: str | Path | LearnedVehicle) -> LearnedVehicle:
    """A vehicle from a file path (or the vehicle itself). Raises :class:`InputError`
    naming ``vehicle`` and why for a missing, unreadable or malformed file."""
    if isinstance(value, LearnedVehicle):
        return value
    try:
        return read_vehicle(value)
    except ValueError as exc:
        why = str(exc).removeprefix("vehicle: ")
        raise InputError(
            "vehicle",
            str(value),
            "a habjax-vehicle/1 JSON file (habjax fit --out vehicle.json)",
            f"{value}: {why}" if str(value) not in why else why,
        ) from None


def describe(vehicle: LearnedVehicle) -> dict[str, Any]:
    """What every output says about the vehicle used: its file (name only), its name,
    the flights its fit used, its drag law and the habjax version that wrote it."""
    return {
        "file": Path(vehicle.source).name if vehicle.source else None,
        "name": vehicle.name,
        "flights": [str(f.get("name", "")) for f in vehicle.flights],
        "ascent_drag_law": vehicle.drag_law,
        "habjax_version": vehicle.habjax_version,
    }


@dataclasses.dataclass(frozen=True)
class VehicleNominal:
    """The flight with the vehicle's nominal values filled in, the ascent-drag ``law``,
    the ``fill`` correction of a neck-lift fill [-], the vehicle's ``prior`` for the
    ensemble and its :func:`describe` dict."""

    flight: Any  # habjax.spec.Flight
    law: drag.AscentDrag
    fill: float
    prior: VehiclePrior
    about: dict[str, Any]


def _check_flight(flight: Any) -> None:
    if flight.profile != "physics":
        raise InputError(
            ("vehicle", "profile"),
            flight.profile,
            "profile physics",
            f"a learned vehicle flies the physics profile, not {flight.profile!r}",
            label="vehicle",
        )
    for name in VEHICLE_SETS:
        inp = INPUTS[name]
        value = getattr(flight, inp.field or name)
        if value is not None and value != inp.default:
            raise InputError(
                ("vehicle", name),
                value,
                f"not given with a vehicle (the vehicle sets {inp.label})",
                f"the vehicle sets {inp.label}; {value!r} contradicts it (drop one)",
                label="vehicle",
            )


def nominal(vehicle: LearnedVehicle, flight: Any, dtype: Any) -> VehicleNominal:
    """The vehicle's nominal flight of ``flight`` (module docstring); ``dtype`` is the
    engine's float type. Raises :class:`InputError` for a flight that contradicts it."""
    _check_flight(flight)
    spec = bmod.balloon_spec(flight.balloon) if flight.balloon else None
    nominal_d = spec.burst_diameter_m if spec is not None else None
    m_b = flight.balloon_mass_kg if flight.balloon_mass_kg is not None else None
    if m_b is None and spec is not None:
        m_b = spec.mass_kg
    flf = None  # a neck-lift fill places the fill median on the population's covariate
    if flight.neck_lift_kg is not None and m_b is not None:
        flf = free_lift_fraction(flight.neck_lift_kg, m_b, flight.payload_mass_kg)
    prior = vehicle.prior(flight.payload_mass_kg, nominal_d, dtype, free_lift_fraction=flf)
    m = {k: jax.device_get(v) for k, v in prior.mean().items()}
    values = dict(zip(vehicle.drag_names, vehicle.drag_values, strict=True))
    law: drag.AscentDrag
    if vehicle.drag_law == "constant":
        law = drag.ConstantCd(jnp.asarray(values["cd"], dtype))
    else:
        law = drag.CrisisCd(*(jnp.asarray(values[k], dtype) for k in DRAG_NAMES["crisis"]))
    fl = dataclasses.replace(
        flight,
        burst_diameter_m=float(m["burst_diameter_m"]),
        parachute_cda_m2=float(m["cda0_m2"]),
        parachute_cda_slope=float(m["cda_slope"]),
    )
    fill = float(m["fill"]) if flight.neck_lift_kg is not None else 1.0
    return VehicleNominal(fl, law, fill, prior, describe(vehicle))


def vehicle_uncertainty(unc: Any) -> Any:
    """``unc`` (an :class:`~habjax.ensemble.Uncertainty`) with the spreads the vehicle
    replaces (:data:`REPLACED_UNCERTAINTY`) set to 0. A value other than its default or
    0 contradicts the vehicle: :class:`InputError` naming ``unc_<field>``."""
    defaults = type(unc)()
    for name in REPLACED_UNCERTAINTY:
        v = getattr(unc, name)
        if v != 0 and not math.isclose(v, getattr(defaults, name)):
            raise InputError(
                ("vehicle", "unc_" + name),
                v,
                "its default or 0 with a vehicle",
                f"the vehicle's distributions replace uncertainty {name}; {v} contradicts it",
                label="vehicle",
            )
    return dataclasses.replace(unc, **dict.fromkeys(REPLACED_UNCERTAINTY, 0.0))


def perturb_member(prior: VehiclePrior, v: Any, key: jax.Array) -> Any:
    """Ensemble member ``v`` (a :class:`~habjax.vehicle.FreeBalloon` of the vehicle's
    nominal flight) with what the vehicle knows drawn from its distributions
    (:meth:`~habjax.learned.VehiclePrior.draw` with ``key``): the drag law's parameters,
    the gas amount (times the drawn fill over the median fill), the parachute's sea-level
    CdA and its slope, the burst diameter. Everything else of ``v`` is kept (traced)."""
    d, m = prior.draw(key), prior.mean()
    b, chute = v.balloon, v.parachute
    dt = b.gas_moles.dtype
    p = d["drag"].astype(dt)
    law: drag.AscentDrag = (
        drag.ConstantCd(p[0])
        if isinstance(b.drag, drag.ConstantCd)
        else drag.CrisisCd(p[0], p[1], p[2], p[3])
    )
    balloon = dataclasses.replace(
        b,
        gas_moles=b.gas_moles * (d["fill"] / m["fill"]).astype(dt),
        burst_diameter_m=d["burst_diameter_m"].astype(dt),
        drag=law,
    )
    parachute = dataclasses.replace(
        chute, cda_m2=d["cda0_m2"].astype(dt), cda_slope=d["cda_slope"].astype(dt)
    )
    return dataclasses.replace(v, balloon=balloon, parachute=parachute)


def load_registry(
    pairs: Sequence[str] = (), directory: str | Path | None = None
) -> dict[str, LearnedVehicle]:
    """The vehicles a server offers by name: ``NAME=FILE`` pairs (``habjax serve
    --vehicle``) and every ``*.json`` of ``directory`` under its file stem
    (``--vehicle-dir``). Raises :class:`InputError` naming ``vehicle`` for a malformed
    pair, a repeated name, a missing directory or a bad file."""
    out: dict[str, LearnedVehicle] = {}
    entries: list[tuple[str, Path]] = []
    for pair in pairs:
        name, sep, file = str(pair).partition("=")
        if not sep or not name.strip() or not file.strip():
            raise InputError("vehicle", pair, "NAME=FILE", f"{pair!r} is not NAME=FILE")
        entries.append((name.strip(), Path(file.strip())))
    if directory is not None:
        d = Path(directory)
        if not d.is_dir():
            raise InputError("vehicle", str(d), "a directory", f"{d} is not a directory")
        entries += [(p.stem, p) for p in sorted(d.glob("*.json"))]
    for name, path in entries:
        if name in out:
            raise InputError("vehicle", name, "distinct names", f"{name!r} is registered twice")
        out[name] = load_vehicle(path)
    return out


def pick_vehicle(registry: Mapping[str, LearnedVehicle], name: str) -> LearnedVehicle:
    """The registered vehicle ``name``; :class:`InputError` naming ``vehicle`` and the
    allowed names for any other (a request never names a file)."""
    if name in registry:
        return registry[name]
    allowed = ", ".join(sorted(registry)) or "none (the server has no --vehicle)"
    raise InputError("vehicle", name, allowed, f"unknown {str(name)[:64]!r}; allowed: {allowed}")
