"""The ensemble's one-sigma uncertainties (:class:`Uncertainty`): plain numbers, checked
against :data:`UNCERTAINTY_MAX`; importing this module imports no jax (the CLI builds its
``--unc-*`` flags from it). :mod:`habjax.ensemble` draws the members from them."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from habjax.inputs import InputError

if TYPE_CHECKING:
    import jax

__all__ = ["UNCERTAINTY_MAX", "Uncertainty"]

# Largest accepted uncertainty of each kind: beyond these an ensemble says nothing (a
# 30 m/s wind error per component is no forecast; a relative sigma of 1 makes a rate
# negative one draw in six).
UNCERTAINTY_MAX = {
    **{
        name: 0.5
        for name in (
            "ascent_rate_frac",
            "burst_alt_frac",
            "descent_rate_frac",
            "fill_frac",
            "burst_diameter_frac",
            "balloon_cd_frac",
            "parachute_cda_frac",
            "payload_mass_frac",
        )
    },
    "launch_time_s": 86400.0,  # [s]
    "wind_sigma_m_s": 30.0,  # [m/s]
    "wind_tau_s": 30 * 86400.0,  # [s]
    "wind_length_m": 1.0e6,  # [m]
}


@dataclass(frozen=True)
class Uncertainty:
    """One-sigma uncertainties of a launch (Gaussian unless stated). Set any to 0 to fix it.

    Defaults, and why:

    * ``ascent_rate_frac`` 0.05: a hand-filled balloon's ascent rate misses its target by
      a few percent to ten (CUSF's burst calculator and the EOSS flights in
      ``../shared/data`` show 5-10 % between planned and flown).
    * ``burst_alt_frac`` 0.05 (constant-rate modes) and ``burst_diameter_frac`` 0.04
      (physics): latex burst diameters scatter by several percent about the
      catalogue value, about 1-2 km in burst altitude.
    * ``descent_rate_frac`` 0.10 and ``parachute_cda_frac`` 0.10: canopy Cd varies with
      oscillation and porosity (seed parachute table: Cd ranges 0.05 wide on 0.8).
    * ``fill_frac`` 0.03 (physics: gas amount), ``balloon_cd_frac`` 0.10 (a factor on
      the ascent-drag law's Cd: the leaves it names; ASTRA's and the sphere's curves have
      none), ``payload_mass_frac`` 0.02.
    * ``launch_time_s`` 300: launches slip by minutes.
    * wind error ``wind_sigma_m_s`` 2.0 per component, correlated as an Ornstein-Uhlenbeck
      process in time (``wind_tau_s`` 6 h) and in altitude travelled
      (``wind_length_m`` 3 km): short-range GFS wind errors are 2-4 m/s (vector RMS) in
      the troposphere and correlated over kilometres vertically and hours in time, so
      independent per-step noise would average out and understate the spread.
    * ``forecast_members``: map member i to forecast member ``i % n`` of the wind
      source (GEFS) when the source has several.
    """

    ascent_rate_frac: float = 0.05
    burst_alt_frac: float = 0.05
    descent_rate_frac: float = 0.10
    fill_frac: float = 0.03
    burst_diameter_frac: float = 0.04
    balloon_cd_frac: float = 0.10
    parachute_cda_frac: float = 0.10
    payload_mass_frac: float = 0.02
    launch_time_s: float = 300.0
    wind_sigma_m_s: float = 2.0
    wind_tau_s: float = 6.0 * 3600.0
    wind_length_m: float = 3000.0
    forecast_members: bool = True

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool):
                continue
            hi = UNCERTAINTY_MAX.get(f.name, math.inf)
            if not (math.isfinite(v) and 0 <= v <= hi):
                raise InputError(
                    "unc_" + f.name,
                    v,
                    f"0 to {hi:g}",
                    f"{v} is outside the allowed range 0 to {hi:g}",
                    label=f"uncertainty {f.name}",
                )
        for name in ("wind_tau_s", "wind_length_m"):
            if getattr(self, name) <= 0:
                v = getattr(self, name)
                raise InputError(
                    "unc_" + name, v, "> 0", f"must be > 0, got {v}", label=f"uncertainty {name}"
                )

    def as_arrays(self, dtype: jax.typing.DTypeLike) -> dict[str, jax.Array]:
        """The sigmas as a dict of arrays (traced: new values do not recompile)."""
        from habjax.startup import device_array  # host-built: no conversion program

        return {
            f.name: device_array(
                getattr(self, f.name), bool if f.name == "forecast_members" else dtype
            )
            for f in dataclasses.fields(self)
        }

    @classmethod
    def none(cls) -> Uncertainty:
        """No perturbation at all (every member equals the nominal flight)."""
        zero = {
            f.name: 0.0
            for f in dataclasses.fields(cls)
            if f.type in ("float", float) and f.name not in ("wind_tau_s", "wind_length_m")
        }
        return cls(**zero, forecast_members=False)
