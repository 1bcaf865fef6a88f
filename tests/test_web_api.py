"""The launch-planning page's JSON endpoints (``habjax.web``) over real HTTP on loopback,
with the real GFS winds: inputs, jobs with progress, field errors, sweep, downloads."""

from __future__ import annotations

import csv
import io
import os
import time
import xml.etree.ElementTree as ET

import httpx
import numpy as np
import pytest
from test_formats import GFS_LAUNCH, GFS_TIME, MEMBERS, gfs_winds, validate_geojson

from habjax.prediction import Flight, Launch, parse_time, predict
from habjax.server import ServerThread, create_app
from habjax.web.jobs import JobError, JobRegistry
from habjax.web.routes import DEFAULT_TILE_URL, tile_settings

FORM = {
    "launch_latitude": str(GFS_LAUNCH[0]),
    "launch_longitude": str(GFS_LAUNCH[1]),  # east-negative, as a map click gives it
    "launch_datetime": GFS_TIME,
    "ascent_rate": "5",
    "burst_altitude": "30000",
    "descent_rate": "5",
    "members": str(MEMBERS),
}


@pytest.fixture(scope="module")
def web():
    winds = gfs_winds()
    with ServerThread(create_app(winds), timeout_s=300.0) as srv:
        with httpx.Client(base_url=srv.url, timeout=120.0) as client:
            yield client, winds


def wait(client: httpx.Client, started: httpx.Response, timeout_s: float = 300.0) -> dict:
    """Poll a job until it ends; progress must never go backwards within a stage."""
    assert started.status_code == 202, started.text
    url = started.json()["status_url"]
    deadline = time.monotonic() + timeout_s
    last: tuple[str, int] = ("", -1)
    while time.monotonic() < deadline:
        doc = client.get(url).json()
        p = doc["progress"]
        assert 0 <= p["done"] <= p["total"]
        if p["stage"] == last[0]:
            assert p["done"] >= last[1]
        last = (p["stage"], p["done"])
        if doc["state"] in ("done", "error"):
            return doc
        time.sleep(0.1)
    raise AssertionError(f"job {url} did not finish in {timeout_s} s")


def test_info_exposes_the_winds_time_range(web):
    client, winds = web
    doc = client.get("/web/api/info").json()
    tr = winds.time_range_posix_s
    assert doc["winds"]["time_range_posix_s"] == pytest.approx(list(tr))
    assert doc["winds"]["time_range"][0] == "2026-05-01T18:00:00Z"
    assert doc["winds"]["cycle"] == "2026-05-01T18:00:00Z"
    assert doc["winds"]["age_s"] > 0
    d = doc["winds"]["domain"]
    assert d["south"] <= GFS_LAUNCH[0] <= d["north"] and d["west"] <= GFS_LAUNCH[1] <= d["east"]
    assert doc["water_probability"] is True and doc["coastline"]
    coast = client.get(doc["coastline"])
    assert coast.headers["content-type"].startswith("application/geo+json")
    (feat,) = coast.json()["features"]
    lines = feat["geometry"]["coordinates"]
    assert feat["geometry"]["type"] == "MultiLineString" and len(lines) > 10
    pts = [p for line in lines for p in line]
    assert all(d["west"] - 2.1 <= x <= d["east"] + 2.1 for x, _ in pts)
    assert all(d["south"] - 2.1 <= y <= d["north"] + 2.1 for _, y in pts)


def test_inputs_table_defaults_are_valid(web):
    """The form built from the table, left at its defaults, is a valid request."""
    client, _ = web
    table = client.get("/web/api/inputs").json()["inputs"]
    names = {f["name"] for f in table}
    assert names >= {"launch_latitude", "launch_longitude", "launch_datetime", "profile"}
    assert names >= {"ascent_rate", "burst_altitude", "descent_rate", "members", "dataset"}
    for f in table:
        if f["kind"] == "number":
            assert f["min"] <= f["default"] <= f["max"], f["name"]
    # no vehicle registered (habjax serve without --vehicle): only the default, none
    (veh,) = [f for f in table if f["name"] == "vehicle"]
    assert [c["value"] for c in veh["choices"]] == [""] and veh["default"] == ""
    defaults = {f["name"]: f["default"] for f in table} | {"members": MEMBERS}
    doc = wait(client, client.post("/web/api/predict", json=defaults))
    assert doc["state"] == "done", doc


