"""Predictions for a flight in the air, from its live telemetry.

:func:`estimate_state` takes the last fixes of a track (any :mod:`habjax.io.telemetry`
reader: SondeHub JSON, auto_rx CSV, generic CSV, EOSS) and estimates the present state:
position and altitude now, phase (ascent or descent), the ascent rate or the sea-level
descent rate ``v sqrt(rho(h) / rho0)`` (US76, rho0 = 1.225 kg/m^3, as SondeHub converts
it), the burst point if the flight has burst, and the 1-sigma uncertainty of each, from
the scatter of the recent fixes about a straight line in time (standard error of the
line's value and slope at the last fix).

:func:`predict_from_telemetry` flies the rest of the flight from that state as an
ensemble, with the constant-rate engine of the server
(:class:`habjax.server_engine.BatchEngine`: any start altitude, one compiled program per
batch size) on the given winds, landing on ``ground_alt_m``. Its spread holds what makes
the real landings differ from the prediction, each measured on the seven shared EOSS
flights (cut at 10 km in ascent, 120 s after burst and 3 km above the ground, each in its
own ascent-derived winds; README, "Flights in the air"):

* the fix scatter (position, altitude, rate: the line's standard errors above);
* the rate of the rest of the flight (:data:`ASCENT_RATE_REL_SIGMA`,
  :data:`DESCENT_RATE_REL_SIGMA`: lognormal factors on the member's rates; the
  rate now is not the rate to come: the EOSS ascents slowed by 21-28 % between 10 km
  and burst, and the sea-level descent rate 2 min after burst was 2-20 % above the one
  of the rest of the descent); in ascent also the burst altitude (``burst_sigma_m``);
* the wind error over the rest of the flight (:data:`WIND_SIGMA_M_S`,
  :data:`WIND_TAU_S`): an Ornstein-Uhlenbeck error per wind component whose time
  integral over the member's remaining flight time ``T`` displaces its landing (variance
  ``2 s^2 tau^2 (T / tau - 1 + exp(-T / tau))``; the offset is added to the landing,
  exact for horizontally uniform winds).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from habjax.atmosphere import standard_atmosphere
from habjax.geodesy import local_distance_m, to_latlon, to_local_m
from habjax.io.telemetry import Telemetry, read_telemetry
from habjax.winds.base import WindField

__all__ = [
    "LiveState",
    "LivePrediction",
    "estimate_state",
    "predict_from_telemetry",
    "telemetry_until",
    "wind_displacement_sigma_m",
]

RHO0_KG_M3 = 1.225
#: Below this |vertical rate| [m/s] the payload is neither climbing nor falling.
STILL_RATE_M_S = 0.5
#: A descent needs the track to have been this much higher [m] (the burst).
BURST_DROP_M = 100.0
#: 1-sigma of the log of (mean rate of the rest of the flight / rate used) [-]: the RMS
#: of that log ratio on the seven EOSS flights (ascent cut at 10 km: 0.28; descent cuts
#: after burst and at 3 km, from the descent times: 0.16).
ASCENT_RATE_REL_SIGMA = 0.28
DESCENT_RATE_REL_SIGMA = 0.16
#: Wind error per component [m/s] and its correlation time [s]: the RMS difference of
#: the descent's and the ascent's winds per 250 m bin on the EOSS flights (2.4-3.6 m/s
#: as a vector: 2.0 per component), with the time scale that makes its mean over a
#: 45 min descent the measured 0.45 m/s per component (RMS of the descent-mean bias).
WIND_SIGMA_M_S = 2.0
WIND_TAU_S = 70.0


@dataclass(frozen=True)
class LiveState:
    """The present state of a flight (SI units; sigmas are 1-sigma standard errors).

    ``phase``: ``"ascent"`` or ``"descent"``. ``rate_m_s`` is the vertical rate now
    (positive up); ``ascent_rate_m_s`` (ascent) or ``descent_rate_sl_m_s`` (descent,
    the sea-level equivalent) is what a constant-rate prediction uses. ``burst`` is
    ``{time_posix_s, lat_deg, lon_deg, alt_m}`` of the highest fix once burst, else None.
    """

    time_posix_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    phase: str
    rate_m_s: float
    ascent_rate_m_s: float | None
    descent_rate_sl_m_s: float | None
    burst: dict[str, float] | None
    sigma_horizontal_m: float
    sigma_alt_m: float
    sigma_rate_m_s: float
    n_fixes: int
    window_s: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _line(t: np.ndarray, y: np.ndarray) -> tuple[float, float, float, float]:
    """Least-squares line ``y = a + b t`` (t relative to the last fix): the value ``a``
    and slope ``b`` at t = 0 and their standard errors."""
    n = t.size
    tm = t.mean()
    sxx = float(np.sum((t - tm) ** 2))
    b = float(np.sum((t - tm) * (y - y.mean())) / sxx)
    a = float(y.mean() - b * tm)
    resid = y - (a + b * t)
    s = math.sqrt(float(np.sum(resid**2)) / max(n - 2, 1))
    se_a = s * math.sqrt(1.0 / n + tm * tm / sxx)
    se_b = s / math.sqrt(sxx)
    return a, b, se_a, se_b


def estimate_state(
    tel: Telemetry, *, upto_posix_s: float | None = None, window_s: float = 60.0
) -> LiveState:
    """The state at the last fix at or before ``upto_posix_s`` (default: the last fix),
    from the fixes of the ``window_s`` [s] before it. Raises ValueError when there are
    fewer than 5 fixes in the window, or the payload is not climbing or falling."""
    if not (math.isfinite(window_s) and 5.0 <= window_s <= 3600.0):
        raise ValueError(f"window: {window_s} s is outside the allowed range 5 to 3600 s")
    t_all = tel.time_posix_s
    upto = float(t_all[-1]) if upto_posix_s is None else float(upto_posix_s)
    n_upto = int(np.searchsorted(t_all, upto, side="right"))
    if n_upto == 0:
        raise ValueError(f"telemetry: {tel.source}: no fix at or before {upto}")
    t_last = float(t_all[n_upto - 1])
    sel = slice(int(np.searchsorted(t_all, t_last - window_s, side="left")), n_upto)
    t = t_all[sel] - t_last
    if t.size < 5:
        raise ValueError(
            f"telemetry: {tel.source}: {t.size} fixes in the last {window_s:g} s; need 5"
        )
    lat0, lon0 = float(tel.lat_deg[n_upto - 1]), float(tel.lon_deg[n_upto - 1])
    east, north = to_local_m(tel.lat_deg[sel], tel.lon_deg[sel], lat0, lon0)
    e0, _, se_e, _ = _line(t, np.asarray(east))
    n0, _, se_n, _ = _line(t, np.asarray(north))
    alt, rate, se_alt, se_rate = _line(t, tel.alt_m[sel])
    lat, lon = to_latlon(e0, n0, lat0, lon0)
    top = int(np.argmax(tel.alt_m[:n_upto]))
    burst = None
    if rate > STILL_RATE_M_S:
        phase = "ascent"
    elif rate < -STILL_RATE_M_S and float(tel.alt_m[top]) > alt + BURST_DROP_M:
        phase = "descent"
        burst = {
            "time_posix_s": float(t_all[top]),
            "lat_deg": float(tel.lat_deg[top]),
            "lon_deg": float(tel.lon_deg[top]),
            "alt_m": float(tel.alt_m[top]),
        }
    else:
        raise ValueError(
            f"telemetry: {tel.source}: not climbing or falling at {alt:.0f} m (vertical rate"
            f" {rate:+.2f} m/s over the last {window_s:g} s): on the ground or floating"
        )
    scale = math.sqrt(float(standard_atmosphere(max(alt, 0.0)).density) / RHO0_KG_M3)
    return LiveState(
        time_posix_s=t_last,
        lat_deg=float(lat),
        lon_deg=float(lon),
        alt_m=alt,
        phase=phase,
        rate_m_s=rate,
        ascent_rate_m_s=rate if phase == "ascent" else None,
        descent_rate_sl_m_s=-rate * scale if phase == "descent" else None,
        burst=burst,
        sigma_horizontal_m=math.hypot(se_e, se_n),
        sigma_alt_m=se_alt,
        sigma_rate_m_s=se_rate * (1.0 if phase == "ascent" else scale),
        n_fixes=int(t.size),
        window_s=window_s,
    )


@dataclass
class LivePrediction:
    """The state, the nominal landing and the ensemble's landings (members that landed)."""

    state: LiveState
    landing: dict[str, float]  # nominal flight: time_posix_s, lat_deg, lon_deg, alt_m
    member_lat_deg: np.ndarray
    member_lon_deg: np.ndarray
    member_time_posix_s: np.ndarray
    landed_fraction: float
    mean_lat_deg: float
    mean_lon_deg: float
    cep50_m: float
    cep90_m: float
    ground_alt_m: float
    burst_alt_m: float | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "state": self.state.to_dict(),
            "ground_altitude_m": self.ground_alt_m,
            "burst_altitude_m": self.burst_alt_m,
            "landing": self.landing,
            "ensemble": {
                "members": int(self.member_lat_deg.size),
                "landed_fraction": self.landed_fraction,
                "mean_latitude": self.mean_lat_deg,
                "mean_longitude": self.mean_lon_deg,
                "cep50_m": self.cep50_m,
                "cep90_m": self.cep90_m,
            },
        }


