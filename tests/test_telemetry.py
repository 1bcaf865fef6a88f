"""Telemetry readers, cleaning, flight segmentation and derived velocities.

Real data: the six EOSS 1 Hz flights and their metadata in ../shared/data/flights/eoss
(PROVENANCE.md). Radiosonde formats: synthetic samples written with the real field names
of the SondeHub v2 API (projecthorus/sondehub-infra swagger.yaml) and the auto_rx log
header (projecthorus/radiosonde_auto_rx auto_rx/autorx/logger.py).
"""

from __future__ import annotations

import csv
import datetime as dt
import json
import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from habjax.atmosphere import standard_atmosphere
from habjax.geodesy import radii_m
from habjax.io import (
    Telemetry,
    TelemetryError,
    horizontal_velocity,
    read_autorx_csv,
    read_eoss_csv,
    read_eoss_metadata,
    read_generic_csv,
    read_sondehub_json,
    read_telemetry,
    segment_flight,
    vertical_speed,
)
from habjax.io.telemetry import FT_TO_M, LB_TO_KG, MILE_TO_M, eoss

FLIGHTS = ["EOSS-322", "EOSS-323", "EOSS-324", "EOSS-325", "EOSS-339", "EOSS-340"]
FILES = {
    "EOSS-322": "EOSS-322-22.csv",
    "EOSS-323": "EOSS-323-22.csv",
    "EOSS-324": "EOSS-324-22.csv",
    "EOSS-325": "EOSS-325-22.csv",
    "EOSS-339": "EOSS-339-23.csv",
    "EOSS-340": "EOSS-340-23.csv",
}
DEER_TRAIL = (39.608, -104.041, 1590.0)  # launch site (PROVENANCE.md)


@pytest.fixture(scope="module")
def eoss_dir(shared_data: Path) -> Path:
    return shared_data / "flights" / "eoss"


@pytest.fixture(scope="module")
def tracks(eoss_dir: Path) -> dict[str, Telemetry]:
    return {f: read_eoss_csv(eoss_dir / FILES[f]) for f in FLIGHTS}


@pytest.fixture(scope="module")
def metadata(eoss_dir: Path):
    return read_eoss_metadata(eoss_dir / "metadata.csv")


@pytest.fixture(scope="module")
def phases(tracks):
    return {f: segment_flight(tel) for f, tel in tracks.items()}


_US76_GRID_M = np.arange(-500.0, 40000.0, 10.0)
_US76 = standard_atmosphere(_US76_GRID_M)  # one evaluation (one compile) for every test
_US76_LNP = np.log(np.asarray(_US76.pressure))
_US76_T = np.asarray(_US76.temperature)


def us76(alt_m):
    """US76 (pressure [Pa], temperature [K]) at ``alt_m``, from a 10 m table."""
    return np.exp(np.interp(alt_m, _US76_GRID_M, _US76_LNP)), np.interp(
        alt_m, _US76_GRID_M, _US76_T
    )


def _haversine_m(lat1, lon1, lat2, lon2, r=6371008.8):
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    a = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * r * math.asin(math.sqrt(a))


def _raw_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8-sig") as fh:
        return list(csv.DictReader(fh))


# --------------------------------------------------------------------------------------
# EOSS logs
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("flight", FLIGHTS)
def test_eoss_reader_each_file(flight, tracks, metadata, eoss_dir):
    tel = tracks[flight]
    meta = metadata[flight]
    raw = _raw_rows(eoss_dir / FILES[flight])
    distinct_times = len({r["Time"] for r in raw if r["Time"].strip()})
    # One fix per logged second, less the rows without a usable fix.
    assert 0.97 * distinct_times <= len(tel) <= distinct_times
    assert len(tel) > 7000
    t = tel.time_posix_s
    assert np.all(np.diff(t) > 0)
    assert np.median(np.diff(t)) == 1.0
    # Dates from metadata.csv, times UTC: Colorado morning launches are 12-14 h UTC.
    start = dt.datetime.fromtimestamp(t[0], dt.UTC)
    assert start.date() == meta.date
    assert 12 <= start.hour <= 14
    assert tel.meta["flight"] == flight and tel.meta["metadata"] == meta
    # Altitudes in metres: ground near 1.4-1.7 km, maximum as in the metadata (ft -> m).
    assert 1300.0 < tel.alt_m.min() < 1700.0
    assert tel.alt_m.max() == pytest.approx(meta.max_altitude_m, rel=0.02)
    assert np.all(np.abs(tel.lat_deg - 39.4) < 0.5) and np.all(np.abs(tel.lon_deg + 103.5) < 1.0)
    # Barometer in Pa (surface ~835-860 hPa); the payload's internal temperature is extra.
    assert tel.pressure_pa is not None
    assert 8.2e4 < np.nanmax(tel.pressure_pa) < 8.7e4
    assert tel.temperature_k is None
    tin = tel.extra["internal_temperature_k"]
    assert 250.0 < np.nanmedian(tin) < 320.0
    assert np.nanmax(tel.extra["ground_speed_m_s"]) < 60.0  # mph -> m/s (max logged 89 mph)
    df = tel.to_pandas()
    assert len(df) == len(tel) and {"time", "alt_m", "pressure_pa"} <= set(df.columns)


