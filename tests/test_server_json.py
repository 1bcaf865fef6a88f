"""The server's JSON answers written from the flight arrays (:mod:`habjax.server_json`)
are byte for byte the dict response (:meth:`ServerState.body`) serialised by orjson, on
the benchmark's request mix over the GFS winds (ground launches, in flight, descent-only,
floats with their own stop times), reverse profiles and flights that leave the wind data.
"""

from __future__ import annotations

import sys
from urllib.parse import parse_qsl, urlencode

import orjson
import pytest
from conftest import REPO_ROOT, SHARED_DATA, require_path

from habjax.server_core import ServerLimits, ServerState
from habjax.server_json import ORJSON_OPTIONS

sys.path.insert(0, str(REPO_ROOT / "benchmarks"))

GFS_DIR = SHARED_DATA / "winds" / "gfs-2026050118z"


@pytest.fixture(scope="module")
def state():
    from habjax.winds.source import load_wind_source

    srv = ServerState(
        load_wind_source(require_path(GFS_DIR)), None, ServerLimits(), 60.0, (32,), 1000
    )
    srv.start(warmup=False)
    yield srv
    srv.stop()


def _queries() -> list[dict[str, str]]:
    from bench_server import request_mix

    mix = request_mix(60, seed=5)
    base = mix[0]
    extra = [
        # reverse profile: the ascent so far, back to the ground
        base | {"profile": "reverse_profile", "launch_altitude": "12000"},
        # drifts east out of the data's longitudes before landing: cut, flagged
        base | {"launch_longitude": "293.9", "launch_latitude": "40.0"},
        # launched an hour before the winds end: stopped at their end, flagged
        base | {"launch_datetime": "2026-05-02T17:00:00Z"},
        # microseconds in the launch time: datetimes written with fractions
        base | {"launch_datetime": "2026-05-01T19:00:00.250001Z"},
    ]
    # The query string a client sends (so the parse path is the server's).
    return [dict(parse_qsl(urlencode(q))) for q in mix + extra]


def test_json_answer_is_the_dict_answer_byte_for_byte(state):
    reqs = [state.parse(q) for q in _queries()]
    outs = state.batcher.engine.run([state.row(r) for r in reqs])
    profiles, left = set(), 0
    for req, out in zip(reqs, outs, strict=True):
        start = 1777660000.123456
        got = state.body_json(req, out, start)
        doc = orjson.loads(got)
        want = state.body(req, out, start)
        # metadata's complete_datetime is the time of writing: the same in both
        want["metadata"]["complete_datetime"] = doc["metadata"]["complete_datetime"]
        assert got == orjson.dumps(want, option=ORJSON_OPTIONS)
        profiles.add(req["profile"])
        left += "left_wind_data" in doc["warnings"]
    assert profiles == {"standard_profile", "float_profile", "reverse_profile"}
    assert left >= 2  # the flights cut at the data's edge were among them


def test_iso_is_the_datetime_text():
    """:func:`habjax.server_tawhiri.iso` (its seconds' text cached) writes what
    ``datetime.fromtimestamp(round(t, 6), UTC).isoformat()`` writes, at whole seconds,
    half microseconds (rounded to even) and next to a second's end."""
    import random
    from datetime import UTC, datetime

    from habjax.server_tawhiri import iso

    rng = random.Random(0)
    t0 = 1777658400.0
    values = [rng.uniform(0.0, 4e9) for _ in range(20000)]
    values += [t0 + k * 0.5e-6 for k in range(-3000, 3000)]
    values += [t0 + rng.randrange(86400) + rng.randrange(10**7) / 1e7 for _ in range(20000)]
    values += [t0 - 5e-7, t0 - 4e-7, t0 - 6e-7, 0.0, 1e-7, 0.9999999, t0 + 1.5e-6, t0 + 2.5e-6]
    for t in values:
        want = datetime.fromtimestamp(round(t, 6), UTC).isoformat().replace("+00:00", "Z")
        assert iso(t) == want, t
