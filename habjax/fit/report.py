"""Tables of a fit: residual RMS, reference Cds, the fitted values for a new flight,
effective constants."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import jax.numpy as jnp
import numpy as np

from habjax import balloon as bmod
from habjax import drag, parachute
from habjax.atmosphere import G0_M_S2, gravity, standard_atmosphere
from habjax.drag import FitBound
from habjax.fit.data import _GAS
from habjax.fit.problem import FitProblem
from habjax.fit.shooting import ascent_law, law_class
from habjax.learned import parachute_population
from habjax.state import ASCENT, DESCENT

if TYPE_CHECKING:
    from habjax.fit.optimise import FitResult

from habjax.fit.data import FlightData

# Reference ascent Cds (physics note 3): the seed's "ultra-low drag" 0.05, the
# seed's "published research" band 0.22-0.30, and CUSF's burst calculator (0.25 for a
# 1500 g Kaymont / Hwoyee balloon, habjax.balloon catalogue).
REFERENCE_CDS = {
    "seed_ultra_low_0.05": 0.05,
    "seed_band_low_0.22": 0.22,
    "cusf_0.25": 0.25,
    "seed_band_high_0.30": 0.30,
}


def rms_table(
    problem: FitProblem, theta: Any, *, references: bool = True
) -> dict[str, dict[str, float]]:
    """RMS of vertical-speed [m/s] and altitude [m] residuals per flight and phase.

    ``{flight: {"<set>_<phase>_vz_m_s": rms, "<set>_<phase>_alt_m": rms, ...}}`` for the
    sets ``fit`` (``theta``), ``default`` (habjax's shipped constant Cd, the logged fill,
    the CdA of habjax's default 5 m/s sea-level descent rate) and, with ``references``,
    each of :data:`REFERENCE_CDS` (ascent only; fill as logged).
    """
    seg = problem.segments
    mass = np.array([f.payload_mass_kg for f in problem.flights])
    cda_default = np.asarray(parachute.descent_rate_to_cda(5.0, mass))
    sets = {
        "fit": theta,
        "default": problem.reference_theta(drag.BALLOON_CD_ASCENT_DEFAULT, cda_default),
    }
    if references:
        for name, cd in REFERENCE_CDS.items():
            sets[name] = problem.reference_theta(cd, cda_default)
    out: dict[str, dict[str, float]] = {f.name: {} for f in problem.flights}
    for set_name, th in sets.items():
        dz_all, dv_all = problem.residuals(th)
        for ph_name, ph in (("ascent", ASCENT), ("descent", DESCENT)):
            if set_name in REFERENCE_CDS and ph == DESCENT:
                continue
            for i, fl in enumerate(problem.flights):
                sel = seg.mask & (seg.phase[:, None] == ph) & (seg.flight[:, None] == i)
                if sel.sum() == 0:
                    continue
                dv, dz = dv_all[sel], dz_all[sel]
                out[fl.name][f"{set_name}_{ph_name}_vz_m_s"] = float(np.sqrt(np.mean(dv * dv)))
                out[fl.name][f"{set_name}_{ph_name}_alt_m"] = float(np.sqrt(np.mean(dz * dz)))
    return out


# --------------------------------------------------------------------------------------
# Prediction with a fitted model, and the table
# --------------------------------------------------------------------------------------


def prediction_values(result: FitResult, flight: str | None = None) -> dict[str, Any]:
    """The fitted values for one flight: ``law`` (the ascent-drag law,
    :func:`habjax.fit.ascent_law`), ``fill`` [-], ``cda0_m2`` [m^2], ``cda_slope`` [-] and
    ``burst_diameter_m`` [m] (:func:`habjax.fit.fitted_vehicle` puts them into a vehicle).

    ``flight``: that fitted flight's own values. None: a flight the fit has not seen:
    the shared (or mean; geometric for the leaves fitted as logs) Cd curve and CdA
    slope, the geometric-mean fill, the median burst diameter (an early burst, like
    EOSS-323's, would pull a mean down), and the centre of the parachute's sea-level
    CdA_0 population, whatever the payload (a learned vehicle's, one home:
    :func:`habjax.learned.parachute_population`).
    """
    v = result.values
    bounds = _law_bounds(result.settings.cd_model)
    if flight is not None:
        if flight not in result.flights:
            raise ValueError(f"flight: {flight!r} not in the fit ({', '.join(result.flights)})")
        i = result.flights.index(flight)
        one = {k: float(np.asarray(a)[i]) for k, a in v.items()}
        cd = [one[b.label] for b in bounds]
        return {
            "law": ascent_law(jnp.asarray(cd), result.settings.cd_model),
            **{k: one[k] for k in ("fill", "cda0_m2", "cda_slope", "burst_diameter_m")},
        }
    gmean = lambda a: float(np.exp(np.mean(np.log(np.asarray(a)))))
    cd = [gmean(v[b.label]) if b.log else float(np.mean(v[b.label])) for b in bounds]
    return {
        "law": ascent_law(jnp.asarray(cd), result.settings.cd_model),
        "fill": gmean(v["fill"]),
        "cda0_m2": parachute_population(result).center,
        "cda_slope": float(np.mean(v["cda_slope"])),
        "burst_diameter_m": float(np.median(v["burst_diameter_m"])),
    }


def _law_bounds(cd_model: str) -> tuple[FitBound, ...]:
    return tuple(law_class(cd_model).fit_bounds.values())


def _pm(v: float, s: float, digits: int = 3) -> str:
    if not math.isfinite(s):
        return f"{v:.{digits}f}"
    return f"{v:.{digits}f}+-{s:.{digits}f}"


def format_table(result: FitResult) -> str:
    """The fit as a text table: parameters with 1-sigma, and vertical-speed RMS [m/s]."""
    v, sg = result.values, result.sigmas
    names = [b.label for b in _law_bounds(result.settings.cd_model)]
    lines = []
    kind = "joint" if result.joint else "per flight"
    lines.append(
        f"habjax fit ({kind}; ascent Cd model {result.settings.cd_model!r}, CdA "
        f"model {result.settings.cda_model!r}; loss {result.loss_initial:.0f} -> "
        f"{result.loss:.0f}, {result.n_iterations} L-BFGS-B iterations, "
        f"{result.wall_s:.0f} s)"
    )
    if result.settings.cd_model == "crisis":
        cd_cols = ["Cd_sub", "Cd_sup", "log10Re_c", "width"]
    else:
        cd_cols = ["Cd"]
    head = [
        "flight",
        *cd_cols,
        "fill",
        "CdA0 m2",
        "CdA k/10km",
        "burst D m",
        "vz RMS asc fit/def",
        "vz RMS desc fit/def",
    ]
    rows = []
    for i, name in enumerate(result.flights):
        rms = result.rms.get(name, {})
        row = [name]
        row += [_pm(float(v[k][i]), float(sg[k][i])) for k in names]
        row += [
            _pm(float(v["fill"][i]), float(sg["fill"][i])),
            _pm(float(v["cda0_m2"][i]), float(sg["cda0_m2"][i]), 2),
            _pm(float(v["cda_slope"][i]), float(sg["cda_slope"][i])),
            _pm(float(v["burst_diameter_m"][i]), float(sg["burst_diameter_m"][i]), 2),
        ]
        for ph in ("ascent", "descent"):
            a = rms.get(f"fit_{ph}_vz_m_s", math.nan)
            b = rms.get(f"default_{ph}_vz_m_s", math.nan)
            row.append(f"{a:.2f}/{b:.2f}")
        rows.append(row)
    widths = [max(len(str(r[c])) for r in [head, *rows]) for c in range(len(head))]
    fmt = lambda r: "  ".join(str(x).ljust(w) for x, w in zip(r, widths, strict=True))
    lines.append(fmt(head))
    lines.extend(fmt(r) for r in rows)
    refs = [
        k
        for k in REFERENCE_CDS
        if any(f"{k}_ascent_vz_m_s" in result.rms.get(n, {}) for n in result.flights)
    ]
    if refs:
        lines.append("ascent vz RMS [m/s] with constant reference Cds (fill as logged):")
        for name in result.flights:
            rms = result.rms.get(name, {})
            parts = [f"{k}: {rms.get(f'{k}_ascent_vz_m_s', math.nan):.2f}" for k in refs]
            lines.append(f"  {name}: " + ", ".join(parts))
    return "\n".join(lines)


def steady_ascent_time_s(
    neck_lift_kg: float,
    balloon_mass_kg: float,
    payload_mass_kg: float,
    launch_alt_m: float,
    top_alt_m: float,
    cd: float,
    gas: str = _GAS,
    fill: float = 1.0,
) -> float:
    """Time [s] of a steady ascent with a constant ``cd`` from ``launch_alt_m`` to
    ``top_alt_m`` in US76 air: ``int dz / v(z)``, Simpson's rule on 2001 heights, with the
    steady rate of :func:`habjax.balloon.ascent_rate` (``v = sqrt(2 F g / (rho Cd A))``,
    free lift ``F``, cross-section ``A`` of the ideal-gas volume), vectorised here."""
    from scipy import integrate

    if not top_alt_m > launch_alt_m:
        raise ValueError(
            f"top_alt_m: must be above launch_alt_m, got {top_alt_m} <= {launch_alt_m}"
        )
    moles = fill * bmod.gas_moles_from_neck_lift(neck_lift_kg, balloon_mass_kg, gas)
    free_lift = bmod.neck_lift_from_gas_moles(moles, balloon_mass_kg, gas) - payload_mass_kg
    if free_lift <= 0:
        raise ValueError(f"neck_lift_kg: free lift {free_lift:.3f} kg is not positive")
    zs = np.linspace(launch_alt_m, top_alt_m, 2001)
    atm = standard_atmosphere(zs)
    vol = moles * bmod.R_UNIVERSAL * np.asarray(atm.temperature) / np.asarray(atm.pressure)
    area = np.pi * (0.75 * vol / np.pi) ** (2.0 / 3.0)
    v = np.sqrt(2.0 * free_lift * G0_M_S2 / (np.asarray(atm.density) * cd * area))
    return float(integrate.simpson(1.0 / v, x=zs))


def effective_constant_cd(fl: FlightData, fill: float = 1.0) -> float:
    """The constant ascent Cd that reproduces the flight's observed time from launch to
    burst with the logged fill (times ``fill``): since ``v ~ Cd^-1/2`` in a steady ascent,
    ``Cd = Cd_ref (t_obs / t_ref)^2`` exactly (:func:`steady_ascent_time_s`)."""
    ph = fl.phases
    ref = 0.25
    t_ref = steady_ascent_time_s(
        fl.neck_lift_kg,
        fl.balloon_mass_kg,
        fl.payload_mass_kg,
        ph.launch_alt_m,
        ph.burst_alt_m,
        ref,
        gas=fl.gas,
        fill=fill,
    )
    return ref * (ph.ascent_time_s / t_ref) ** 2


def effective_constant_cda(fl: FlightData) -> float:
    """The constant parachute CdA [m^2] that reproduces the observed descent time from
    burst to landing: a steady descent ``v = sqrt(2 m g / (rho CdA))`` in US76 air takes
    ``t ~ sqrt(CdA)``, so ``CdA = (t_obs / int sqrt(rho / (2 m g)) dz)^2`` exactly."""
    from scipy import integrate

    ph = fl.phases
    zs = np.linspace(ph.landing_alt_m, ph.burst_alt_m, 2001)
    rho = np.asarray(standard_atmosphere(zs).density)
    g = np.asarray(gravity(zs))
    unit = float(integrate.simpson(np.sqrt(rho / (2.0 * fl.payload_mass_kg * g)), x=zs))
    t_obs = ph.landing_time_posix_s - ph.burst_time_posix_s
    return (t_obs / unit) ** 2
