"""Latex balloons, lifting gas, fill and the free-lift burst calculator (physics note 9).

The catalogue is the table of the CUSF burst calculator (projecthorus/cusf-burst-calc:
Kaymont Totex, Hwoyee and Pawan balloons: mass, burst diameter, Cd; manufacturer
specifications, the Hwoyee and Pawan Cd values called guesswork by its authors).
``tests/test_balloon.py`` checks this copy against ``../shared/data/reference/
latex_balloons_cusf.csv``.

Physics (host side, NumPy/SciPy, used to set up a flight):

* Gas: ideal gas at ambient pressure and temperature (zero superpressure), so
  ``V = n R T / p``; helium 4.002602 g/mol, hydrogen 2.01588 g/mol.
* Neck lift (what a balloon lifts besides itself, measured at the neck on the ground):
  ``L_neck = V (rho_air - rho_gas) - m_balloon``; free lift = ``L_neck - m_payload``.
  With an ideal gas at ambient p and T, the net upward force ``free lift x g`` is the
  same at every altitude (up to the change of g).
* Steady ascent: the net lift balances drag, ``F = 0.5 rho Cd A v^2``, so
  ``v = sqrt(2 F / (rho Cd A))`` with ``A`` growing as the balloon expands; with a
  Cd(Re) law, the fixed point of :func:`steady_ascent_rate`. The engine uses it with
  ``F = (rho V - m) g(z)`` (launch at terminal rate), the burst calculator with
  ``F = free lift x g0`` (CUSF's convention).
* The balloon of a flight is :class:`Balloon`, an ``eqx.Module`` (mass, burst diameter,
  gas amount and molar mass: array leaves; the ascent-drag law of :mod:`habjax.drag`:
  a sub-PyTree whose type picks the law).
* Burst: where the diameter reaches the burst diameter, i.e. where
  ``T / p = V_burst / (n R)`` in the atmosphere.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from habjax import drag
from habjax.aot import aot_jit
from habjax.atmosphere import G0_M_S2, standard_atmosphere
from habjax.catalogue import BALLOON_CATALOGUE, GASES
from habjax.drag import FitBound
from habjax.inputs import InputError
from habjax.startup import device_array

__all__ = [
    "Balloon",
    "gas_volume",
    "volume_diameter",
    "steady_ascent_rate",
    "GASES",
    "BalloonSpec",
    "BALLOONS",
    "balloon_spec",
    "gas_molar_mass",
    "gas_moles_from_neck_lift",
    "gas_moles_from_volume",
    "neck_lift_from_gas_moles",
    "ascent_rate",
    "burst_altitude",
    "us76_air",
    "BurstCalc",
    "burst_calculator",
]

R_UNIVERSAL = 8.314462618  # [J/(mol K)]
M_AIR_KG_MOL = 0.0289644  # molar mass of dry air (US76) [kg/mol]
ASCENT_RATE_ITERATIONS = 12  # fixed-point iterations of steady_ascent_rate with Cd(Re)
_START_RATE_M_S = 5.0  # start of the fixed point [m/s]
_FORCE_FLOOR = 1e-30  # keeps 0 / 0 out of a zero-lift fixed point


def gas_volume(gas_moles: Any, temperature_k: Any, pressure_pa: Any) -> Any:
    """Volume [m^3] of the lifting gas at ambient p and T: ``n R T / p`` (ideal gas, zero
    superpressure; physics note 9). NumPy or JAX arrays (only arithmetic)."""
    return gas_moles * R_UNIVERSAL * temperature_k / pressure_pa


def volume_diameter(volume_m3: Any) -> Any:
    """Diameter [m] of a sphere of ``volume_m3``: ``(6 V / pi)^(1/3)``.

    On jax arrays ``exp(ln(x) / 3)``: XLA:CPU lowers both ``cbrt`` (~22 ns an element)
    and ``x ** (1/3)`` to scalar libm calls, exp and log are vectorised (~1.5 ns
    together; benchmarks/PROFILE.md); equal to float rounding (a few ulp, tested)."""
    x = 6.0 * volume_m3 / math.pi
    if isinstance(x, jax.Array):
        return jnp.exp(jnp.log(x) * (1.0 / 3.0))
    return x ** (1.0 / 3.0)


def steady_ascent_rate(
    net_force_n: Any,
    density_kg_m3: Any,
    viscosity_pa_s: Any,
    diameter_m: Any,
    cd_re_fn: Callable[[Any], Any],
    iterations: int = ASCENT_RATE_ITERATIONS,
) -> Any:
    """Steady ascent rate [m/s] where drag balances the net upward force ``net_force_n``.

    ``F = 0.5 rho Cd(Re) A v^2``, ``A = pi D^2 / 4``: with the drag coefficient ``c(v) =
    F_drag / v = (pi/8) mu D (Cd Re)(Re(v))``, ``v`` is the fixed point of the geometric
    mean ``v <- sqrt(v F / c(v))`` from 5 m/s: exact after one step for a constant Cd
    (``c ~ v``), a few steps for Cd(Re) (a contraction while ``|d ln Cd / d ln Re| < 2``).
    ``cd_re_fn(reynolds) -> Cd * Re`` (e.g. ``law.cd_re`` of a :class:`habjax.drag.AscentDrag`).
    NumPy or JAX arrays; 0 where the force is <= 0 (give ``max(F, 0)``).
    """
    v = _START_RATE_M_S + 0.0 * net_force_n
    for _ in range(iterations):
        re = density_kg_m3 * v * diameter_m / viscosity_pa_s
        c = (math.pi / 8.0) * viscosity_pa_s * diameter_m * cd_re_fn(re) + _FORCE_FLOOR
        v = (v * net_force_n / c) ** 0.5
    return v


class Balloon(eqx.Module):
    """A filled latex balloon: the ascent half of a physics-mode vehicle. Leaves in SI.

    ``mass_kg`` (envelope), ``burst_diameter_m``, ``gas_moles`` (lifting gas amount),
    ``gas_molar_mass_kg_mol``, and ``drag``: its ascent-drag law (an
    :class:`habjax.drag.AscentDrag`; its type is static, its numbers are leaves).
    """

    mass_kg: Array
    burst_diameter_m: Array
    gas_moles: Array
    gas_molar_mass_kg_mol: Array
    drag: drag.AscentDrag
    # What habjax.fit fits (drag.FitBound): the gas amount as a fill correction, a factor
    # of the amount the logged neck lift implies (each flight its own; the fit's prior
    # narrows this box).
    fit_bounds: ClassVar[dict[str, FitBound]] = {
        "gas_moles": FitBound(0.5, 2.0, True, None, "fill", per_flight=True, relative=True)
    }

    def volume(self, temperature_k: Array, pressure_pa: Array) -> Array:
        """Gas volume [m^3] at ambient T [K] and p [Pa] (:func:`gas_volume`)."""
        return gas_volume(self.gas_moles, temperature_k, pressure_pa)

    def total_mass(self, payload_mass_kg: Array) -> Array:
        """Mass [kg] that the balloon carries up: payload, envelope and gas."""
        return payload_mass_kg + self.mass_kg + self.gas_moles * self.gas_molar_mass_kg_mol

    def ascent_rate(
        self,
        payload_mass_kg: Array,
        air: Any,
        g_m_s2: Array,
        iterations: int = ASCENT_RATE_ITERATIONS,
    ) -> Array:
        """Steady ascent rate [m/s] in ``air`` (an :class:`~habjax.atmosphere.Atmosphere`:
        temperature, pressure, density, viscosity) at gravity ``g_m_s2``: net force
        ``(rho V - m) g`` (buoyancy minus the weight of payload, envelope and gas)."""
        volume = self.volume(air.temperature, air.pressure)
        f_net = jnp.maximum((air.density * volume - self.total_mass(payload_mass_kg)) * g_m_s2, 0.0)
        return steady_ascent_rate(
            f_net, air.density, air.viscosity, volume_diameter(volume), self.drag.cd_re, iterations
        )


@dataclass(frozen=True)
class BalloonSpec:
    """A latex balloon: ``mass_kg``, ``burst_diameter_m`` (None if unknown), ``cd``."""

    key: str
    manufacturer: str
    mass_kg: float
    burst_diameter_m: float | None
    cd: float


BALLOONS: dict[str, BalloonSpec] = {
    k: BalloonSpec(k, m, g / 1000.0, d, cd) for k, (m, g, d, cd) in BALLOON_CATALOGUE.items()
}


def balloon_spec(key: str) -> BalloonSpec:
    """Catalogue balloon by key (e.g. ``"k1500"``, ``"h600"``, ``"p2000"``)."""
    spec = BALLOONS.get(key.lower())
    if spec is None:
        allowed = "one of " + ", ".join(sorted(BALLOONS))
        raise InputError("balloon", key, allowed, f"unknown key {key!r}; {allowed}")
    return spec


def gas_molar_mass(gas: str) -> float:
    """Molar mass [kg/mol] of ``"helium"`` or ``"hydrogen"``."""
    try:
        return GASES[gas.lower()]
    except KeyError:
        raise InputError(
            "gas", gas, "helium, hydrogen", f"unknown {gas!r}; one of helium, hydrogen"
        ) from None


# Kept compiled across processes (habjax.aot), inputs built on the host: a warm
# prediction's set-up lowers no program (habjax.startup.device_array).
_std_atmosphere = aot_jit(standard_atmosphere)


def us76_air(alt_m: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """US76 temperature [K], pressure [Pa], density [kg/m^3] and viscosity [Pa s] as
    NumPy float64 (one kept program: no lowering in a warm process)."""
    a = _std_atmosphere(device_array(alt_m, jnp.result_type(float)))
    return tuple(  # type: ignore[return-value]
        np.asarray(x, np.float64) for x in (a.temperature, a.pressure, a.density, a.viscosity)
    )


def _air(alt_m: float, temperature_k: float | None, pressure_pa: float | None):
    t_std, p_std, _, _ = us76_air(alt_m)
    t = float(t_std) if temperature_k is None else float(temperature_k)
    p = float(p_std) if pressure_pa is None else float(pressure_pa)
    return t, p


def gas_moles_from_volume(
    volume_m3: float,
    alt_m: float = 0.0,
    temperature_k: float | None = None,
    pressure_pa: float | None = None,
) -> float:
    """Gas amount [mol] of a fill of ``volume_m3`` at the launch air (US76 by default)."""
    if not volume_m3 > 0:
        raise InputError("gas_volume", volume_m3, "> 0 m^3", f"must be > 0 m^3, got {volume_m3}")
    t, p = _air(alt_m, temperature_k, pressure_pa)
    return volume_m3 / gas_volume(1.0, t, p)


def gas_moles_from_neck_lift(neck_lift_kg: float, balloon_mass_kg: float, gas: str) -> float:
    """Gas amount [mol] for a neck lift [kg]: ``n (M_air - M_gas) = L_neck + m_balloon``.

    For ideal gases at the same p and T, ``rho_air - rho_gas = (M_air - M_gas) p / (R T)``,
    so the relation holds at any launch altitude and temperature.
    """
    if not neck_lift_kg > 0:
        raise InputError("neck_lift", neck_lift_kg, "> 0 kg", f"must be > 0 kg, got {neck_lift_kg}")
    return (neck_lift_kg + balloon_mass_kg) / (M_AIR_KG_MOL - gas_molar_mass(gas))


def neck_lift_from_gas_moles(gas_moles: float, balloon_mass_kg: float, gas: str) -> float:
    """Neck lift [kg] of ``gas_moles`` of gas (independent of altitude for an ideal gas)."""
    return gas_moles * (M_AIR_KG_MOL - gas_molar_mass(gas)) - balloon_mass_kg


def _volume(gas_moles: float, alt_m: float) -> float:
    t, p = _air(alt_m, None, None)
    return float(gas_volume(gas_moles, t, p))


CdLike = float | drag.AscentDrag


@aot_jit
def _law_cd_re(law: drag.AscentDrag, reynolds: Array) -> Array:
    return law.cd_re(reynolds)


def _host_cd_re(cd: CdLike) -> Callable[[np.ndarray], np.ndarray]:
    """``Cd * Re`` of a constant or a law as a NumPy function (float64 where enabled)."""
    if isinstance(cd, drag.AscentDrag):
        dtype = jnp.result_type(float)
        return lambda re: np.asarray(_law_cd_re(cd, device_array(re, dtype)), np.float64)
    value = float(cd)
    return lambda re: value * re


def ascent_rate(
    gas_moles: float,
    gas: str,
    balloon_mass_kg: float,
    payload_mass_kg: float,
    alt_m: ArrayLike = 0.0,
    cd: CdLike = drag.BALLOON_CD_ASCENT_DEFAULT,
) -> Any:
    """Steady ascent rate [m/s] at ``alt_m`` (a float or an array) in the US76 atmosphere.

    :func:`steady_ascent_rate` with the net force ``free lift x g0`` (free lift [kg], as
    CUSF's calculator) and the balloon's diameter at that altitude. ``cd`` is a constant
    Cd or an ascent-drag law (:class:`habjax.drag.AscentDrag`, e.g. the engine's). Host
    side without scipy; a warm process lowers no program (the US76 air and the law's
    ``Cd * Re`` are kept programs).
    """
    free_lift = neck_lift_from_gas_moles(gas_moles, balloon_mass_kg, gas) - payload_mass_kg
    t, p, rho, mu = us76_air(alt_m)  # one kept program: no lowering, no eager op
    volume = gas_volume(gas_moles, t, p)
    force = max(free_lift, 0.0) * G0_M_S2 + 0.0 * volume
    iterations = 1 if not isinstance(cd, drag.AscentDrag) else ASCENT_RATE_ITERATIONS
    rate = steady_ascent_rate(force, rho, mu, volume_diameter(volume), _host_cd_re(cd), iterations)
    rate = np.asarray(rate)
    return float(rate) if rate.ndim == 0 else rate


#: Altitudes [m] of :func:`burst_altitude`'s table: 10 m steps over its range; inside
#: the bracketing step, :data:`_BURST_REFINE` heights 1 cm apart.
_BURST_TABLE_M = np.linspace(-4999.0, 119000.0, 12_400)
_BURST_REFINE = 1001


@functools.cache
def _burst_table(dtype: str) -> tuple[np.ndarray, np.ndarray]:
    """US76 T [K] and p [Pa] on :data:`_BURST_TABLE_M` (per process and float width)."""
    t, p, _, _ = us76_air(_BURST_TABLE_M)
    return t, p


def burst_altitude(gas_moles: float, burst_diameter_m: float) -> float:
    """Altitude [m] (US76) where the balloon's diameter reaches ``burst_diameter_m``.

    ``inf`` if it never does below 119 km; ValueError if the filled balloon is already
    larger than the burst diameter. The gas volume ``n R T / p`` increases with
    altitude everywhere in US76 (``d ln(T/p)/dz = (dT/dz + g M / R) / T > 0``), so the
    root is bracketed on a 10 m table and interpolated on 1 cm steps inside it (the
    linear interpolation's error: ~1e-13 of the volume, nanometres). NumPy and one kept
    program: no scipy, no lowering in a warm process.
    """
    v_burst = math.pi / 6.0 * burst_diameter_m**3
    t, p = _burst_table(jnp.dtype(jnp.result_type(float)).name)
    vol = gas_volume(gas_moles, t, p)
    if vol[0] >= v_burst:
        raise InputError(
            "burst_diameter",
            burst_diameter_m,
            "larger than the filled balloon",
            f"{burst_diameter_m} m is smaller than the filled balloon",
        )
    if vol[-1] < v_burst:
        return math.inf
    i = int(np.searchsorted(vol, v_burst))  # the first height at or above the volume
    zs = np.linspace(_BURST_TABLE_M[i - 1], _BURST_TABLE_M[i], _BURST_REFINE)
    t_f, p_f, _, _ = us76_air(zs)
    vol_f = gas_volume(gas_moles, t_f, p_f)
    j = min(max(int(np.searchsorted(vol_f, v_burst)), 1), _BURST_REFINE - 1)
    w = (v_burst - vol_f[j - 1]) / (vol_f[j] - vol_f[j - 1])
    return float(zs[j - 1] + w * (zs[j] - zs[j - 1]))


@dataclass(frozen=True)
class BurstCalc:
    """Result of :func:`burst_calculator` (SI units)."""

    neck_lift_kg: float
    free_lift_kg: float
    gas_moles: float
    launch_volume_m3: float
    launch_diameter_m: float
    ascent_rate_m_s: float  # at the launch altitude
    mean_ascent_rate_m_s: float  # burst altitude gain / time to burst
    burst_altitude_m: float
    time_to_burst_s: float


def burst_calculator(
    balloon: str | BalloonSpec,
    payload_mass_kg: float,
    *,
    gas: str = "helium",
    ascent_rate_m_s: float | None = None,
    burst_altitude_m: float | None = None,
    neck_lift_kg: float | None = None,
    launch_alt_m: float = 0.0,
    cd: CdLike | None = None,
    burst_diameter_m: float | None = None,
) -> BurstCalc:
    """Free-lift burst calculator in the manner of CUSF's, on the US76 atmosphere.

    Give exactly one of ``ascent_rate_m_s`` (target steady ascent rate at launch),
    ``burst_altitude_m`` (target burst altitude) or ``neck_lift_kg``. Returns the fill
    (neck lift, gas amount, volume), the launch ascent rate, the burst altitude and the
    time to burst (integral of dz / v(z) with the steady ascent rate at each altitude).
    ``cd`` defaults to the catalogue value of the balloon (a constant, as CUSF's
    calculator); pass an ascent-drag law (e.g. ``Balloon.drag``) to use the engine's Cd(Re).
    """
    from scipy import integrate, optimize  # on demand: keeps `import habjax` lean

    spec = balloon_spec(balloon) if isinstance(balloon, str) else balloon
    cd_v = spec.cd if cd is None else cd
    d_burst = burst_diameter_m if burst_diameter_m is not None else spec.burst_diameter_m
    if d_burst is None:
        raise InputError(
            "burst_diameter",
            None,
            "a diameter [m]",
            f"unknown for balloon {spec.key!r}; pass burst_diameter_m",
        )
    if not payload_mass_kg > 0:
        raise InputError(
            "payload_mass", payload_mass_kg, "> 0 kg", f"must be > 0 kg, got {payload_mass_kg}"
        )
    given = [x is not None for x in (ascent_rate_m_s, burst_altitude_m, neck_lift_kg)]
    if sum(given) != 1:
        raise ValueError(
            "burst calculator: give exactly one of ascent_rate_m_s, burst_altitude_m, neck_lift_kg"
        )
    m_b = spec.mass_kg
    moles_min = gas_moles_from_neck_lift(payload_mass_kg + 1e-6, m_b, gas)
    if ascent_rate_m_s is not None:
        if not ascent_rate_m_s > 0:
            raise InputError(
                "ascent_rate",
                ascent_rate_m_s,
                "> 0 m/s",
                f"must be > 0 m/s, got {ascent_rate_m_s}",
            )
        f = lambda n: (
            ascent_rate(n, gas, m_b, payload_mass_kg, launch_alt_m, cd_v) - ascent_rate_m_s
        )
        hi = moles_min * 2.0
        while f(hi) < 0:
            hi *= 2.0
        moles = float(optimize.brentq(f, moles_min, hi, xtol=1e-9 * hi))
    elif burst_altitude_m is not None:
        g = lambda n: burst_altitude(n, d_burst) - burst_altitude_m
        lo = 1e-3
        hi = math.pi / 6.0 * d_burst**3 * 101325.0 / (R_UNIVERSAL * 200.0)
        if g(hi) > 0 or g(lo) < 0:
            raise InputError(
                "burst_altitude",
                burst_altitude_m,
                "a reachable altitude",
                f"{burst_altitude_m} m is not reachable",
            )
        moles = float(optimize.brentq(g, lo, hi, xtol=1e-9 * hi))
        if moles < moles_min:
            raise InputError(
                "burst_altitude",
                burst_altitude_m,
                "an altitude the payload can be lifted to",
                f"{burst_altitude_m} m needs too little gas to lift the"
                f" payload of {payload_mass_kg} kg",
            )
    else:
        assert neck_lift_kg is not None
        moles = gas_moles_from_neck_lift(neck_lift_kg, m_b, gas)
    neck = neck_lift_from_gas_moles(moles, m_b, gas)
    free = neck - payload_mass_kg
    if free <= 0:
        raise InputError(
            "neck_lift",
            neck,
            f"more than the payload mass {payload_mass_kg} kg",
            f"{neck:.3f} kg does not lift the payload of {payload_mass_kg} kg",
        )
    z_burst = burst_altitude(moles, d_burst)
    rate0 = ascent_rate(moles, gas, m_b, payload_mass_kg, launch_alt_m, cd_v)
    if math.isfinite(z_burst) and z_burst > launch_alt_m:
        zs = np.linspace(launch_alt_m, z_burst, 4001)
        inv_rate = 1.0 / ascent_rate(moles, gas, m_b, payload_mass_kg, zs, cd_v)
        t_burst = float(integrate.simpson(inv_rate, x=zs))
    else:
        t_burst = math.inf
    v0 = _volume(moles, launch_alt_m)
    return BurstCalc(
        neck_lift_kg=neck,
        free_lift_kg=free,
        gas_moles=moles,
        launch_volume_m3=v0,
        launch_diameter_m=float(volume_diameter(v0)),
        ascent_rate_m_s=rate0,
        mean_ascent_rate_m_s=(z_burst - launch_alt_m) / t_burst if math.isfinite(t_burst) else 0.0,
        burst_altitude_m=z_burst,
        time_to_burst_s=t_burst,
    )
