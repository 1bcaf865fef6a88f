"""``habjax serve`` over real HTTP on loopback, against Tawhiri 0.2.0 on the same winds.

The clients' request shapes (SondeHub, chasemapper: flights already in the air, asked for
with Tawhiri's conventions), the batch endpoint, the SondeHub fork's extras (csv, kml,
reverse profile, ruaumoko, datasetcheck, warnings), compilations after warm-up, and the
limits under abuse (queue bound, time budget, member cap, idle connections, body size).
"""

from __future__ import annotations

import math
import socket
import sys
import time
import xml.etree.ElementTree as ET

import httpx
import pytest
from conftest import REPO_ROOT, SHARED_DATA, require_path

from habjax.atmosphere import standard_atmosphere
from habjax.prediction import parse_time
from habjax.server import APIError, ServerThread, create_app, parse_request

sys.path.insert(0, str(REPO_ROOT / "benchmarks"))

GFS_DIR = SHARED_DATA / "winds" / "gfs-2026050118z"
T0 = "2026-05-01T19:00:00Z"
QUERY = {
    "launch_latitude": "38.0",
    "launch_longitude": "283.0",
    "launch_datetime": T0,
    "ascent_rate": "5",
    "burst_altitude": "30000",
    "descent_rate": "5",
}
IDLE_S = 1.5


def _sea_level_rate(measured_m_s: float, alt_m: float) -> float:
    """SondeHub's conversion of a measured descent rate to the sea-level one."""
    rho = float(standard_atmosphere(alt_m).density)
    return measured_m_s * math.sqrt(rho / 1.225)


#: The issue's request shapes (Tawhiri's parameter names; launch_altitude = now).
CASES = {
    "ground": QUERY,
    "descent_15km": QUERY | {"launch_altitude": "15000", "burst_altitude": "15000.05"},
    "descent_5km": QUERY
    | {"launch_altitude": "5000", "burst_altitude": "5000.05", "descent_rate": "6"},
    "abort_8km": QUERY | {"launch_altitude": "8000", "burst_altitude": "8200"},
    "ascending_12km": QUERY | {"launch_altitude": "12000", "burst_altitude": "30000"},
    "sondehub_rate_10km": QUERY
    | {
        "launch_altitude": "10000",
        "burst_altitude": "10000.05",
        "descent_rate": f"{_sea_level_rate(18.0, 10000.0):.4f}",
    },
    "chasemapper_20km": QUERY
    | {"launch_altitude": "20000", "burst_altitude": "20001", "ascent_rate": "0.1"},
    # A float for (almost) one day: the longest the 24 h of winds allow Tawhiri to fly.
    "float_1day": {
        "launch_latitude": "38.0",
        "launch_longitude": "277.0",
        "launch_datetime": "2026-05-01T18:00:00Z",
        "ascent_rate": "5",
        "profile": "float_profile",
        "float_altitude": "25000",
        "stop_datetime": "2026-05-02T17:58:00Z",
    },
}


@pytest.fixture(scope="module")
def winds():
    from habjax.winds.source import load_wind_source

    return load_wind_source(require_path(GFS_DIR))


@pytest.fixture(scope="module")
def server(winds):
    app = create_app(winds, batch_sizes=(32,))
    with ServerThread(app, timeout_s=300.0, idle_timeout_s=IDLE_S) as srv:
        # No pooled keep-alive: a request racing the server's idle close is reset.
        no_pool = httpx.Limits(max_keepalive_connections=0)
        with httpx.Client(base_url=srv.url, timeout=120.0, limits=no_pool) as client:
            yield client, app.state.server, srv


@pytest.fixture(scope="module")
def tawhiri():
    """Tawhiri 0.2.0's landings (flat ground at 0 m) for every case, on the same winds."""
    pytest.importorskip("tawhiri", reason="Tawhiri 0.2.0 not installed (see README install)")
    import tawhiri_reference as tr

    ds = tr.convert_dat_to_tawhiri(require_path(GFS_DIR))
    out = {}
    for name, q in CASES.items():
        launch = {k: v for k, v in q.items() if k != "profile"}
        launch = {k: (v if "datetime" in k else float(v)) for k, v in launch.items()}
        launch["launch_altitude"] = float(q.get("launch_altitude", 0.0))
        if q.get("profile") == "float_profile":
            launch["profile"] = "float"
        out[name] = tr.run_tawhiri([launch], ds, repeats=1)[0]
    return out