def predict_from_telemetry(
    log: str | Path | Telemetry,
    winds: WindField | None = None,
    *,
    upto_posix_s: float | None = None,
    window_s: float = 60.0,
    burst_altitude_m: float = 30000.0,
    burst_sigma_m: float = 1000.0,
    descent_rate_m_s: float = 5.0,
    ground_alt_m: float = 0.0,
    members: int = 256,
    seed: int = 0,
    dt_s: float = 60.0,
    config: dict[str, Any] | None = None,
    engine: Any = None,
    ascent_rate_rel_sigma: float = ASCENT_RATE_REL_SIGMA,
    descent_rate_rel_sigma: float = DESCENT_RATE_REL_SIGMA,
    wind_sigma_m_s: float = WIND_SIGMA_M_S,
    wind_tau_s: float = WIND_TAU_S,
) -> LivePrediction:
    """Predict the landing of a flight in the air from its telemetry (see the module
    docstring). In ascent the flight bursts at ``burst_altitude_m`` (+- ``burst_sigma_m``)
    and descends at the sea-level rate ``descent_rate_m_s``; in descent it falls at the
    measured sea-level rate. ``engine``: a :class:`~habjax.server_engine.BatchEngine`
    to reuse (its winds are used). The spreads (module docstring) default to the values
    measured on the EOSS flights; 0 switches one off."""
    from habjax.prediction import default_wind
    from habjax.server_engine import BatchEngine, FlightRow

    tel = log if isinstance(log, Telemetry) else read_telemetry(log)
    st = estimate_state(tel, upto_posix_s=upto_posix_s, window_s=window_s)
    if not (1 <= members <= 100_000):
        raise ValueError(f"members: {members} is outside the allowed range 1 to 100000")
    if st.phase == "ascent" and not (st.alt_m < burst_altitude_m <= 60000.0):
        raise ValueError(
            f"burst altitude: {burst_altitude_m} m must be above the present altitude"
            f" {st.alt_m:.0f} m and at most 60000 m"
        )
    wind = engine.winds if engine is not None else (default_wind() if winds is None else winds)
    tr = wind.time_range_posix_s
    if tr is not None and not (tr[0] <= st.time_posix_s <= tr[1]):
        from habjax.prediction import iso

        raise ValueError(
            f"telemetry: the last fix ({iso(st.time_posix_s)}) is outside the wind data's time"
            f" range {iso(tr[0])} to {iso(tr[1])}"
        )
    if not wind.contains(st.lat_deg, st.lon_deg):
        raise ValueError(
            f"telemetry: the payload ({st.lat_deg:.4f}, {st.lon_deg:.4f}) is outside the wind"
            f" data's domain ({wind.describe()})"
        )
    if engine is None:
        engine = BatchEngine(wind, config, dt_s=dt_s, batch_sizes=(min(members + 1, 256),))
    rng = np.random.default_rng(seed)
    k = members
    e = rng.normal(0.0, st.sigma_horizontal_m / math.sqrt(2.0), k)
    n = rng.normal(0.0, st.sigma_horizontal_m / math.sqrt(2.0), k)
    lat, lon = to_latlon(e, n, st.lat_deg, st.lon_deg)
    alt = np.maximum(st.alt_m + rng.normal(0.0, st.sigma_alt_m, k), ground_alt_m + 1.0)
    rate_sigma = rng.normal(0.0, st.sigma_rate_m_s, k)
    up_factor = np.exp(rng.normal(0.0, ascent_rate_rel_sigma, k))
    down_factor = np.exp(rng.normal(0.0, descent_rate_rel_sigma, k))
    rows = []
    for i in range(k + 1):  # row 0: the nominal flight
        z = 0.0 if i == 0 else 1.0
        a = st.alt_m if i == 0 else float(alt[i - 1])
        la = st.lat_deg if i == 0 else float(lat[i - 1])
        lo = st.lon_deg if i == 0 else float(lon[i - 1])
        dr = z * (float(rate_sigma[i - 1]) if i else 0.0)
        if st.phase == "ascent":
            assert st.ascent_rate_m_s is not None
            burst = burst_altitude_m + z * float(rng.normal(0.0, burst_sigma_m))
            rows.append(
                FlightRow(
                    "standard",
                    la,
                    lo,
                    a,
                    st.time_posix_s,
                    max((st.ascent_rate_m_s + dr) * (float(up_factor[i - 1]) if i else 1.0), 0.2),
                    max(burst, a + 1.0),
                    descent_rate_m_s * (float(down_factor[i - 1]) if i else 1.0),
                    ground_alt_m=ground_alt_m,
                )
            )
        else:
            assert st.descent_rate_sl_m_s is not None
            rows.append(
                FlightRow(
                    "standard",
                    la,
                    lo,
                    a,
                    st.time_posix_s,
                    5.0,
                    a + 0.05,  # Tawhiri's descent-only convention: burst at once
                    max(
                        (st.descent_rate_sl_m_s + dr) * (float(down_factor[i - 1]) if i else 1.0),
                        0.2,
                    ),
                    ground_alt_m=ground_alt_m,
                )
            )
    outs = engine.run(rows)
    nom = outs[0]
    land = {
        "time_posix_s": st.time_posix_s + float(nom.t_s[-1]),
        "lat_deg": float(nom.lat_deg[-1]),
        "lon_deg": float(nom.lon_deg[-1]),
        "alt_m": float(nom.alt_m[-1]),
        "landed": bool(nom.ended),
    }
    ok = np.array([o.ended and not o.left_domain for o in outs[1:]])
    mlat = np.array([o.lat_deg[-1] for o in outs[1:]])[ok]
    mlon = np.array([o.lon_deg[-1] for o in outs[1:]])[ok]
    flown = np.array([o.t_s[-1] for o in outs[1:]])[ok]
    mt = st.time_posix_s + flown
    if mlat.size and wind_sigma_m_s > 0.0:  # the wind error's displacement of each landing
        sd = wind_displacement_sigma_m(flown, wind_sigma_m_s, wind_tau_s)
        de, dn = rng.normal(0.0, 1.0, (2, flown.size)) * sd
        me0, mn0 = to_local_m(mlat, mlon, land["lat_deg"], land["lon_deg"])
        mlat, mlon = to_latlon(
            np.asarray(me0) + de, np.asarray(mn0) + dn, land["lat_deg"], land["lon_deg"]
        )
        mlat, mlon = np.asarray(mlat), np.asarray(mlon)
    if mlat.size:
        me, mn = to_local_m(mlat, mlon, land["lat_deg"], land["lon_deg"])
        ce, cn = float(np.mean(me)), float(np.mean(mn))
        mean_lat, mean_lon = to_latlon(ce, cn, land["lat_deg"], land["lon_deg"])
        r = local_distance_m(mlat, mlon, float(mean_lat), float(mean_lon))
        cep50, cep90 = (float(np.quantile(r, q)) for q in (0.5, 0.9))
    else:
        mean_lat = mean_lon = cep50 = cep90 = float("nan")
    return LivePrediction(
        state=st,
        landing=land,
        member_lat_deg=mlat,
        member_lon_deg=mlon,
        member_time_posix_s=mt,
        landed_fraction=float(ok.mean()) if ok.size else 0.0,
        mean_lat_deg=float(mean_lat),
        mean_lon_deg=float(mean_lon),
        cep50_m=cep50,
        cep90_m=cep90,
        ground_alt_m=ground_alt_m,
        burst_alt_m=burst_altitude_m if st.phase == "ascent" else None,
    )


