"""The page's winds cycles: ``habjax serve --winds gfs`` with two cycles in its forecast
cache offers both in the form; a prediction on the older one names that cycle and its
age and equals the Python API on that cycle's winds.

Real parts: the loopback bucket of :mod:`tests.forecast_server` (the real GRIB2 files of
``../shared/data/winds/gfs-grib2`` as the cycles they are), the real fetch into a
temporary cache, a real uvicorn server on 127.0.0.1."""

from __future__ import annotations

import time
from datetime import UTC, datetime
from pathlib import Path

import httpx
import pytest

from habjax.prediction import Flight, Launch, predict
from habjax.server import ServerThread, create_app
from habjax.winds.forecast import WindsProvider, load_fetched, resolve_forecast
from tests.forecast_server import gfs_bucket

CYCLE_A = "2011-01-10T12:00:00Z"  # +120 h valid 2011-01-15 12Z (the older cycle)
CYCLE_B = "2011-10-08T00:00:00Z"  # +72 h valid 2011-10-11 00Z (the newest: in use)
BBOX = (30.0, 50.0, -115.0, -95.0)
FORM = {
    "launch_latitude": "40",
    "launch_longitude": "-105",
    "launch_datetime": "2011-01-15T12:00:00Z",
    "ascent_rate": "5",
    "burst_altitude": "20000",
    "descent_rate": "6",
    "members": "8",
}


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("web-cycles")
    mp = pytest.MonkeyPatch()
    try:
        with gfs_bucket(tmp / "www", mp, bound=True):
            # Both cycles into the cache: A as it was current in January, then B.
            jan = datetime(2011, 1, 15, 12, tzinfo=UTC)
            older = resolve_forecast(
                "gfs", jan.timestamp(), jan.timestamp(), bbox=BBOX, now=jan, max_back_cycles=24
            )
            now = datetime(2011, 10, 11, 0, tzinfo=UTC)
            provider = WindsProvider(
                "gfs", horizon_h=0.0, bbox=BBOX, now=lambda: now, max_back_cycles=24
            )
            app = create_app(winds_provider=provider, batch_sizes=(8,))
            with ServerThread(app, timeout_s=300.0) as srv:
                with httpx.Client(base_url=srv.url, timeout=300.0) as client:
                    yield client, older
    finally:
        mp.undo()


def wait(client: httpx.Client, started: httpx.Response) -> dict:
    assert started.status_code == 202, started.text
    deadline = time.monotonic() + 300.0
    while time.monotonic() < deadline:
        doc = client.get(started.json()["status_url"]).json()
        if doc["state"] in ("done", "error"):
            return doc
        time.sleep(0.1)
    raise AssertionError("job did not finish")


def test_form_offers_every_cached_cycle(served):
    client, _ = served
    table = {f["name"]: f for f in client.get("/web/api/inputs").json()["inputs"]}
    ds = table["dataset"]
    assert [c["value"] for c in ds["choices"]] == [CYCLE_B, CYCLE_A]
    assert ds["default"] == CYCLE_B and "(in use)" in ds["choices"][0]["label"]
    assert "2011-01-10 12Z" in ds["choices"][1]["label"]
    info = client.get("/web/api/info").json()
    assert info["winds"]["cycle"] == CYCLE_B and info["winds"]["current"] is True
    cycles = {c["value"]: c for c in info["cycles"]}
    # one forecast hour each: winds held in time (no time range), as they load
    assert cycles[CYCLE_A]["time_range"] is None and cycles[CYCLE_B]["time_range"] is None
    assert cycles[CYCLE_A]["age_s"] > cycles[CYCLE_B]["age_s"] > 365 * 86400


def test_prediction_on_an_older_cycle_names_it(served):
    client, older = served
    doc = wait(client, client.post("/web/api/predict", json=FORM | {"dataset": CYCLE_A}))
    assert doc["state"] == "done", doc
    res = doc["result"]
    assert res["winds"]["cycle"] == CYCLE_A and res["winds"]["current"] is False
    assert res["winds"]["source"].startswith("GFS 0.25 deg cycle 2011-01-10 12Z")
    assert res["winds"]["age_s"] > 365 * 86400
    # The flight is the Python API's on that cycle's winds (same files, same region).
    winds = load_fetched("gfs-0p25", older.cycle, [Path(f) for f in older.files], bbox=BBOX)
    ref = predict(
        Launch(40.0, -105.0, 0.0, FORM["launch_datetime"]),
        Flight(burst_altitude_m=20000.0, descent_rate_m_s=6.0, ground_altitude_m=0.0),
        winds,
        dt_s=60.0,
    ).landing
    assert res["landing"]["latitude"] == pytest.approx(ref["latitude"], abs=1e-9)
    assert res["landing"]["longitude"] == pytest.approx(ref["longitude"], abs=1e-9)


def test_latest_is_the_cycle_in_use_and_unknown_cycles_name_the_field(served):
    client, _ = served
    a = wait(client, client.post("/web/api/predict", json=FORM | {"dataset": CYCLE_A}))
    b = wait(client, client.post("/web/api/predict", json=FORM))  # dataset: latest
    assert b["state"] == "done", b
    assert b["result"]["winds"]["cycle"] == CYCLE_B and b["result"]["winds"]["current"]
    la, lb = a["result"]["landing"], b["result"]["landing"]
    assert abs(la["latitude"] - lb["latitude"]) + abs(la["longitude"] - lb["longitude"]) > 0.01
    r = client.post("/web/api/predict", json=FORM | {"dataset": "2011-05-01T00:00:00Z"})
    assert r.status_code == 404
    err = r.json()["error"]
    assert err["field"] == "dataset" and err["type"] == "InvalidDatasetException"
    assert CYCLE_A in err["description"] and CYCLE_B in err["description"]