def _great_circle_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    import tawhiri_reference as tr

    return tr.great_circle_m(lat1, lon1, lat2, lon2)


# --- parsing -------------------------------------------------------------------------


def test_parse_request_follows_tawhiri_and_the_fork():
    req = parse_request(QUERY)
    assert req["version"] == 1 and req["profile"] == "standard_profile"
    assert req["launch_datetime"] == parse_time(T0)
    assert req["dataset"] == "latest" and req["format"] == "json"
    # Omitted launch altitude: the terrain height (0 m without terrain), as Tawhiri.
    assert req["launch_altitude"] == 0.0
    no_alt = parse_request(QUERY, terrain=lambda lat, lon: 123.0)
    assert no_alt["launch_altitude"] == 123.0
    # An unencoded "+" in a query string arrives as a space.
    q = dict(QUERY, launch_datetime="2026-05-01T20:00:00 01:00")
    assert parse_request(q)["launch_datetime"] == parse_time(T0)
    # The SondeHub fork clips rates below 0.2 m/s (chasemapper asks 0.1 m/s).
    assert parse_request(QUERY | {"ascent_rate": "0.1"})["ascent_rate"] == 0.2
    # A launch in flight up to 60 km.
    assert parse_request(QUERY | {"launch_altitude": "45000", "burst_altitude": "45000.05"})
    cases = {
        "launch_latitude": ("-91", "Invalid value for parameter 'launch_latitude': -91."),
        "launch_longitude": ("-77", "Invalid value for parameter 'launch_longitude': -77."),
        "ascent_rate": ("fast", "Unable to parse parameter 'ascent_rate': fast."),
        "descent_rate": ("0", "Invalid value for parameter 'descent_rate': 0."),
        "burst_altitude": ("-5", "Invalid value for parameter 'burst_altitude': -5."),
        "launch_altitude": ("60001", "Invalid value for parameter 'launch_altitude': 60001."),
        "format": ("pdf", "Invalid value for parameter 'format': pdf."),
        "launch_datetime": (
            "2026-05-01",
            "Unable to parse parameter 'launch_datetime': 2026-05-01.",
        ),
    }
    for key, (value, message) in cases.items():
        with pytest.raises(APIError) as err:
            parse_request(dict(QUERY, **{key: value}))
        assert (err.value.status, err.value.description) == (400, message)
    with pytest.raises(APIError, match="'burst_altitude': 30000"):  # burst above launch
        parse_request(QUERY | {"launch_altitude": "30000"})
    with pytest.raises(APIError, match="Parameter 'descent_rate' not provided in request."):
        parse_request({k: v for k, v in QUERY.items() if k != "descent_rate"})
    with pytest.raises(APIError, match="Unknown profile 'hover_profile'."):
        parse_request(dict(QUERY, profile="hover_profile"))
    with pytest.raises(APIError, match="Invalid value for parameter 'members': 0."):
        parse_request(dict(QUERY, members="0"))
    # Arabic-Indic and fullwidth digits are not numbers here (float() would take them).
    for digits in ("\u0663\u0668", "\uff13\uff18"):
        with pytest.raises(APIError, match="Unable to parse parameter 'launch_latitude'"):
            parse_request(dict(QUERY, launch_latitude=digits))


# --- predictions against Tawhiri ---------------------------------------------------------


def test_query_errors_are_input_errors_of_the_table():
    """The query is read through the input table: a bad parameter is a
    ParameterError (an InputError of that input, with the table's range), which the API
    writes in Tawhiri's words under the parameter's API name."""
    from habjax.inputs import InputError
    from habjax.server_tawhiri import ParameterError, _param, input_error

    with pytest.raises(InputError) as info:
        _param(QUERY | {"launch_latitude": "91"}, "launch_latitude")
    err = info.value
    assert isinstance(err, ParameterError) and err.field == "launch_latitude"
    assert "-90.0 to 90.0 degrees" in str(err)
    api = input_error(err)
    assert (api.status, api.field) == (400, "launch_latitude")
    assert api.description == "Invalid value for parameter 'launch_latitude': 91."
    with pytest.raises(ParameterError, match="unable to parse"):
        _param(QUERY | {"stop_datetime": "tomorrow"}, "stop_datetime")
    with pytest.raises(APIError, match="Parameter 'descent_rate' not provided in request."):
        parse_request({k: v for k, v in QUERY.items() if k != "descent_rate"})