def test_eoss_339_duplicates_and_out_of_order_rows(tracks, eoss_dir):
    path = eoss_dir / FILES["EOSS-339"]
    raw = _raw_rows(path)
    secs = [
        sum(int(x) * m for x, m in zip(r["Time"].split(":"), (3600, 60, 1), strict=True))
        for r in raw
    ]
    assert sum(b < a for a, b in zip(secs, secs[1:], strict=False)) > 5000  # the quirk is real
    tel = tracks["EOSS-339"]
    assert tel.meta["rows_read"] == len(raw)
    assert tel.meta["duplicate_rows_merged"] > 30000
    assert len(tel) == pytest.approx(len(raw) / 4, rel=0.02)
    # Independent majority vote per second, from the raw rows, on a sample of seconds.
    by_sec: dict[str, Counter] = {}
    for r in raw:
        if r["Fix"] == "3":
            key = (float(r["Latitude"]), float(r["Longitude"]), float(r["GPS altitude"]))
            by_sec.setdefault(r["Time"], Counter())[key] += 1
    day0 = dt.datetime(2023, 4, 22, tzinfo=dt.UTC).timestamp()
    checked = 0
    for i in range(500, len(tel), 997):
        sod = tel.time_posix_s[i] - day0
        stamp = f"{int(sod // 3600):02d}:{int(sod % 3600 // 60):02d}:{int(sod % 60):02d}"
        lat, lon, alt_ft = by_sec[stamp].most_common(1)[0][0]
        assert tel.lat_deg[i] == lat and tel.lon_deg[i] == lon
        assert tel.alt_m[i] == pytest.approx(alt_ft * FT_TO_M)
        checked += 1
    assert checked >= 9
    # In flight, every second brings a new fix (no stale repeats, no skipped seconds).
    ph = segment_flight(tel)
    a = ph.ascent
    same = (np.diff(tel.lat_deg[a]) == 0) & (np.diff(tel.alt_m[a]) == 0)
    assert same.mean() < 0.01
    assert np.all(np.diff(tel.time_posix_s[a]) <= 2.0)
    # The poor pre-launch fixes (pDOP 8.8, 4 satellites) are dropped.
    assert tel.meta["rows_without_valid_fix"] > 100
    assert np.nanmax(tel.extra["pdop"]) <= 6.0


@pytest.mark.parametrize("flight", FLIGHTS)
def test_eoss_gaps_detected(flight, tracks):
    gaps = tracks[flight].gaps(min_gap_s=30.0)
    lengths = gaps[:, 1] - gaps[:, 0]
    if flight in ("EOSS-322", "EOSS-325", "EOSS-340"):
        # PROVENANCE.md: one gap of 79-144 s each (340 has two shorter ones as well).
        assert 79.0 <= lengths.max() <= 144.0
    else:
        assert lengths.size == 0


def test_eoss_header_variants_and_bad_sensor_values(tracks):
    # "Baro_Pressure" (340) and "Baro Pressure" (others) both land in pressure_pa.
    assert np.isfinite(tracks["EOSS-340"].pressure_pa).mean() > 0.99
    # "Int_Temp F" (322, 340) and "Int Temp F" (323-339) both land in the extra series.
    for f in FLIGHTS:
        assert np.isfinite(tracks[f].extra["internal_temperature_k"]).mean() > 0.99
    # 324 logs "-938.3" hPa and "#NAME?" ft at 14:09:19; 322 logs 0 hPa at 14:28:26.
    for f, stamp in (("EOSS-324", "2022-04-09T14:09:19"), ("EOSS-322", "2022-04-09T14:28:26")):
        tel = tracks[f]
        t = dt.datetime.fromisoformat(stamp).replace(tzinfo=dt.UTC).timestamp()
        i = int(np.searchsorted(tel.time_posix_s, t))
        assert tel.time_posix_s[i] == t
        assert np.isnan(tel.pressure_pa[i])
        assert np.isfinite(tel.pressure_pa[i - 1]) and np.isfinite(tel.alt_m[i])
        if f == "EOSS-324":
            assert np.isnan(tel.extra["baro_altitude_m"][i])  # "#NAME?"
            assert np.isfinite(tel.extra["baro_altitude_m"][i - 5 : i]).all()


