"""``vehicle=NAME`` on ``/api/v1/`` and per item of ``/api/v1/batch``, over real HTTP on
loopback: a name ``habjax serve --vehicle NAME=FILE`` registered flies the learned
vehicle's physics (the same flight as ``habjax.predict(..., vehicle=)``); an unknown
name, or a parameter the vehicle sets, is Tawhiri's 400 naming the parameter."""

from __future__ import annotations

import httpx
import jax
import numpy as np
import pytest
from conftest import TAWHIRI_QUERY
from test_learned_predict import _vehicle

from habjax.geodesy import great_circle_m
from habjax.prediction import Flight, Launch, predict
from habjax.server import ServerThread, create_app

jax.config.update("jax_enable_x64", True)

T0 = "2026-05-01T18:00:00Z"
QUERY = {
    "launch_latitude": "52.2",
    "launch_longitude": "0.1",
    "launch_altitude": "50",
    "launch_datetime": T0,
    "vehicle": "rig",
    "balloon": "h1200",
    "neck_lift": "2.6",
    "payload_mass": "1.3",
}


@pytest.fixture(scope="module")
def server():
    """``habjax serve`` on the embedded winds with the vehicle ``rig`` registered (as
    ``--vehicle rig=FILE`` does: the same LearnedVehicle)."""
    app = create_app(vehicles={"rig": _vehicle()})
    with ServerThread(app, timeout_s=300) as srv:
        yield srv


def _landing(doc: dict) -> tuple[float, float, float]:
    p = doc["prediction"][-1]["trajectory"][-1]
    return p["latitude"], (p["longitude"] + 180.0) % 360.0 - 180.0, p["altitude"]


def _reference(vehicle: object) -> tuple[float, float]:
    launch = Launch(52.2, 0.1, 50.0, T0)
    flight = Flight(
        profile="physics",
        balloon="h1200",
        neck_lift_kg=2.6,
        payload_mass_kg=1.3,
        ground_altitude_m=0.0,  # the server's ground without terrain
    )
    land = predict(launch, flight, vehicle=vehicle).landing
    assert land is not None
    return land["latitude"], land["longitude"]


def test_vehicle_name_flies_the_learned_physics(server) -> None:
    """The served flight is the vehicle's (``habjax.predict(vehicle=)`` on the same
    winds, to 1 m), names it in ``metadata.vehicle``, lands at 0 m, and is not the
    catalogue balloon's flight."""
    r = httpx.get(server.url + "/api/v1/", params=QUERY, timeout=300)
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["metadata"]["vehicle"]["name"] == "test-rig"
    assert doc["request"]["vehicle"] == "rig"
    lat, lon, alt = _landing(doc)
    assert alt == pytest.approx(0.0, abs=1e-6)
    want = _reference(_vehicle())
    assert great_circle_m(lat, lon, *want) < 1.0
    catalogue = _reference(None)
    assert great_circle_m(lat, lon, *catalogue) > 100.0  # the vehicle changed the flight


def test_unknown_vehicle_is_a_400_naming_the_allowed(server) -> None:
    r = httpx.get(server.url + "/api/v1/", params=QUERY | {"vehicle": "nope"}, timeout=60)
    assert r.status_code == 400
    err = r.json()["error"]
    assert err["type"] == "RequestException"
    assert "'vehicle'" in err["description"] and "nope" in err["description"]
    assert "allowed: rig" in err["description"]


@pytest.mark.parametrize(
    ("extra", "name"),
    [
        ({"burst_altitude": "30000"}, "burst_altitude"),
        ({"descent_rate": "5"}, "descent_rate"),
        ({"profile": "float_profile"}, "vehicle"),
        ({"balloon": "nosuch"}, "balloon"),
        ({"payload_mass": "-1"}, "payload_mass"),
    ],
)
def test_what_the_vehicle_sets_is_refused(server, extra: dict, name: str) -> None:
    """A parameter the vehicle sets (burst, descent), another profile, a bad balloon or
    payload: 400 naming the parameter, never silently ignored."""
    r = httpx.get(server.url + "/api/v1/", params=QUERY | extra, timeout=60)
    assert r.status_code == 400, r.text
    assert f"'{name}'" in r.json()["error"]["description"]


def test_batch_items_pick_their_vehicle(server) -> None:
    """Per item of ``POST /api/v1/batch``: a vehicle item flies the vehicle (the same
    landing as ``/api/v1/``), a plain item the batched constant-rate flight, an unknown
    vehicle is that item's error; the order is kept."""
    items = [QUERY, TAWHIRI_QUERY, QUERY | {"vehicle": "nope"}]
    r = httpx.post(server.url + "/api/v1/batch", json=items, timeout=300)
    assert r.status_code == 200, r.text
    veh, plain, bad = r.json()
    assert veh["metadata"]["vehicle"]["name"] == "test-rig"
    single = httpx.get(server.url + "/api/v1/", params=QUERY, timeout=300).json()
    np.testing.assert_allclose(_landing(veh), _landing(single), atol=1e-9)
    assert "vehicle" not in plain["metadata"] and plain["prediction"][0]["stage"] == "ascent"
    assert "'vehicle'" in bad["error"]["description"]