@pytest.mark.parametrize("name", list(CASES))
def test_request_shapes_land_where_tawhiri_lands(server, tawhiri, name):
    """Each client request shape lands on the ground at 0 m (no terrain), within 1 km or
    1 % of the ground range of Tawhiri 0.2.0's landing on the same winds."""
    client, _, _ = server
    q = CASES[name]
    r = client.get("/api/v1/", params=q)
    assert r.status_code == 200, r.text
    doc = r.json()
    assert set(doc) >= {"request", "prediction", "metadata", "warnings", "ground"}
    assert doc["warnings"] == {}
    first, second = doc["prediction"]
    assert first["stage"] == "ascent"
    assert second["stage"] == ("float" if "float" in name else "descent")
    assert first["trajectory"][-1] == second["trajectory"][0]
    start = first["trajectory"][0]
    assert start["altitude"] == pytest.approx(float(q.get("launch_altitude", 0.0)))
    end = second["trajectory"][-1]
    tw = tawhiri[name].landing
    tw_lon = tw["longitude"] % 360.0
    rng = _great_circle_m(
        float(q["launch_latitude"]), float(q["launch_longitude"]), tw["latitude"], tw_lon
    )
    miss = _great_circle_m(end["latitude"], end["longitude"], tw["latitude"], tw_lon)
    assert miss < max(1000.0, 0.01 * rng), (name, miss, rng)
    if "float" in name:
        assert end["datetime"] == q["stop_datetime"]
        assert end["altitude"] == pytest.approx(25000.0, abs=1e-2)
    else:
        assert doc["ground"]["altitude"] == 0.0 and doc["ground"]["reached"]
        assert end["altitude"] == pytest.approx(0.0, abs=1e-3)
        t_end = parse_time(end["datetime"])
        assert abs(t_end - tw["time_s"]) < max(60.0, 0.01 * (tw["time_s"] - parse_time(T0)))
    if name.startswith(("descent", "sondehub", "chasemapper")):
        assert len(first["trajectory"]) == 2  # burst (= start of the descent) at once
        assert first["trajectory"][1]["altitude"] - start["altitude"] <= 1.0 + 1e-3


def test_launch_outside_the_winds_gets_tawhiri_error_json(server):
    client, _, _ = server
    for change, text in (
        ({"launch_datetime": "2026-07-01T00:00:00Z"}, "outside the wind data's time range"),
        ({"launch_latitude": "10"}, "latitude 28 to 48"),
    ):
        r = client.get("/api/v1/", params=QUERY | change)
        assert r.status_code == 400
        doc = r.json()
        assert set(doc) == {"error", "metadata"}
        assert doc["error"]["type"] == "RequestException"
        assert doc["error"]["description"].startswith(
            f"Invalid value for parameter '{next(iter(change))}'"
        )
        assert text in doc["error"]["description"]
    r = client.get("/api/v1/", params=QUERY | {"dataset": "2026-04-30T00:00:00Z"})
    assert r.status_code == 404 and r.json()["error"]["type"] == "InvalidDatasetException"
    r = client.get("/api/v1/", params={k: v for k, v in QUERY.items() if k != "launch_datetime"})
    assert r.json()["error"]["description"] == (
        "Parameter 'launch_datetime' not provided in request."
    )


def test_flight_leaving_the_winds_is_flagged_and_cut(server, winds):
    """A launch by the east edge drifts out of the wind data: the response says so in
    ``warnings`` and the trajectory ends at its last point inside (no invented landing)."""
    client, _, _ = server
    doc = client.get("/api/v1/", params=QUERY | {"launch_longitude": "293.5"}).json()
    assert "left_wind_data" in doc["warnings"], doc["warnings"]
    end = doc["prediction"][-1]["trajectory"][-1]
    assert end["longitude"] <= 294.0 + 1e-6 and end["altitude"] > 0.0
    assert not doc["ground"]["reached"]


def test_float_above_the_winds_warns_altitude_too_high(server, winds):
    client, _, _ = server
    q = CASES["float_1day"] | {"float_altitude": "59000", "stop_datetime": "2026-05-01T23:00:00Z"}
    doc = client.get("/api/v1/", params=q).json()
    top = doc["warnings"]["altitude_too_high"]
    assert top["count"] > 0 and "above the max forecast wind" in top["description"]