def test_prediction_job_matches_the_tawhiri_api(web):
    client, winds = web
    started = client.post("/web/api/predict", json=FORM)
    doc = wait(client, started)
    assert doc["state"] == "done", doc
    res = doc["result"]
    assert doc["progress"]["total"] >= 1
    # The landing the page shows is the API's deterministic landing.
    ref = predict(Launch(GFS_LAUNCH[0], GFS_LAUNCH[1], 0.0, GFS_TIME), Flight(), winds).landing
    assert res["landing"]["latitude"] == pytest.approx(ref["latitude"], abs=1e-9)
    assert res["landing"]["longitude"] == pytest.approx(ref["longitude"], abs=1e-9)
    q = {k: v for k, v in FORM.items() if k != "members"}
    q["launch_longitude"] = str(GFS_LAUNCH[1] % 360.0)
    tw = client.get("/api/v1/", params=q).json()
    land = tw["prediction"][-1]["trajectory"][-1]
    # The API flies it in its batched program: the same flight to ~0.1 mm.
    assert res["landing"]["latitude"] == pytest.approx(land["latitude"], abs=1e-7)
    assert res["landing"]["longitude"] % 360.0 == pytest.approx(land["longitude"], abs=1e-7)
    assert [s["stage"] for s in res["stages"]] == ["ascent", "descent"]
    assert res["stages"][0]["points"][-1] == res["stages"][1]["points"][0]  # the burst
    assert res["burst"]["altitude"] == pytest.approx(30000.0, abs=1.0)
    ens = res["ensemble"]
    assert ens["members"] == MEMBERS and ens["landed"] == MEMBERS
    assert 0 < ens["cep50_m"] < ens["cep90_m"]
    probs = sorted(
        f["properties"]["probability"]
        for f in ens["features"]
        if f["properties"]["kind"] == "contour"
    )
    assert probs == pytest.approx([0.5, 0.9, 0.99])
    assert {e["label"] for e in ens["ellipses"]} >= {"1sigma", "2sigma", "3sigma"}
    # Water-landing probability: the fraction of member landings on the ocean, checked
    # against global-land-mask itself on every member of the CSV download.
    from global_land_mask import globe

    rows = list(csv.DictReader(io.StringIO(client.get(res["downloads"]["csv"]).text)))
    lat = np.array([float(r["land_latitude"]) for r in rows])
    lon = np.array([float(r["land_longitude"]) for r in rows])
    lon = (lon + 180.0) % 360.0 - 180.0
    assert ens["water_probability"] == pytest.approx(np.mean(globe.is_ocean(lat, lon)), abs=1e-12)
    assert ens["water_probability"] > 0.9  # off the Delmarva coast, in the Atlantic
    assert res["winds"]["cycle"] == "2026-05-01T18:00:00Z"


def test_downloads_are_the_prediction(web):
    client, _ = web
    doc = wait(client, client.post("/web/api/predict", json=FORM))
    urls = doc["result"]["downloads"]
    g = client.get(urls["geojson"])
    assert g.status_code == 200 and g.headers["content-type"].startswith("application/geo+json")
    validate_geojson(g.json())
    kinds = {f["properties"]["kind"] for f in g.json()["features"]}
    assert kinds >= {"trajectory", "landing", "contour", "member_landings"}
    k = client.get(urls["kml"])
    assert "attachment" in k.headers["content-disposition"]
    ET.fromstring(k.content)  # well-formed KML
    rows = list(csv.reader(io.StringIO(client.get(urls["csv"]).text)))
    assert len(rows) == MEMBERS + 1
    assert client.get("/web/api/jobs/nope/prediction.kml").status_code == 404