@pytest.mark.parametrize("flight", ["EOSS-322", "EOSS-325", "EOSS-340"])
def test_eoss_barometer_against_standard_atmosphere(flight, tracks):
    """hPa -> Pa and ft -> m: baro pressure matches US76 at the GPS altitude within 5%."""
    tel = tracks[flight]
    ok = np.isfinite(tel.pressure_pa) & (tel.alt_m < 20000.0)
    ratio = tel.pressure_pa[ok] / us76(tel.alt_m[ok])[0]
    assert np.all(np.abs(ratio - 1.0) < 0.05)


def _eoss_text(times: list[str], alt_ft: list[float], header_variant: bool = False) -> str:
    temp = "Int_Temp F" if header_variant else "Int Temp F"
    lines = [
        "\ufeffTime,Fix,Sats,Flags,Baro Pressure,Baro altitude,GPS altitude,Speed (MPH),"
        f"Heading,Horiz accuracy,Vertical accuracy,pDOP,Latitude,Longitude,{temp},battery v"
    ]
    for i, (ts, a) in enumerate(zip(times, alt_ft, strict=True)):
        lat = 39.6 + 1e-5 * i
        lines.append(f"{ts},3,9,3,836.0,{a:.0f},{a:.0f},3,90,5,6,1.5,{lat:.6f},-104.04,60,8.1")
    return "\r\n".join(lines) + "\r\n"


def test_eoss_day_rollover_and_date_sources(tmp_path, metadata):
    times = [f"23:59:{s:02d}" for s in range(50, 60)] + [f"00:00:{s:02d}" for s in range(10)]
    path = tmp_path / "EOSS-999-24.csv"
    path.write_text(_eoss_text(times, [5200.0 + 10 * i for i in range(20)], True), "utf-8")
    with pytest.raises(TelemetryError, match="EOSS-999-24.csv.*no date"):
        read_eoss_csv(path)
    tel = read_eoss_csv(path, date="2024-12-31")
    start = dt.datetime(2024, 12, 31, 23, 59, 50, tzinfo=dt.UTC).timestamp()
    np.testing.assert_array_equal(tel.time_posix_s, start + np.arange(20.0))
    np.testing.assert_allclose(tel.alt_m, (5200.0 + 10 * np.arange(20)) * 0.3048)
    # The date can also come from a metadata table, keyed by the flight in the file name.
    named = tmp_path / "EOSS-322-22.csv"
    named.write_text(path.read_text("utf-8"), "utf-8")
    tel2 = read_eoss_csv(named, metadata=metadata)
    assert dt.datetime.fromtimestamp(tel2.time_posix_s[0], dt.UTC).date() == dt.date(2022, 4, 9)


# --------------------------------------------------------------------------------------
# metadata.csv
# --------------------------------------------------------------------------------------


def test_eoss_metadata_units_and_consistency(metadata):
    # The six 1500 g flights, and EOSS-338 (a 3000 g balloon, 6.61 lb).
    assert sorted(metadata) == sorted([*FLIGHTS, "EOSS-338"])
    assert metadata["EOSS-338"].balloon_size_g == 3000.0
    assert metadata["EOSS-338"].balloon_mass_kg == pytest.approx(3.0, abs=0.01)
    m = metadata["EOSS-322"]
    assert m.date == dt.date(2022, 4, 9) and m.beacons == ("AE0SS-12", "KC0D-1")
    assert m.balloon_size_g == 1500.0
    assert m.neck_lift_kg == pytest.approx(17.481 * 0.45359237)
    assert m.max_altitude_m == pytest.approx(91878.0 * 0.3048)
    assert m.flight_time_s == 7230.0
    # Hydrogen lift of one cubic metre at 1 atm, from molar masses (CRC Handbook):
    # (M_air - M_H2) p / (R T), at 0 C and at 15 C.
    r, p0, m_air, m_h2 = 8.314462618, 101325.0, 28.9647e-3, 2.01588e-3
    lift_0c, lift_15c = ((m_air - m_h2) * p0 / (r * tk) for tk in (273.15, 288.15))
    for f in FLIGHTS:
        m = metadata[f]
        assert m.date.year in (2022, 2023) and m.balloon_size_g == 1500.0
        assert m.balloon_mass_kg == pytest.approx(1.5, abs=0.01)  # 3.31 lb: a 1500 g balloon
        parts = m.client_mass_kg + m.eoss_mass_kg + m.parachute_mass_kg
        assert m.neck_load_kg == pytest.approx(parts, abs=0.011 * LB_TO_KG)
        assert m.gross_mass_kg == pytest.approx(m.neck_load_kg + m.balloon_mass_kg, abs=0.01)
        # The lift factor is total lift over total mass.
        assert m.gross_lift_kg == pytest.approx(m.lift_factor * m.gross_mass_kg, abs=0.01)
        assert m.free_lift_kg > 0.0
        # h2fill is standard cubic feet: lift per unit fill is H2's lift per m^3 at 1 atm.
        assert lift_15c < m.h2_lift_density_kg_m3 < lift_0c
        # Distances are statute miles: launch-to-landing great circle.
        d = _haversine_m(m.launch_lat_deg, m.launch_lon_deg, m.landing_lat_deg, m.landing_lon_deg)
        assert m.landing_distance_from_launch_m == pytest.approx(d, rel=0.015)
        assert m.range_distance_m == pytest.approx(m.landing_distance_from_launch_m)
        assert _haversine_m(m.launch_lat_deg, m.launch_lon_deg, *DEER_TRAIL[:2]) < 500.0
        assert 1300.0 < m.landing_alt_m < 1800.0  # feet -> metres
    assert metadata["EOSS-322"].landing_distance_from_launch_m == pytest.approx(48.14 * MILE_TO_M)