def test_reverse_profile_estimates_the_launch(server):
    """The fork's reverse profile: back in time at the ascent rate to the ground. The
    estimate carries the launch time (the request time minus altitude / rate), and a
    forward ascent from it returns to the given point."""
    client, _, _ = server
    q = {
        "launch_latitude": "38.0",
        "launch_longitude": "283.0",
        "launch_datetime": "2026-05-01T21:00:00Z",
        "launch_altitude": "20000",
        "ascent_rate": "5",
        "profile": "reverse_profile",
    }
    doc = client.get("/api/v1/", params=q).json()
    est = doc["launch_estimate"]
    assert est["altitude"] == 0.0
    assert parse_time(est["datetime"]) == pytest.approx(parse_time(q["launch_datetime"]) - 4000.0)
    assert doc["prediction"][-1]["trajectory"][-1]["latitude"] == est["latitude"]
    fwd = QUERY | {
        "launch_latitude": str(est["latitude"]),
        "launch_longitude": str(est["longitude"]),
        "launch_datetime": est["datetime"],
        "burst_altitude": "20000",
    }
    top = client.get("/api/v1/", params=fwd).json()["prediction"][0]["trajectory"][-1]
    assert top["datetime"] == q["launch_datetime"]
    miss = _great_circle_m(top["latitude"], top["longitude"], 38.0, 283.0)
    assert miss < 200.0, miss