def wind_displacement_sigma_m(flight_s: Any, sigma_m_s: float, tau_s: float) -> np.ndarray:
    """1-sigma [m] per component of the time integral, over ``flight_s`` [s], of an
    Ornstein-Uhlenbeck wind error of ``sigma_m_s`` [m/s] and correlation time ``tau_s``
    [s] (stationary start): ``sqrt(2 s^2 tau^2 (T / tau - 1 + exp(-T / tau)))``."""
    x = np.maximum(np.asarray(flight_s, np.float64), 0.0) / tau_s
    return np.sqrt(2.0 * sigma_m_s**2 * tau_s**2 * (x - 1.0 + np.exp(-x)))


def telemetry_until(tel: Telemetry, upto_posix_s: float) -> Telemetry:
    """The track up to a time [s since the epoch] (what a live log held then)."""
    n = int(np.searchsorted(tel.time_posix_s, upto_posix_s, side="right"))
    if n < 2:
        raise ValueError(f"at: no telemetry before {upto_posix_s}")
    keep = slice(0, n)
    cut = lambda a: None if a is None else a[keep]
    return Telemetry(
        tel.time_posix_s[keep],
        tel.lat_deg[keep],
        tel.lon_deg[keep],
        tel.alt_m[keep],
        cut(tel.pressure_pa),
        cut(tel.temperature_k),
        tel.source,
        dict(tel.meta),
        {k: v[keep] for k, v in tel.extra.items()},
    )
