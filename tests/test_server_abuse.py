"""The server's whole input space and its abuse, over real HTTP on loopback (issue 9).

Property tests (Hypothesis): random valid queries (every profile's parameters, launches on
the ground and in the air, flat ground or a ``ground_altitude``) get finite trajectories,
monotone times and an end at the ground height, or Tawhiri's ``left_wind_data`` warning;
random invalid values of every parameter get a 4xx with Tawhiri's error JSON naming the
parameter, never a 500, a traceback or a hang (each case under a time budget). Then raw
sockets: hundreds of connections that send nothing or half a request head are closed by
the server while it keeps answering."""

from __future__ import annotations

import math
import socket
import time
from datetime import UTC, datetime

import httpx
import pytest
from conftest import SHARED_DATA, require_path, time_budget
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from habjax.inputs import INPUTS
from habjax.server import ServerThread, create_app

GFS_DIR = SHARED_DATA / "winds" / "gfs-2026050118z"
T0 = datetime(2026, 5, 1, 18, tzinfo=UTC).timestamp()  # the GFS data: 18Z + 24 h
# The idle timeout [s]: long enough that a request answered among 200 idle connections
# is told from one queued behind them on a loaded 2-core CI machine (1.5 s was not).
IDLE_S = 5.0
VALID_BUDGET_S = 30  # one request on the warm server
INVALID_BUDGET_S = 5  # a refusal comes before any work
BASE = {
    "launch_latitude": "38.0",
    "launch_longitude": "283.0",
    "launch_datetime": "2026-05-01T19:00:00Z",
    "ascent_rate": "5",
    "burst_altitude": "30000",
    "descent_rate": "5",
}
SETTINGS = {"deadline": None, "suppress_health_check": [HealthCheck.function_scoped_fixture]}


@pytest.fixture(scope="module")
def server():
    from habjax.winds.source import load_wind_source

    app = create_app(load_wind_source(require_path(GFS_DIR)), batch_sizes=(32,))
    with ServerThread(app, timeout_s=300.0, idle_timeout_s=IDLE_S) as srv:
        # No pooled keep-alive: the server closes an idle connection after IDLE_S, and a
        # request racing that close is reset (seen in CI); each request dials afresh.
        no_pool = httpx.Limits(max_keepalive_connections=0)
        with httpx.Client(base_url=srv.url, timeout=60.0, limits=no_pool) as client:
            yield client, srv


