"""Fit settings and the multiple-shooting segments cut from the flights."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import jax.numpy as jnp
import numpy as np
from jax import Array

from habjax.catalogue import CD_MODELS, CDA_MODELS  # the fit's laws (also the CLI's)
from habjax.fit.data import FlightData
from habjax.state import ASCENT, DESCENT

# --------------------------------------------------------------------------------------
# Settings and multiple-shooting segments
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FitSettings:
    """How a fit is set up (units in the names; see the module docstring).

    Attributes:
        cd_model: ascent Cd, ``"crisis"`` (Cd(Re), 4 parameters) or ``"constant"``.
        cda_model: parachute CdA, ``"altitude"`` (CdA_0 exp(k z / 10 km)) or
            ``"constant"``.
        dt_s: engine step inside the segments [s].
        segment_s: length of a shooting segment [s].
        sample_s: spacing of the compared fixes within a segment [s].
        skip_launch_s, skip_burst_s: left out after launch / after burst [s] (the
            release and the parachute's opening are not modelled).
        end_before_burst_s, end_before_landing_s: left out before burst / landing [s].
        sigma_alt_m: altitude residual scale [m].
        sigma_vz_m_s, sigma_vz_frac: vertical-speed residual scale,
            ``hypot(sigma_vz_m_s, sigma_vz_frac |vz|)`` [m/s] (fast falls are noisier).
        huber_delta: Huber threshold on the scaled residuals [-].
        fill_prior_frac: standard deviation of the Gaussian prior on log fill [-].
        phases: which phases enter the fit (``"ascent"``, ``"descent"``).
        max_iter: L-BFGS-B iteration limit.
    """

    cd_model: str = "crisis"
    cda_model: str = "altitude"
    dt_s: float = 4.0
    segment_s: float = 600.0
    sample_s: float = 10.0
    skip_launch_s: float = 30.0
    skip_burst_s: float = 30.0
    end_before_burst_s: float = 5.0
    end_before_landing_s: float = 30.0
    sigma_alt_m: float = 30.0
    sigma_vz_m_s: float = 0.5
    sigma_vz_frac: float = 0.05
    huber_delta: float = 1.345
    fill_prior_frac: float = 0.05
    phases: tuple[str, ...] = ("ascent", "descent")
    max_iter: int = 300

    def __post_init__(self) -> None:
        if self.cd_model not in CD_MODELS:
            raise ValueError(
                f"cd_model: unknown {self.cd_model!r}; allowed: {', '.join(CD_MODELS)}"
            )
        if self.cda_model not in CDA_MODELS:
            raise ValueError(
                f"cda_model: unknown {self.cda_model!r}; allowed: {', '.join(CDA_MODELS)}"
            )
        positive = (
            "dt_s",
            "segment_s",
            "sample_s",
            "sigma_alt_m",
            "sigma_vz_m_s",
            "huber_delta",
            "fill_prior_frac",
        )
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {v}")
        for name in (
            "skip_launch_s",
            "skip_burst_s",
            "end_before_burst_s",
            "end_before_landing_s",
            "sigma_vz_frac",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: must be finite and >= 0, got {v}")
        if self.sample_s < self.dt_s or self.segment_s < 2 * self.sample_s:
            raise ValueError("sample_s: must be >= dt_s and <= segment_s / 2")
        if not self.phases or any(p not in ("ascent", "descent") for p in self.phases):
            raise ValueError(
                f"phases: must be a non-empty subset of ('ascent', 'descent'), got {self.phases}"
            )
        if self.max_iter < 1:
            raise ValueError(f"max_iter: must be >= 1, got {self.max_iter}")

    @property
    def n_steps(self) -> int:
        return int(math.ceil(self.segment_s / self.dt_s))


@dataclass(frozen=True, eq=False)
class Segments:
    """Shooting segments of one or several flights, padded to one shape (NumPy).

    S segments, J compared fixes each. ``flight`` (S,) index into the flight list;
    ``phase`` (S,) ASCENT or DESCENT; ``t0_s``/``z0_m``/``vz0_m_s`` (S,) the start
    (seconds since launch, observed altitude, smoothed vertical speed: the start speed
    only with ``start_observed``); ``k``/``w`` (S, J) step index and weight of the
    linear interpolation of the simulated path at each fix; ``t_obs_s``, ``z_obs_m``,
    ``vz_obs_m_s``, ``sigma_z_m``, ``sigma_vz_m_s`` (S, J); ``mask`` (S, J) True for real
    fixes (padding segments are all False).
    """

    flight: np.ndarray
    phase: np.ndarray
    t0_s: np.ndarray
    z0_m: np.ndarray
    vz0_m_s: np.ndarray
    k: np.ndarray
    w: np.ndarray
    t_obs_s: np.ndarray
    z_obs_m: np.ndarray
    vz_obs_m_s: np.ndarray
    sigma_z_m: np.ndarray
    sigma_vz_m_s: np.ndarray
    mask: np.ndarray

    @property
    def n(self) -> int:
        return int(self.flight.size)

    def device(self) -> dict[str, Array]:
        return {f.name: jnp.asarray(getattr(self, f.name)) for f in dataclasses.fields(self)}


def _phase_window(fl: FlightData, phase: str, s: FitSettings) -> tuple[float, float]:
    ph = fl.phases
    t_burst = ph.burst_time_posix_s - ph.launch_time_posix_s
    if phase == "ascent":
        return s.skip_launch_s, t_burst - s.end_before_burst_s
    t_land = ph.landing_time_posix_s - ph.launch_time_posix_s
    return t_burst + s.skip_burst_s, t_land - s.end_before_landing_s


def build_segments(flights: Sequence[FlightData], settings: FitSettings) -> Segments:
    """Cut the phases of every flight into shooting segments (module docstring).

    A segment starts at the first fix with a valid smoothed vertical speed at or after
    its nominal start; its compared fixes are the fixes nearest to every ``sample_s``
    after the start (within 2 s), up to ``segment_s`` or the end of the phase.
    """
    s = settings
    rows: list[dict[str, Any]] = []
    jmax = int(math.floor(s.segment_s / s.sample_s))
    for fi, fl in enumerate(flights):
        t = fl.t_s
        z = fl.tel.alt_m
        vz = fl.vz_m_s
        for phase in s.phases:
            a, b = _phase_window(fl, phase, s)
            start = a
            while start < b - 2 * s.sample_s:
                i0 = int(np.searchsorted(t, start))
                while i0 < t.size and not np.isfinite(vz[i0]):
                    i0 += 1
                if i0 >= t.size or t[i0] >= b - 2 * s.sample_s:
                    break
                t0 = float(t[i0])
                end = min(t0 + s.segment_s, b)
                targets = t0 + s.sample_s * np.arange(1, jmax + 1)
                targets = targets[targets <= end]
                j = np.clip(np.searchsorted(t, targets), 1, t.size - 1)
                j = np.where(np.abs(t[j - 1] - targets) < np.abs(t[j] - targets), j - 1, j)
                ok = (np.abs(t[j] - targets) <= 2.0) & np.isfinite(vz[j]) & (t[j] > t0)
                j = j[ok]
                if j.size >= 2:
                    rows.append(
                        dict(
                            flight=fi,
                            phase=ASCENT if phase == "ascent" else DESCENT,
                            t0=t0,
                            z0=float(z[i0]),
                            vz0=float(vz[i0]),
                            tau=t[j] - t0,
                            z=z[j],
                            vz=vz[j],
                        )
                    )
                start = t0 + s.segment_s
    if not rows:
        raise ValueError("flights: no segment could be built (tracks too short or no valid fixes)")
    n, J = len(rows), jmax
    out = {
        k: np.zeros((n, J))
        for k in ("w", "t_obs_s", "z_obs_m", "vz_obs_m_s", "sigma_z_m", "sigma_vz_m_s")
    }
    kk = np.zeros((n, J), np.int64)
    mask = np.zeros((n, J), bool)
    for r_i, r in enumerate(rows):
        m = r["tau"].size
        pos = r["tau"] / s.dt_s
        kk[r_i, :m] = np.minimum(np.floor(pos).astype(np.int64), s.n_steps - 1)
        out["w"][r_i, :m] = pos - kk[r_i, :m]
        out["t_obs_s"][r_i, :m] = r["t0"] + r["tau"]
        out["z_obs_m"][r_i, :m] = r["z"]
        out["vz_obs_m_s"][r_i, :m] = r["vz"]
        out["sigma_z_m"][r_i, :] = s.sigma_alt_m
        out["sigma_vz_m_s"][r_i, :m] = np.hypot(s.sigma_vz_m_s, s.sigma_vz_frac * r["vz"])
        out["sigma_vz_m_s"][r_i, m:] = s.sigma_vz_m_s
        mask[r_i, :m] = True
    return Segments(
        flight=np.array([r["flight"] for r in rows], np.int32),
        phase=np.array([r["phase"] for r in rows], np.int32),
        t0_s=np.array([r["t0"] for r in rows]),
        z0_m=np.array([r["z0"] for r in rows]),
        vz0_m_s=np.array([r["vz0"] for r in rows]),
        k=kk,
        mask=mask,
        **out,
    )