@pytest.mark.parametrize(
    ("change", "field", "text"),
    [
        ({"launch_latitude": "95"}, "launch_latitude", "'launch_latitude': 95."),
        ({"ascent_rate": "fast"}, "ascent_rate", "Unable to parse parameter 'ascent_rate'"),
        (
            {"launch_datetime": "2026-07-01T00:00:00Z"},
            "launch_datetime",
            "outside the wind data's time range",
        ),
        ({"launch_latitude": "10"}, "launch_latitude", "latitude 28 to 48"),
        ({"members": "0"}, "members", "'members': 0."),
        ({"profile": "physics", "balloon": "zz9"}, "balloon", "'balloon': zz9"),
    ],
)
def test_errors_name_their_field(web, change, field, text):
    client, _ = web
    r = client.post("/web/api/predict", json=FORM | change)
    if r.status_code == 202:  # checked inside the job (needs the winds)
        doc = wait(client, r)
        assert doc["state"] == "error"
        err = doc["error"]
    else:
        assert r.status_code == 400
        err = r.json()["error"]
    assert err["type"] == "RequestException" and err["field"] == field
    assert text in err["description"]


def test_sweep_runs_every_hour(web):
    client, winds = web
    hours = 3
    started = client.post(
        "/web/api/sweep", json=FORM | {"sweep_hours": hours, "sweep_members": MEMBERS}
    )
    doc = wait(client, started)
    assert doc["state"] == "done", doc
    rows = doc["result"]["hours"]
    t0 = parse_time(GFS_TIME)
    assert [parse_time(r["launch_datetime"]) for r in rows] == [t0 + 3600.0 * h for h in range(3)]
    for h, row in enumerate(rows):
        assert row["landed"] == MEMBERS and row["contour90"], row
        ref = predict(
            Launch(GFS_LAUNCH[0], GFS_LAUNCH[1], 0.0, t0 + 3600.0 * h), Flight(), winds
        ).landing
        # (the sweep flies it in its batched program: the same flight to ~1 mm)
        assert row["landing"]["latitude"] == pytest.approx(ref["latitude"], abs=1e-7)
        assert row["landing"]["longitude"] == pytest.approx(ref["longitude"], abs=1e-7)
        assert row["water_probability"] is not None and 0 <= row["water_probability"] <= 1
    # The winds loaded end within 12 h of the launch: a 24 h sweep runs past them.
    assert winds.time_range_posix_s[1] < t0 + 23 * 3600.0
    r = client.post("/web/api/sweep", json=FORM | {"sweep_hours": 24})
    assert r.status_code == 400 and r.json()["error"]["field"] == "sweep_hours"
    assert "the winds end at" in r.json()["error"]["description"]
    # A sweep is one ensemble's budget: hours x members <= max_members.
    most = client.get("/web/api/info").json()["max_members"] // 3
    r = client.post("/web/api/sweep", json=FORM | {"sweep_hours": 3, "sweep_members": most + 1})
    assert r.status_code == 400 and r.json()["error"]["field"] == "sweep_members"
    assert f"1 to {most} for 3 h" in r.json()["error"]["description"]


def test_job_registry_refuses_past_its_bound_and_keeps_active_jobs():
    """At most ``max_active`` jobs queued or running; more is a 503, not a queue; expiry
    drops the oldest finished jobs only."""
    import threading

    gate = threading.Event()
    reg = JobRegistry(max_jobs=2, max_active=2)

    def blocked(job):
        job.report("ensemble", 0, 10)
        gate.wait(30)
        job.report("ensemble", 10, 10)
        return {"ok": True}, None

    a, b = reg.start("predict", blocked), reg.start("predict", blocked)
    with pytest.raises(JobError) as err:
        reg.start("predict", blocked)
    assert (err.value.status, err.value.type) == (503, "ServerBusyException")
    gate.set()
    for job in (a, b):
        while job.state != "done":
            time.sleep(0.01)
    assert a.status()["result"] == {"ok": True} and a.status()["progress"]["done"] == 10
    c = reg.start("predict", lambda job: ({}, None))
    while c.state != "done":
        time.sleep(0.01)
    d = reg.start("predict", lambda job: (_ for _ in ()).throw(ValueError("boom")))
    while d.state != "error":
        time.sleep(0.01)
    assert d.status()["error"]["type"] == "PredictionException"
    assert reg.get(a.id) is None and reg.get(d.id) is d  # oldest finished expired