def _iso(posix_s: float) -> str:
    return datetime.fromtimestamp(posix_s, UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _posix(text: str) -> float:
    return datetime.fromisoformat(text.replace("Z", "+00:00")).timestamp()


@st.composite
def valid_queries(draw: st.DrawFn) -> dict[str, str]:
    """A query inside the GFS data (lat 28-48 N, lon 274-294 E, 18Z + 24 h)."""
    q = {
        "launch_latitude": repr(draw(st.floats(30.0, 46.0))),
        "launch_longitude": repr(draw(st.floats(276.0, 292.0))),
        "launch_datetime": _iso(T0 + draw(st.integers(0, 18 * 3600))),
        "ascent_rate": repr(draw(st.floats(0.05, 12.0))),  # below 0.2: clipped (the fork)
    }
    alt = draw(st.one_of(st.none(), st.floats(0.0, 2000.0), st.floats(2000.0, 30000.0)))
    if alt is not None:
        q["launch_altitude"] = repr(alt)
    a = 0.0 if alt is None else alt
    if draw(st.booleans()):
        q["ground_altitude"] = repr(draw(st.floats(0.0, min(a, 1500.0))))
    profile = draw(st.sampled_from(["standard_profile", "float_profile"]))
    if profile == "float_profile":
        q["profile"] = profile
        q["float_altitude"] = repr(draw(st.floats(a + 100.0, 32000.0)))
        start = _posix(q["launch_datetime"])
        q["stop_datetime"] = _iso(start + draw(st.integers(600, 6 * 3600)))
    else:  # a ground launch, an ascent in flight, or descent-only (SondeHub's +0.05)
        burst = draw(st.one_of(st.just(a + 0.05), st.floats(a + 100.0, 35000.0)))
        q["burst_altitude"] = repr(burst)
        q["descent_rate"] = repr(draw(st.floats(2.0, 15.0)))
    if draw(st.booleans()):
        q["format"] = draw(st.sampled_from(["json", "csv", "kml"]))
    return q


@settings(max_examples=25, **SETTINGS)
@given(valid_queries())
def test_random_valid_queries_are_finite_and_honest(server, q: dict[str, str]):
    client, _ = server
    with time_budget(VALID_BUDGET_S):
        r = client.get("/api/v1/", params=q)
        if q.get("format", "json") != "json":  # the same flight in another layout
            assert r.status_code == 200 and r.text
            r = client.get("/api/v1/", params=q | {"format": "json"})
    assert r.status_code == 200, r.text[:300]
    doc = r.json()
    points = [p for stage in doc["prediction"] for p in stage["trajectory"]]
    times = [_posix(p["datetime"]) for p in points]
    assert all(b >= a for a, b in zip(times, times[1:], strict=False))  # monotone
    for p in points:
        assert all(math.isfinite(p[k]) for k in ("latitude", "longitude", "altitude"))
        assert -90.0 <= p["latitude"] <= 90.0 and 0.0 <= p["longitude"] < 360.0
    end = points[-1]
    warned = "left_wind_data" in doc["warnings"]
    if q.get("profile") == "float_profile":
        # Ends at the stop time, or (as Tawhiri) where the float is reached after it.
        reached = _posix(doc["prediction"][-1]["trajectory"][0]["datetime"])
        stop = max(_posix(q["stop_datetime"]), reached)
        assert warned or times[-1] == pytest.approx(stop, abs=1.0)
    else:  # landed at the ground height, or said why not
        ground = float(q.get("ground_altitude", 0.0))
        assert warned or end["altitude"] == pytest.approx(ground, abs=1.0), (end, doc["warnings"])
        assert warned or doc["ground"]["reached"] is True


def _bad(name: str) -> st.SearchStrategy[str]:
    """Values of ``name`` that Tawhiri's rules (or habjax's table) refuse."""
    inp = INPUTS[name]
    common = ["", "x", "nan", "inf", "-inf", "1e400", "0x10", "1,5", "\u0661\u0662", "\uff15\uff12"]
    out: list[st.SearchStrategy[str]] = [st.sampled_from(common)]
    if inp.kind == "time":
        out.append(st.sampled_from(["9999-12-31T23:59:59Z", "1800-01-01T00:00:00Z", "garbage"]))
        out.append(st.sampled_from(["2026-13-01T00:00:00Z", "2026-05-01", "\u0662026-05-01T1"]))
        return st.one_of(out)
    lo, hi = inp.lo, inp.hi
    if inp.api_range is not None:
        lo, hi = inp.api_range[0], inp.api_range[1]
    if hi is not None and math.isfinite(hi):
        out.append(st.floats(hi * 1.001 + 1.0, 1e300).map(repr))
    if lo is not None and math.isfinite(lo):
        out.append(st.floats(-1e300, lo - abs(lo) * 0.001 - 1.0).map(repr))
    if inp.kind == "int":
        out.append(st.sampled_from(["1.5", str(2**64), str(2**70), "-1"]))
    return st.one_of(out)


# Every numeric and time parameter of the server (the input table), but the float
# profile's own two: a standard-profile query ignores them, so no value of theirs is bad.
BAD_PARAMS = [
    i.name
    for i in INPUTS.values()
    if i.api
    and i.kind in ("float", "int", "time")
    and i.name not in {"float_altitude", "stop_datetime"}
]
OTHER_BAD = {  # the string parameters: any value outside their choices
    "profile": st.sampled_from(["", "x", "standard", "float_profile\u0000"]),
    "format": st.sampled_from(["", "xml", "JSON", "csv "]),
    "dataset": st.sampled_from(["x", "2026-05-01", "9999-12-31T23:59:59Z"]),
    "vehicle": st.text(min_size=1, max_size=20),
}


@settings(max_examples=80, **SETTINGS)
@given(
    st.one_of(
        st.sampled_from(BAD_PARAMS).flatmap(lambda n: st.tuples(st.just(n), _bad(n))),
        st.sampled_from(sorted(OTHER_BAD)).flatmap(lambda n: st.tuples(st.just(n), OTHER_BAD[n])),
    )
)
def test_random_invalid_values_get_a_4xx_naming_the_parameter(server, case: tuple[str, str]):
    client, _ = server
    name, value = case
    q = BASE | {name: value}
    if name in ("members", "seed"):
        q["members"] = q.get("members", "10")
    if name == "ground_altitude" and value.lstrip("-").replace(".", "").isdigit():
        q["launch_altitude"] = "0"  # any finite value above it is out of range too
    with time_budget(INVALID_BUDGET_S):
        r = client.get("/api/v1/", params=q)
    assert 400 <= r.status_code < 500, (name, value, r.status_code, r.text[:300])
    err = r.json()["error"]
    assert err["type"] in ("RequestException", "InvalidDatasetException")
    shown = INPUTS[name].api_name if name in INPUTS else name
    desc = err["description"]
    tawhiri = name == "profile" and desc.startswith("Unknown profile")  # Tawhiri's words
    assert f"'{shown}'" in desc or tawhiri, (name, value, err)
    assert "Traceback" not in r.text and len(desc) < 700


@pytest.mark.parametrize(
    ("query", "named"),
    [
        ({"launch_longitude": "-0"}, "launch_longitude"),  # (38, 0): east of the GFS box
        ({"launch_latitude": "60"}, "launch_latitude"),
        ({"launch_latitude": "60", "launch_longitude": "0"}, "launch_latitude"),
        ({"seed": str(2**70), "members": "10"}, "seed"),  # item 9: was a 500
        ({"seed": "\u0661\u0662", "members": "10"}, "seed"),  # Arabic-Indic 12
        ({"members": "\uff11\uff10"}, "members"),  # fullwidth 10
        ({"launch_datetime": "9999-12-31T23:59:59Z"}, "launch_datetime"),
    ],
)
def test_the_parameter_at_fault_is_named(server, query: dict[str, str], named: str):
    """Issue 9 items 9-11 over HTTP: lon=-0 blamed launch_latitude; huge seeds gave 500;
    non-ASCII digits were read as numbers."""
    client, _ = server
    r = client.get("/api/v1/", params=BASE | query)
    assert r.status_code == 400, r.text[:300]
    desc = r.json()["error"]["description"]
    assert f"parameter '{named}'" in desc, desc


def test_hundreds_of_idle_and_half_sent_connections_are_closed(server):
    """200 raw connections: a third send nothing, a third half a request head, a third
    a head that promises a body never sent. The server answers a real request among
    them at once and closes every one of them after the idle timeout."""
    client, srv = server
    heads = [
        b"",
        b"GET /api/v1/?launch_latitude=38 HTTP/1.1\r\nHost: x\r\n",
        b"POST /api/v1/batch HTTP/1.1\r\nHost: x\r\nContent-Length: 1000\r\n\r\n[",
    ]
    socks = []
    try:
        for i in range(200):
            s = socket.create_connection((srv.host, srv.port), timeout=IDLE_S + 10.0)
            s.sendall(heads[i % 3])
            socks.append(s)
        t0 = time.monotonic()
        with time_budget(10):
            assert client.get("/api/v1/", params=BASE).status_code == 200
        assert time.monotonic() - t0 < IDLE_S  # not queued behind them
        with time_budget(int(IDLE_S + 15)):
            closed = sum(s.recv(64) == b"" for s in socks)
        assert closed == len(socks)
        assert time.monotonic() - t0 < IDLE_S + 8.0
    finally:
        for s in socks:
            s.close()
    assert client.get("/api/v1/", params=BASE).status_code == 200