def test_csv_and_kml_in_the_forks_layout(server):
    client, _, _ = server
    doc = client.get("/api/v1/", params=QUERY).json()
    points = [p for s in doc["prediction"] for p in s["trajectory"]]
    r = client.get("/api/v1/", params=QUERY | {"format": "csv"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    name = "20260501-190000Z_38.0000_283.0000_standard_profile_2026050118Z"
    assert r.headers["content-disposition"] == f'attachment; filename="{name}.csv"'
    lines = r.text.splitlines()
    assert lines[0] == "datetime,latitude,longitude,altitude" and len(lines) == len(points) + 1
    t, lat, lon, alt = lines[-1].split(",")
    land = points[-1]
    assert t == land["datetime"] and float(lat) == pytest.approx(land["latitude"], abs=1e-5)
    assert float(lon) == pytest.approx(land["longitude"] - 360.0, abs=1e-5)
    assert float(alt) == pytest.approx(0.0, abs=0.05)
    r = client.get("/api/v1/", params=QUERY | {"format": "kml"})
    assert r.headers["content-disposition"] == f'attachment; filename="{name}.kml"'
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    root = ET.fromstring(r.content)
    marks = root.findall(".//k:Placemark", ns)
    assert [m.find("k:name", ns).text for m in marks] == [
        "Flight path",
        "Balloon Launch",
        "Balloon Burst",
        "Balloon Landing",
    ]
    coords = marks[0].find(".//k:coordinates", ns).text.split()
    assert len(coords) == len(points)
    lon_k, lat_k, alt_k = (float(x) for x in coords[-1].split(","))
    assert (lat_k, alt_k) == (pytest.approx(land["latitude"], abs=1e-5), 0.0)


def test_batch_endpoint_matches_single_requests(server):
    client, _, _ = server
    items = [CASES["ground"], CASES["descent_15km"], {"launch_latitude": "1"}, CASES["float_1day"]]
    r = client.post("/api/v1/batch", json=items * 10)
    assert r.status_code == 200
    docs = r.json()
    assert len(docs) == 40
    assert docs[2]["error"]["type"] == "RequestException"
    single = client.get("/api/v1/", params=CASES["descent_15km"]).json()
    assert docs[5]["prediction"] == single["prediction"]
    assert docs[3]["request"]["profile"] == "float_profile"
    for bad, text in (("[1", "not JSON"), ('{"a": 1}', "JSON list")):
        r = client.post("/api/v1/batch", content=bad)
        assert r.status_code == 400 and text in r.json()["error"]["description"]


def test_ruaumoko_datasetcheck_and_docs(server):
    client, _, _ = server
    doc = client.get("/api/ruaumoko/", params={"latitude": "38", "longitude": "283"}).json()
    assert doc["altitude"] == 0.0 and doc["request"]["latitude"] == 38.0  # no terrain: 0 m
    r = client.get("/api/ruaumoko/", params={"latitude": "95", "longitude": "283"})
    assert r.status_code == 400
    assert client.get("/api/datasetcheck").json()["request"]["dataset"] == "2026-05-01T18:00:00Z"
    for path in ("/docs", "/redoc", "/openapi.json"):
        assert client.get(path).status_code == 404


def test_no_compilation_after_warm_up(server):
    """Every request shape runs on the programs compiled at start-up: floats with their
    own stop times, launches at any altitude, reverse, batches of any size."""
    import jax

    client, srv, _ = server
    assert client.get("/api/v1/", params=QUERY).status_code == 200
    before = srv.engine.compiles
    assert before == 3  # chunk (the start inside) x (standard, float), reverse; one size
    compiles: list[str] = []

    def listen(event: str, duration: float, **kw: object) -> None:
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(event)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        for k in range(3):
            q = CASES["float_1day"] | {"stop_datetime": f"2026-05-02T0{k + 1}:17:00Z"}
            assert client.get("/api/v1/", params=q).status_code == 200
        for alt in ("3000", "33000"):
            q = QUERY | {"launch_altitude": alt, "burst_altitude": f"{float(alt) + 0.05}"}
            assert client.get("/api/v1/", params=q | {"format": "csv"}).status_code == 200
        q = QUERY | {"profile": "reverse_profile", "launch_altitude": "9000"}
        assert client.get("/api/v1/", params=q).status_code == 200
        for n in (1, 33, 70):
            assert client.post("/api/v1/batch", json=[QUERY] * n).status_code == 200
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert compiles == [] and srv.engine.compiles == before


# --- limits --------------------------------------------------------------------------


def test_queue_bound_and_time_budget_answer_503(server):
    client, srv, _ = server
    assert srv.batcher is not None
    old_pending, old_budget = srv.batcher.max_pending, srv.limits.request_timeout_s
    try:
        srv.batcher.max_pending = 5
        r = client.post("/api/v1/batch", json=[QUERY] * 6)
        assert r.status_code == 503 and r.headers["retry-after"] == "1"
        assert r.json()["error"]["type"] == "ServerBusyException"
        srv.batcher.max_pending = old_pending
        srv.limits.request_timeout_s = 1e-4
        r = client.get("/api/v1/", params=QUERY)
        assert r.status_code == 503 and r.json()["error"]["type"] == "TimeoutException"
    finally:
        srv.batcher.max_pending = old_pending
        srv.limits.request_timeout_s = old_budget
    assert client.get("/api/v1/", params=QUERY).status_code == 200  # recovered


def test_ensemble_work_is_capped(server):
    client, srv, _ = server
    n = srv.limits.max_members + 1
    r = client.get("/api/v1/", params=QUERY | {"members": str(n)})
    assert r.status_code == 400
    assert r.json()["error"]["description"] == f"Invalid value for parameter 'members': {n}."
    r = client.post("/api/v1/batch", json=[QUERY] * (srv.limits.max_batch_items + 1))
    assert r.status_code == 400 and "Too many requests" in r.json()["error"]["description"]
    big = b"[" + b" " * (srv.limits.max_body_bytes + 1) + b"]"
    assert client.post("/api/v1/batch", content=big).status_code == 413


def test_idle_and_half_sent_connections_are_closed(server):
    """A connection that sends nothing, or a request head that never ends, is closed
    after the idle timeout (uvicorn alone held them for ever)."""
    _, _, srv = server
    socks = []
    for payload in (b"", b"GET /api/v1/ HTTP/1.1\r\nHost: x\r\n"):
        s = socket.create_connection((srv.host, srv.port), timeout=10)
        s.sendall(payload)
        socks.append(s)
    t0 = time.monotonic()
    for s in socks:
        assert s.recv(1024) == b""  # closed by the server
        s.close()
    assert time.monotonic() - t0 < IDLE_S + 8.0  # closed, not held (slack for a loaded CI)


def test_ensemble_extension(server):
    client, _, _ = server
    doc = client.get("/api/v1/", params=QUERY | {"members": "64", "seed": "3"}).json()
    assert "error" not in doc, doc
    assert set(doc) >= {"request", "prediction", "metadata", "ensemble", "warnings"}
    feats = doc["ensemble"]["features"]
    mean = next(f for f in feats if f["properties"]["kind"] == "landing_mean")
    assert mean["properties"]["members"] == 64
    assert doc["request"]["members"] == 64 and doc["request"]["seed"] == 3


def test_serve_command_wiring(monkeypatch, capsys):
    """``habjax serve`` loads the winds once, applies --tawhiri-compat and the limits and
    hands the app to uvicorn (replaced here by a recorder)."""
    from habjax import cli, server

    sounding = require_path(SHARED_DATA / "winds" / "soundings" / "wyoming_OUN_2023-05-22_12Z.csv")
    calls: list[tuple] = []
    monkeypatch.setattr(server, "serve", lambda settings, **kw: calls.append((settings, kw)))
    argv = ["serve", "--port", "8123", "--winds", str(sounding), "--tawhiri-compat"]
    rc = cli.main(argv + ["--max-pending", "7", "--idle-timeout", "3"])
    assert rc == 0
    (settings, kw) = calls[0]
    assert kw["port"] == 8123 and kw["host"] == "127.0.0.1" and kw["workers"] == 1
    assert settings["limits"]["max_pending"] == 7 and settings["limits"]["idle_timeout_s"] == 3
    assert settings["xla_threads"] == 1  # one XLA thread per kernel (habjax.server_xla)
    srv = kw["app"].state.server
    assert srv.config == {"earth_model": "sphere", "density_model": "tawhiri"}
    assert srv.winds.describe().startswith("sounding wyoming_OUN_2023-05-22_12Z")
    assert cli.main(["serve", "--port", "70000"]) == 2 and "--port" in capsys.readouterr().err
    assert cli.main(["serve", "--workers", "0"]) == 2 and "--workers" in capsys.readouterr().err
    bad = cli.main(["serve", "--xla-threads", "-1"])
    assert bad == 2 and "--xla-threads" in capsys.readouterr().err


def test_terrain_is_the_ground(winds):
    """With terrain configured, flights land on it (Tawhiri lands on its elevation data),
    an omitted launch altitude is the terrain height, and /api/ruaumoko/ reports it. A
    600 m plateau, so Tawhiri 0.2.0 on flat ground at 600 m is the reference."""
    pytest.importorskip("tawhiri", reason="Tawhiri 0.2.0 not installed (see README install)")
    import numpy as np
    import tawhiri_reference as tr

    from habjax.terrain import terrain_from_grid

    lat = np.arange(28.0, 48.01, 0.5)
    lon = np.arange(274.0, 294.01, 0.5)
    plateau = terrain_from_grid(lat, lon, np.full((lat.size, lon.size), 600.0), name="plateau")
    app = create_app(winds, batch_sizes=(8,), terrain=plateau)
    q = CASES["descent_15km"]
    with ServerThread(app, timeout_s=300.0) as srv, httpx.Client(base_url=srv.url) as client:
        doc = client.get("/api/ruaumoko/", params={"latitude": "38", "longitude": "283"}).json()
        assert doc["altitude"] == pytest.approx(600.0)
        first = client.get("/api/v1/", params=QUERY).json()["prediction"][0]["trajectory"][0]
        assert first["altitude"] == pytest.approx(600.0)  # omitted launch_altitude
        doc = client.get("/api/v1/", params=q).json()
        bad = client.get("/api/v1/", params=q | {"ground_altitude": "10"})
        assert bad.status_code == 400
    assert doc["ground"]["model"] == "terrain" and doc["ground"]["reached"]
    assert doc["ground"]["outside_terrain"] is False  # landed on the plateau, not a fallback
    end = doc["prediction"][-1]["trajectory"][-1]
    assert end["altitude"] == pytest.approx(600.0, abs=1.0)
    launch = {k: (v if "datetime" in k else float(v)) for k, v in q.items()}
    ref = tr.run_tawhiri(
        [launch], tr.convert_dat_to_tawhiri(GFS_DIR), repeats=1, ground_altitude_m=600.0
    )[0].landing
    rng = _great_circle_m(38.0, 283.0, ref["latitude"], ref["longitude"] % 360.0)
    miss = _great_circle_m(end["latitude"], end["longitude"], ref["latitude"], ref["longitude"])
    assert miss < max(1000.0, 0.01 * rng), (miss, rng)
