"""Predictions from a live log (habjax.live, ``habjax predict --from-telemetry``) on the
seven shared EOSS flights, cut at three points of each flight and compared with where the
flight really landed (each in its own ascent-derived winds, as validate_flights.py)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import SHARED_DATA, require_path

from habjax.geodesy import local_distance_m
from habjax.io.telemetry import Telemetry
from habjax.live import estimate_state, predict_from_telemetry

EOSS = SHARED_DATA / "flights" / "eoss"
CUTS = ("ascent_10km", "after_burst", "low_descent")


def _cut_times(fl) -> dict[str, float]:
    ph, t, a = fl.phases, fl.tel.time_posix_s, fl.tel.alt_m
    up = ph.launch_index + int(np.argmax(a[ph.launch_index :] > 10000.0))
    low = ph.burst_index + int(np.argmax(a[ph.burst_index :] < ph.landing_alt_m + 3000.0))
    return {
        "ascent_10km": float(t[up]),
        "after_burst": ph.burst_time_posix_s + 120.0,
        "low_descent": float(t[low]),
    }


@pytest.fixture(scope="module")
def results():
    """Per flight and cut: the prediction, the real landing and the distance left."""
    from habjax import balloon, fit
    from habjax.server_engine import BatchEngine
    from habjax.winds.flight import flight_derived_wind

    out = {}
    for fl in fit.load_eoss_flights(require_path(EOSS)):
        ph, tel = fl.phases, fl.tel
        wind = flight_derived_wind(tel, "ascent", phases=ph)
        engine = BatchEngine(wind, dt_s=10.0, batch_sizes=(129,))
        # In ascent the burst altitude is the one planned from the fill (not the observed).
        plan = balloon.burst_calculator(
            fl.balloon or "k1500",
            fl.payload_mass_kg,
            gas=fl.gas,
            neck_lift_kg=fl.neck_lift_kg,
            launch_alt_m=ph.launch_alt_m,
        ).burst_altitude_m
        land = (float(tel.lat_deg[ph.landing_index]), float(tel.lon_deg[ph.landing_index]))
        for cut, t in _cut_times(fl).items():
            p = predict_from_telemetry(
                tel,
                upto_posix_s=t,
                burst_altitude_m=plan,
                ground_alt_m=ph.launch_alt_m,  # the launch site's elevation
                members=128,
                engine=engine,
            )
            err = float(local_distance_m(p.landing["lat_deg"], p.landing["lon_deg"], *land))
            left = float(local_distance_m(p.state.lat_deg, p.state.lon_deg, *land))
            out[fl.name, cut] = {
                "pred": p,
                "error_m": err,
                "left_m": left,
                "phases": ph,
                "land": land,
            }
    return out


def test_state_is_estimated_from_the_last_fixes(results):
    for (name, cut), r in results.items():
        st, ph = r["pred"].state, r["phases"]
        if cut == "ascent_10km":
            assert st.phase == "ascent" and st.burst is None
            assert 9500.0 < st.alt_m < 10500.0 and 3.0 < st.ascent_rate_m_s < 12.0
        else:
            assert st.phase == "descent", (name, cut)
            assert st.burst["alt_m"] == pytest.approx(ph.burst_alt_m, abs=100.0)
            assert 2.0 < st.descent_rate_sl_m_s < 9.0, (name, cut, st)
        assert 0.0 < st.sigma_alt_m < 50.0 and 0.0 < st.sigma_rate_m_s < 1.0
        assert st.n_fixes >= 30


def test_landings_beat_staying_put_and_report_the_error(results):
    """Every prediction lands nearer the real landing than the payload is now, and on
    average within 35 % of the distance left (measured errors: README, live flights)."""
    for cut in CUTS:
        rows = [r for (_, c), r in results.items() if c == cut]
        assert len(rows) == 7
        for r in rows:
            assert r["error_m"] < r["left_m"], r
            assert r["pred"].landing["landed"]
            assert r["pred"].landing["alt_m"] == pytest.approx(r["pred"].ground_alt_m, abs=1.0)
        ratio = np.mean([r["error_m"] / r["left_m"] for r in rows])
        assert ratio < 0.35, (cut, ratio)
        med = np.median([r["error_m"] for r in rows]) / 1000.0
        print(f"{cut}: median landing error {med:.2f} km, mean error/left {ratio:.2f}")


def test_ensemble_spread_comes_from_the_fix_scatter(results):
    p = results["EOSS-322", "ascent_10km"]["pred"]
    assert p.landed_fraction == 1.0 and p.member_lat_deg.size == 128
    assert 0.0 < p.cep50_m < p.cep90_m
    d = local_distance_m(p.mean_lat_deg, p.mean_lon_deg, p.landing["lat_deg"], p.landing["lon_deg"])
    assert d < p.cep90_m


def test_ensemble_spread_covers_the_real_landings(results):
    """Calibration: over the 21 cuts the real landing lies inside the ensemble's 90 %
    circle (CEP90 about the members' mean) about 90 % of the time and inside its 50 %
    circle about half the time (binomial 2-sigma bands for 21 cuts: 0.77-1.0, 0.28-0.72).
    With the fix scatter alone (the spread before calibration) both were near 0."""
    r50, r90 = [], []
    for r in results.values():
        p = r["pred"]
        d = float(local_distance_m(p.mean_lat_deg, p.mean_lon_deg, *r["land"]))
        r50.append(d <= p.cep50_m)
        r90.append(d <= p.cep90_m)
    c50, c90 = float(np.mean(r50)), float(np.mean(r90))
    print(f"coverage over {len(r90)} cuts: 50 % circle {c50:.2f}, 90 % circle {c90:.2f}")
    assert 0.77 <= c90 <= 1.0, c90
    assert 0.28 <= c50 <= 0.72, c50


def test_wind_displacement_is_the_ou_integral():
    """The wind error's displacement: sigma T for T << tau (a constant error), and
    sigma sqrt(2 tau T) for T >> tau (a random walk); checked against a direct
    simulation of the OU process."""
    from habjax.live import wind_displacement_sigma_m

    s, tau = 2.0, 70.0
    assert wind_displacement_sigma_m(1.0, s, tau) == pytest.approx(s * 1.0, rel=1e-2)
    big = wind_displacement_sigma_m(1e6, s, tau)
    assert big == pytest.approx(s * math.sqrt(2 * tau * 1e6), rel=1e-3)
    rng = np.random.default_rng(0)
    dt, n, m = 1.0, 600, 4000
    a = math.exp(-dt / tau)
    u = rng.normal(0.0, s, m)
    x = np.zeros(m)
    for _ in range(n):
        x += u * dt
        u = a * u + rng.normal(0.0, s * math.sqrt(1 - a * a), m)
    assert np.std(x) == pytest.approx(wind_displacement_sigma_m(n * dt, s, tau), rel=0.05)


def test_estimate_state_on_a_synthetic_track():
    """A straight descent at 8 m/s with 3 m of GPS noise: rate and altitude recovered
    within a few standard errors; the sea-level rate is v sqrt(rho(h) / 1.225)."""
    from habjax.atmosphere import standard_atmosphere

    rng = np.random.default_rng(1)
    t = np.arange(0.0, 600.0)
    alt = np.where(t < 300, 20000.0 + 5.0 * t, 21500.0 - 8.0 * (t - 300.0))
    tel = Telemetry(
        1.7e9 + t,
        40.0 + 1e-5 * t,
        -100.0 + 2e-5 * t,
        alt + rng.normal(0.0, 3.0, t.size),
        source="synthetic",
    )
    st = estimate_state(tel, window_s=60.0)
    assert st.phase == "descent" and st.burst["alt_m"] == pytest.approx(21500.0, abs=15.0)
    assert abs(st.rate_m_s + 8.0) < 4.0 * st.sigma_rate_m_s / math.sqrt(
        standard_atmosphere(st.alt_m).density / 1.225
    )
    assert abs(st.alt_m - alt[-1]) < 4.0 * st.sigma_alt_m
    rho = float(standard_atmosphere(st.alt_m).density)
    assert st.descent_rate_sl_m_s == pytest.approx(-st.rate_m_s * math.sqrt(rho / 1.225))
    with pytest.raises(ValueError, match="not climbing or falling"):
        still = Telemetry(tel.time_posix_s, tel.lat_deg, tel.lon_deg, np.full(t.size, 1500.0))
        estimate_state(still)


def test_cli_from_telemetry(tmp_path, capsys):
    from habjax import cli

    log = require_path(EOSS / "EOSS-325-22.csv")
    out = tmp_path / "live.json"
    argv = ["predict", "--from-telemetry", str(log), "--winds-from-log", "--members", "16"]
    rc = cli.main(
        argv + ["--at", "2022-04-24T14:30:00Z", "--ground-altitude", "1500", "--out", str(out)]
    )
    assert rc == 0, capsys.readouterr().err
    doc = json.loads(out.read_text())
    assert doc["state"]["phase"] in ("ascent", "descent")
    assert doc["landing"]["alt_m"] == pytest.approx(1500.0, abs=1.0)
    assert doc["ground"].startswith("1500 m") and doc["ensemble"]["members"] == 16
    rc = cli.main(["predict", "--from-telemetry", str(log), "--at", "2000-01-01T00:00:00Z"])
    assert rc == 2 and "no fix at or before" in capsys.readouterr().err