# --------------------------------------------------------------------------------------
# Radiosonde formats (synthetic, real field names)
# --------------------------------------------------------------------------------------


def _sonde_ascent(n: int = 600, dt_s: float = 2.0):
    """A plausible RS41 ascent from Adelaide (YPAD, 34.95 S 138.52 E, 20 m): 5 m/s up,
    westerly drift that grows with height, US76 pressure and temperature."""
    t0 = dt.datetime(2024, 3, 1, 11, 15, 2, tzinfo=dt.UTC).timestamp()
    t = t0 + dt_s * np.arange(n)
    alt = 20.0 + 5.0 * (t - t0)
    u = 4.0 + 1.5e-3 * alt  # eastward [m/s]
    v = -2.0 + 0.0 * alt
    m_r, n_r = radii_m(-34.95)
    east = np.cumsum(np.r_[0.0, u[:-1] * dt_s])
    north = np.cumsum(np.r_[0.0, v[:-1] * dt_s])
    lat = -34.95 + np.degrees(north / m_r)
    lon = 138.52 + np.degrees(east / (n_r * np.cos(np.radians(-34.95))))
    p, tk = us76(alt)
    return t, lat, lon, alt, tk - 273.15, p / 100.0


def _iso(t: float) -> str:
    return dt.datetime.fromtimestamp(t, dt.UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def _sondehub_records(serial: str = "U1440085"):
    t, lat, lon, alt, tc, ph = _sonde_ascent()
    recs = []
    for i in range(t.size):
        rec = {
            "software_name": "radiosonde_auto_rx",
            "software_version": "1.7.3",
            "uploader_callsign": "VK5QI",
            "uploader_position": [-34.9, 138.6, 100.0],
            "uploader_antenna": "Diamond X50",
            "time_received": _iso(t[i] + 1.2),
            "manufacturer": "Vaisala",
            "type": "RS41",
            "subtype": "RS41-SGP",
            "serial": serial,
            "frame": 1200 + 2 * i,
            "datetime": _iso(t[i]),
            "lat": round(float(lat[i]), 5),
            "lon": round(float(lon[i]), 5),
            "alt": round(float(alt[i]), 1),
            "temp": round(float(tc[i]), 1),
            "humidity": 45.0,
            "pressure": round(float(ph[i]), 2),
            "vel_v": 5.0,
            "vel_h": 5.0,
            "heading": 100.0,
            "sats": 9,
            "batt": 2.9,
            "frequency": 401.5,
            "snr": 14.2,
        }
        recs.append(rec)
        if i % 7 == 0:  # the same frame from a second receiver
            recs.append({**rec, "uploader_callsign": "VK5ARG", "snr": 6.1})
    return recs


def test_sondehub_json_list_and_map(tmp_path):
    recs = _sondehub_records()
    t, lat, lon, alt, tc, ph = _sonde_ascent()
    path = tmp_path / "U1440085.json"
    path.write_text(json.dumps(recs))
    tel = read_sondehub_json(path)
    assert len(tel) == t.size  # duplicated uploads merged
    np.testing.assert_allclose(tel.time_posix_s, t, atol=1e-6)
    np.testing.assert_allclose(tel.alt_m, alt, atol=0.06)
    np.testing.assert_allclose(tel.temperature_k, tc + 273.15, atol=0.06)
    np.testing.assert_allclose(tel.pressure_pa, ph * 100.0, rtol=1e-3)
    assert tel.meta["serial"] == "U1440085" and tel.meta["subtype"] == "RS41-SGP"
    assert sorted(tel.meta["uploaders"]) == ["VK5ARG", "VK5QI"]
    np.testing.assert_allclose(np.nanmedian(vertical_speed(tel)), 5.0, atol=0.01)
    # The GET /sondes/telemetry shape: {serial: {datetime: object}}, two sondes.
    other = _sondehub_records("S3120867")
    nested = {
        s: {r["datetime"]: r for r in rs} for s, rs in (("U1440085", recs), ("S3120867", other))
    }
    path2 = tmp_path / "telemetry.json"
    path2.write_text(json.dumps(nested))
    with pytest.raises(TelemetryError, match="telemetry.json.*several serials"):
        read_sondehub_json(path2)
    tel2 = read_sondehub_json(path2, serial="U1440085")
    np.testing.assert_array_equal(tel2.time_posix_s, tel.time_posix_s)
    assert read_telemetry(path).meta["format"] == "sondehub"


AUTORX_HEADER = (
    "timestamp,serial,frame,lat,lon,alt,vel_v,vel_h,heading,temp,humidity,pressure,type,"
    "freq_mhz,snr,f_error_hz,sats,batt_v,burst_timer,aux_data\n"
)


def test_autorx_log_new_and_old_layouts(tmp_path):
    t, lat, lon, alt, tc, ph = _sonde_ascent(n=300)
    lines = [AUTORX_HEADER]
    for i in range(t.size):
        temp = -273.0 if i == 10 else tc[i]  # auto_rx's "no temperature"
        press = -1.0 if i == 11 else ph[i]  # and "no pressure"
        # The same fields and precisions as auto_rx's TelemetryLogger.telemetry_to_string.
        stamp = _iso(t[i]).replace("000Z", "Z")
        lines.append(
            f"{stamp},U1440085,{1200 + 2 * i:d},{lat[i]:.5f},{lon[i]:.5f},{alt[i]:.1f},"
            f"{5.0:.1f},{4.5:.1f},{100.0:.1f},{temp:.1f},{45.0:.1f},{press:.1f},RS41-SGP,"
            f"{401.5:.3f},{14.2:.1f},{-187:d},{9:d},{2.9:.1f},,\n"
        )
    path = tmp_path / "20240301-111502_U1440085_RS41-SGP_401500_sonde.log"
    path.write_text("".join(lines))
    tel = read_autorx_csv(path)
    assert len(tel) == t.size
    np.testing.assert_allclose(tel.time_posix_s, t, atol=1e-6)
    np.testing.assert_allclose(tel.alt_m, alt, atol=0.06)
    assert np.isnan(tel.temperature_k[10]) and np.isnan(tel.pressure_pa[11])
    np.testing.assert_allclose(tel.temperature_k[:10], tc[:10] + 273.15, atol=0.06)
    np.testing.assert_allclose(tel.pressure_pa[20:], ph[20:] * 100.0, rtol=1e-3)
    assert tel.meta["serial"] == "U1440085" and tel.extra["sats"][0] == 9
    assert read_telemetry(path).meta["format"] == "auto_rx"
    # Pre-1.4 layout: no pressure column, free-form "other" fields.
    old = ["timestamp,serial,frame,lat,lon,alt,vel_v,vel_h,heading,temp,humidity,type,freq,other\n"]
    for i in range(50):
        old.append(
            f"{_iso(t[i])},R3670268,{7685 + i},{lat[i]:.5f},{lon[i]:.5f},{alt[i]:.1f},5.9,2.1,"
            f"44.5,-273.0,-1.0,RS41,401.501,SNR 5.4,FERROR -187,SATS 9,BATT 2.7\n"
        )
    path_old = tmp_path / "old_sonde.log"
    path_old.write_text("".join(old))
    tel_old = read_autorx_csv(path_old)
    assert len(tel_old) == 50 and tel_old.temperature_k is not None
    assert np.all(np.isnan(tel_old.temperature_k)) and np.all(np.isnan(tel_old.pressure_pa))


def test_generic_csv_with_mapping_and_units(tmp_path):
    t0 = dt.datetime(2024, 6, 1, 9, 0, 0, tzinfo=dt.UTC)
    rows = ["Stamp;ignored,Lat,Lng,Alt_ft,P_hPa,T_C"]
    for i in range(60):
        ts = (t0 + dt.timedelta(seconds=2 * i)).strftime("%d/%m/%Y %H:%M:%S")
        rows.append(f"{ts},{51.5 + 1e-4 * i:.6f},{-0.12:.6f},{1000 + 20 * i},{900 - i},{10.0}")
    path = tmp_path / "track.csv"
    path.write_text("\n".join(rows) + "\n")
    cols = {"time": "Stamp;ignored", "lat": "Lat", "lon": "Lng", "alt": "Alt_ft"}
    cols |= {"pressure": "P_hPa", "temperature": "T_C"}
    tel = read_generic_csv(
        path,
        columns=cols,
        time_format="%d/%m/%Y %H:%M:%S",
        alt_unit="ft",
        pressure_unit="hPa",
        temperature_unit="C",
    )
    np.testing.assert_allclose(tel.time_posix_s, t0.timestamp() + 2.0 * np.arange(60))
    np.testing.assert_allclose(tel.alt_m, (1000 + 20 * np.arange(60)) * 0.3048)
    np.testing.assert_allclose(tel.pressure_pa, (900 - np.arange(60)) * 100.0)
    np.testing.assert_allclose(tel.temperature_k, 283.15)
    np.testing.assert_allclose(np.nanmedian(vertical_speed(tel)), 10 * 0.3048, rtol=1e-9)
    # Guessed columns, POSIX seconds.
    path2 = tmp_path / "plain.csv"
    path2.write_text(
        "time,latitude,longitude,altitude\n"
        + "".join(f"{1.7e9 + i},{10 + 1e-4 * i},{20},{100 + i}\n" for i in range(30))
    )
    tel2 = read_telemetry(path2)
    assert tel2.meta["format"] == "generic_csv" and len(tel2) == 30
    assert tel2.time_posix_s[0] == 1.7e9
    with pytest.raises(ValueError, match="alt_unit must be one of"):
        read_generic_csv(path2, alt_unit="furlong")
    with pytest.raises(ValueError, match="columns keys must be among"):
        read_generic_csv(path2, columns={"when": "time"})
    with pytest.raises(TelemetryError, match="plain.csv.*'Height'"):
        read_generic_csv(
            path2, columns={"time": "time", "lat": "latitude", "lon": "longitude", "alt": "Height"}
        )


def test_read_telemetry_dispatches_eoss(eoss_dir):
    tel = read_telemetry(eoss_dir / FILES["EOSS-340"])
    assert tel.meta["format"] == "eoss" and tel.meta["flight"] == "EOSS-340"


# --------------------------------------------------------------------------------------
# Bad files
# --------------------------------------------------------------------------------------


def test_bad_files_raise_telemetry_error_naming_the_file(tmp_path, monkeypatch):
    good_times = [f"12:{m:02d}:{s:02d}" for m in range(10, 12) for s in range(60)]
    base = _eoss_text(good_times, [5200.0] * len(good_times))

    no_alt = tmp_path / "no_alt.csv"
    no_alt.write_text(base.replace("GPS altitude", "Altitude GPS"), "utf-8")
    with pytest.raises(TelemetryError, match=r"no_alt\.csv.*missing EOSS columns.*gps altitude"):
        read_eoss_csv(no_alt, date="2024-01-01")

    # A one-line JSON log (20 000 "columns") is refused from its header row, before the
    # table is parsed (pandas took a minute to de-duplicate those column names).
    json_log = tmp_path / "log.json"
    json_log.write_text(json.dumps([{"datetime": "x", "lat": 1.0, "alt": 2.0}] * 10_000))
    monkeypatch.setattr(eoss, "_read_csv_strings", lambda p: pytest.fail("parsed the table"))
    with pytest.raises(TelemetryError, match=r"log\.json.*missing EOSS columns.*'time'"):
        read_eoss_csv(json_log, date="2024-01-01")
    monkeypatch.undo()

    no_fix = tmp_path / "no_fix.csv"
    no_fix.write_text(base.replace(",3,9,3,", ",0,0,1,"), "utf-8")
    with pytest.raises(TelemetryError, match=r"no_fix\.csv.*no valid GPS fix"):
        read_eoss_csv(no_fix, date="2024-01-01")

    zero = tmp_path / "zero_pos.csv"
    lines = base.splitlines()
    zero_lines = [lines[0]] + [
        ",".join(f[:12] + ["0.000000", "0.000000"] + f[14:])
        for f in (ln.split(",") for ln in lines[1:])
    ]
    zero.write_text("\n".join(zero_lines) + "\n", "utf-8")
    with pytest.raises(TelemetryError, match=r"zero_pos\.csv.*no valid GPS fix"):
        read_eoss_csv(zero, date="2024-01-01")

    rng = np.random.default_rng(1)
    shuffled = tmp_path / "shuffled.csv"
    body = lines[1:]
    shuffled.write_text("\n".join([lines[0]] + list(rng.permutation(body))) + "\n", "utf-8")
    with pytest.raises(TelemetryError, match=r"shuffled\.csv.*not in order"):
        read_eoss_csv(shuffled, date="2024-01-01")

    binary = tmp_path / "binary.csv"
    binary.write_bytes(bytes(range(256)) * 20)
    with pytest.raises(TelemetryError, match=r"binary\.csv"):
        read_telemetry(binary)

    with pytest.raises(TelemetryError, match=r"missing\.csv.*no such file"):
        read_telemetry(tmp_path / "missing.csv")

    broken = tmp_path / "broken.json"
    broken.write_text('[{"datetime": "2024-01-01T00:00:00Z", "lat": 1')
    with pytest.raises(TelemetryError, match=r"broken\.json.*cannot read as JSON"):
        read_sondehub_json(broken)

    times_bad = tmp_path / "bad_times.csv"
    times_bad.write_text(base.replace("12:1", "xx:1"), "utf-8")
    with pytest.raises(TelemetryError, match=r"bad_times\.csv.*HH:MM:SS"):
        read_eoss_csv(times_bad, date="2024-01-01")

    log = tmp_path / "nolat_sonde.log"
    log.write_text("timestamp,serial,frame,alt\n2024-01-01T00:00:00Z,X,1,100\n")
    with pytest.raises(TelemetryError, match=r"nolat_sonde\.log.*missing auto_rx columns"):
        read_autorx_csv(log)


def test_telemetry_table_checks():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    z = np.zeros(4)
    with pytest.raises(TelemetryError, match="strictly increasing"):
        Telemetry(np.array([0.0, 2.0, 1.0, 3.0]), z + 10, z + 10, z)
    with pytest.raises(TelemetryError, match="alt_m has 3 samples"):
        Telemetry(t, z + 10, z + 10, z[:3])
    tel = Telemetry.from_samples(
        [3.0, 1.0, 1.0, 1.0, 0.0, 2.0, 8.0],
        [5.0, 9.0, 4.0, 4.0, 3.0, 4.5, 6.0],
        [1.0] * 7,
        [30.0, 90.0, 10.0, 10.0, 0.0, 20.0, 80.0],
        source="mem",
    )
    # time 1 has three rows: the first is the odd one out, the two that agree win.
    np.testing.assert_array_equal(tel.time_posix_s, [0.0, 1.0, 2.0, 3.0, 8.0])
    np.testing.assert_array_equal(tel.lat_deg, [3.0, 4.0, 4.5, 5.0, 6.0])
    assert tel.meta["duplicate_rows_merged"] == 2
    np.testing.assert_array_equal(tel.gaps(min_gap_s=2.0), [[3.0, 8.0]])
    sub = tel.select(slice(1, 3))
    assert len(sub) == 2 and sub.source == "mem"
    with pytest.raises(ValueError):
        tel.lat_deg[0] = 1.0  # read-only arrays: the table is frozen
    # A lone GPS spike (1 km up and back within 2 s) is removed.
    tt = np.arange(50.0)
    alt = 1000.0 + 5.0 * tt
    alt[20] += 1000.0
    spiky = Telemetry.from_samples(tt, np.full(50, 40.0), np.full(50, -100.0), alt)
    assert len(spiky) == 49 and spiky.meta["spikes_removed"] == 1


# --------------------------------------------------------------------------------------
# Derived series
# --------------------------------------------------------------------------------------


def test_wgs84_radii_against_tabulated_degree_lengths():
    """Length of one degree on WGS84 (NGA / standard geodesy tables) [km]."""
    table = {
        0: (110.574, 111.320),
        15: (110.649, 107.551),
        30: (110.852, 96.486),
        45: (111.132, 78.847),
        60: (111.412, 55.800),
        75: (111.618, 28.902),
    }
    for lat, (dlat_km, dlon_km) in table.items():
        m, n = radii_m(lat)
        assert m * math.pi / 180 / 1000 == pytest.approx(dlat_km, abs=1.5e-3)
        assert n * math.cos(math.radians(lat)) * math.pi / 180 / 1000 == pytest.approx(
            dlon_km, abs=1.5e-3
        )


def test_vertical_speed_known_rate_with_jitter_and_gap():
    rng = np.random.default_rng(7)
    t = np.arange(0.0, 3000.0)
    t = np.delete(t, np.arange(1200, 1320))  # a 121 s gap
    rate = 5.2
    alt = 1600.0 + rate * t + rng.normal(0.0, 3.0, t.size)
    tel = Telemetry(t, np.full(t.size, 39.6), np.full(t.size, -104.0), alt)
    vz = vertical_speed(tel, window_s=20.0)
    ok = np.isfinite(vz)
    assert ok.mean() > 0.99
    # Noise of a 21-point regression slope: sigma / sqrt(sum (t - tbar)^2) = 3 / 27.
    assert np.std(vz[ok] - rate) < 0.15
    assert abs(np.mean(vz[ok]) - rate) < 0.01
    # Windows with too few points are NaN, not extrapolated.
    lone = Telemetry(
        np.array([0.0, 1.0, 100.0, 101.0]), np.zeros(4) + 1, np.zeros(4) + 1, np.arange(4.0)
    )
    assert np.all(np.isnan(vertical_speed(lone, window_s=10.0)))
    with pytest.raises(ValueError, match="window_s"):
        vertical_speed(tel, window_s=0.0)


def test_horizontal_velocity_known_drift_and_antimeridian():
    t = np.arange(0.0, 1200.0)
    lat0, h = -45.0, 10000.0
    m, n = radii_m(lat0)
    ve, vn = 12.0, 0.0
    lon = 179.9 + np.degrees(ve * t / ((n + h) * math.cos(math.radians(lat0))))
    lon = (lon + 180.0) % 360.0 - 180.0  # logged in -180..180: crosses the antimeridian
    tel = Telemetry(t, np.full(t.size, lat0), lon, np.full(t.size, h))
    e, nn = horizontal_velocity(tel, window_s=30.0)
    assert np.any(np.diff(lon) < -300)
    np.testing.assert_allclose(e[np.isfinite(e)], ve, atol=1e-6)
    np.testing.assert_allclose(nn[np.isfinite(nn)], vn, atol=1e-6)
    # Northward drift: one degree of latitude at 45 deg is 111.132 km (tabulated), so
    # a track moving 1e-4 deg/s moves 11.1132 m/s at h = 0.
    lat = 45.0 + 1e-4 * (t - 600.0)
    tel2 = Telemetry(t, lat, np.full(t.size, 7.0), np.zeros(t.size))
    _, vn2 = horizontal_velocity(tel2)
    assert vn2[600] == pytest.approx(11.1132, abs=2e-3)


# --------------------------------------------------------------------------------------
# Segmentation
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("flight", FLIGHTS)
def test_segmentation_against_metadata(flight, tracks, phases, metadata):
    tel, ph, m = tracks[flight], phases[flight], metadata[flight]
    assert ph.launched_in_record and ph.landed_in_record
    assert 0 < ph.launch_index < ph.burst_index < ph.landing_index < len(tel) - 1
    assert ph.burst_alt_m == pytest.approx(m.max_altitude_m, rel=0.02)
    # Launch to landing vs the eosstracker flight time (APRS packets), a few minutes.
    assert abs(ph.flight_time_s - m.flight_time_s) < 180.0
    # Launch from the ground at Deer Trail; landing where the metadata put it.
    i0, i1 = ph.launch_index, ph.landing_index
    assert abs(ph.launch_alt_m - np.median(tel.alt_m[max(i0 - 60, 0) : i0 + 1])) < 20.0
    assert _haversine_m(tel.lat_deg[i0], tel.lon_deg[i0], *DEER_TRAIL[:2]) < 500.0
    assert (
        _haversine_m(tel.lat_deg[i1], tel.lon_deg[i1], m.landing_lat_deg, m.landing_lon_deg)
        < 1000.0
    )
    vz = vertical_speed(tel)
    assert np.nanmedian(vz[ph.ascent]) > 3.0
    assert np.nanmedian(vz[ph.descent]) < -3.0
    # Before launch and after landing the payload sits on the ground.
    assert np.nanmax(np.abs(vz[max(i0 - 120, 0) : max(i0 - 20, 1)])) < 1.0
    assert np.ptp(tel.alt_m[i1 : i1 + 120]) < 30.0


def test_segmentation_early_burst_323(phases, metadata):
    b323 = phases["EOSS-323"].burst_alt_m
    assert 20000.0 < b323 < 21500.0
    others = [phases[f].burst_alt_m for f in FLIGHTS if f != "EOSS-323"]
    assert b323 < 0.8 * min(others)
    assert phases["EOSS-323"].ascent_time_s < 0.8 * min(
        phases[f].ascent_time_s for f in FLIGHTS if f != "EOSS-323"
    )


def test_segmentation_synthetic_with_jitter_gap_and_ground_time():
    rng = np.random.default_rng(3)
    t_launch, rate, burst_alt, ground = 1800.0, 5.0, 20000.0, 1500.0
    t_burst = t_launch + (burst_alt - ground) / rate
    t_land = t_burst + 2400.0
    t = np.arange(0.0, t_land + 900.0)
    alt = np.where(t < t_launch, ground, ground + rate * (t - t_launch))
    # Descent: exponential approach of the ground, payload on the ground after t_land.
    frac = np.clip((t - t_burst) / (t_land - t_burst), 0.0, 1.0)
    desc = ground + (burst_alt - ground) * (1.0 - frac) ** 1.6
    alt = np.where(t > t_burst, desc, alt)
    alt = alt + rng.normal(0.0, 4.0, t.size)  # GPS jitter
    keep = ~((t > t_launch + 900.0) & (t < t_launch + 1000.0))  # 99 s gap in the ascent
    tel = Telemetry(t[keep], np.full(keep.sum(), 40.0), np.full(keep.sum(), -100.0), alt[keep])
    ph = segment_flight(tel)
    assert abs(ph.launch_time_posix_s - t_launch) < 8.0
    assert abs(ph.burst_time_posix_s - t_burst) < 10.0
    assert abs(ph.landing_time_posix_s - t_land) < 60.0
    # Only ground time: no flight.
    flat = Telemetry(t[:600], np.full(600, 40.0), np.full(600, -100.0), alt[:600] * 0 + ground)
    with pytest.raises(TelemetryError, match="no flight found"):
        segment_flight(flat)