def test_page_and_assets_are_served(web):
    client, _ = web
    page = client.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    for asset in ("leaflet/leaflet.js", "leaflet/leaflet.css", "app.js", "app.css"):
        r = client.get(f"/web/static/{asset}")
        assert r.status_code == 200 and len(r.content) > 100, asset
        assert f"/web/static/{asset}" in page.text or asset.startswith("leaflet/images")
    assert client.get("/web/static/../routes.py").status_code == 404
    info = client.get("/api/info").json()
    assert info["api"] == "/api/v1/"
    assert info["pid"] == os.getpid()  # the answering worker (bench_server waits for each)


@pytest.mark.parametrize(
    ("extra", "stages", "flight"),
    [
        (
            {"profile": "float_profile", "float_altitude": "20000"},
            ["ascent", "float"],
            Flight(
                profile="float",
                float_altitude_m=20000.0,
                stop_time="2026-05-01T23:00:00Z",
                ground_altitude_m=0.0,
            ),
        ),
        pytest.param(
            {"profile": "physics", "balloon": "k1200", "payload_mass": "1.5"},
            ["ascent", "descent"],
            Flight(profile="physics", balloon="k1200", payload_mass_kg=1.5, ground_altitude_m=0.0),
            marks=pytest.mark.slow,
        ),
    ],
)
def test_float_and_physics_profiles(web, extra, stages, flight):
    """The page's other profiles: the deterministic flight is the Python API's."""
    client, winds = web
    form = FORM | extra | {"members": "16", "stop_datetime": "2026-05-01T23:00:00Z"}
    doc = wait(client, client.post("/web/api/predict", json=form))
    assert doc["state"] == "done", doc
    res = doc["result"]
    assert [s["stage"] for s in res["stages"]] == stages
    launch = Launch(GFS_LAUNCH[0], GFS_LAUNCH[1], 0.0, GFS_TIME)
    ref = predict(launch, flight, winds, dt_s=None if flight.profile == "physics" else 60.0)
    assert res["landing"]["latitude"] == pytest.approx(ref.landing["latitude"], abs=1e-9)
    assert res["landing"]["longitude"] == pytest.approx(ref.landing["longitude"], abs=1e-9)
    if flight.profile == "physics":
        assert res["info"]["neck_lift_kg"] > 1.5 and res["burst"]["altitude"] > 20000.0
    assert res["ensemble"]["members"] == 16


def test_tile_url_is_a_setting(monkeypatch):
    monkeypatch.delenv("HABJAX_TILE_URL", raising=False)
    assert (
        tile_settings()["url"]
        == DEFAULT_TILE_URL
        == "https://tile.openstreetmap.org/{z}/{x}/{y}.png"
    )
    assert "OpenStreetMap" in tile_settings()["attribution"]
    monkeypatch.setenv("HABJAX_TILE_URL", "http://127.0.0.1:9/tiles/{z}/{x}/{y}.png")
    assert tile_settings() == {"url": "http://127.0.0.1:9/tiles/{z}/{x}/{y}.png", "attribution": ""}
    for off in ("none", "", "OFF"):
        monkeypatch.setenv("HABJAX_TILE_URL", off)
        assert tile_settings() is None
    assert tile_settings("http://127.0.0.1:9/{z}/{x}/{y}.png")["url"].startswith("http://127.0.0.1")
