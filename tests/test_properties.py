"""Property-based tests (Hypothesis) over the CLI's and the server's input space
(issue 9). Random valid inputs: finite results, monotone times, a landing at the ground
or an outcome that says why not. Random invalid inputs: exit status 2 (CLI) or an
APIError (HTTP 400, server) naming the input, never a traceback, never a hang, each case
under a time budget. Example counts are small (CI runs this file in about a minute)."""

from __future__ import annotations

import json
import math
from datetime import datetime, timedelta
from pathlib import Path

import pytest
from conftest import time_budget
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from habjax import cli
from habjax.inputs import INPUTS
from habjax.server_tawhiri import APIError, parse_request

VALID_BUDGET_S = 60  # one prediction, compile included
INVALID_BUDGET_S = 10  # a refusal comes before any work
WHEN = "2026-05-01T18:00:00Z"


def _num(x: float) -> str:
    return repr(float(x))


valid_flights = st.fixed_dictionaries(
    {
        "launch_latitude": st.floats(-70.0, 70.0),
        "launch_longitude": st.floats(-180.0, 359.9),
        "launch_altitude": st.floats(0.0, 2000.0),
        "ascent_rate": st.floats(2.0, 10.0),
        "burst_altitude": st.floats(8000.0, 35000.0),
        "descent_rate": st.floats(3.0, 12.0),
        "max_flight_time": st.one_of(st.none(), st.floats(600.0, 30000.0)),
    }
)
# The float profile: float altitude above the launch [m], the float's length [s].
floats = st.one_of(st.none(), st.tuples(st.floats(5000.0, 30000.0), st.integers(600, 30000)))


@settings(
    max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(valid_flights, floats)
def test_random_valid_predictions_are_finite_and_honest(
    tmp_path: Path, f: dict, float_: tuple[float, int] | None
):
    out = tmp_path / "p.json"
    argv = ["predict", "--launch-datetime", WHEN, "--out", str(out), "--format", "json"]
    for k, v in f.items():
        if v is not None and not (float_ and k in ("burst_altitude", "descent_rate")):
            argv += ["--" + k.replace("_", "-"), _num(v)]
    if float_ is not None:
        # The CLI refuses a stop before the float is reached (a named error): after it.
        length_s = float_[0] / f["ascent_rate"] + float_[1]
        float_ = (float_[0], math.ceil(length_s))
        stop = datetime.fromisoformat(WHEN.replace("Z", "+00:00")) + timedelta(seconds=float_[1])
        argv += ["--profile", "float", "--float-altitude", _num(float_[0] + f["launch_altitude"])]
        argv += ["--stop-datetime", stop.strftime("%Y-%m-%dT%H:%M:%SZ")]
    with time_budget(VALID_BUDGET_S):
        assert cli.main(argv) == 0
    doc = json.loads(out.read_text())
    times = doc["trajectory"]["time_s"]
    assert all(b >= a for a, b in zip(times, times[1:], strict=False))  # monotone
    for key in ("latitude", "longitude", "altitude"):
        assert all(x is not None and math.isfinite(x) for x in doc["trajectory"][key])
    end = doc["end"]
    assert -90.0 <= end["latitude"] <= 90.0 and math.isfinite(end["longitude"])
    if float_ is not None and doc["outcome"] == "float_ended":  # ended at the stop time
        assert doc["landing"] in (None, end) and end["altitude"] == pytest.approx(
            float_[0] + f["launch_altitude"], abs=1.0
        )
        assert times[-1] >= float_[1] - 1.0 or f["max_flight_time"] is not None
    elif doc["outcome"] == "landed":
        ground = f["launch_altitude"]  # the ground defaults to the launch altitude
        assert doc["landing"]["altitude"] == pytest.approx(ground, abs=1.0)
    else:  # stopped in the air by the time bound: said so, no landing
        assert doc["outcome"] in ("no_burst", "not_landed") and doc["landing"] is None
        assert doc["warnings"] and f["max_flight_time"] is not None


NUMERIC = [
    name
    for name, inp in INPUTS.items()
    if inp.kind in ("float", "int") and inp.owner in ("launch", "flight", "run")
]


def _bad_values(name: str, server: bool = False) -> st.SearchStrategy[str]:
    inp = INPUTS[name]
    lo = -math.inf if inp.lo is None else inp.lo
    hi = math.inf if inp.hi is None else inp.hi
    if server and inp.api_range is not None:  # Tawhiri's own range where it differs
        lo, hi = inp.api_range[0], inp.api_range[1]
    out = [
        st.sampled_from(["nan", "inf", "-inf", "1e400", "x", "", "1,5", "0x10", "\u0661"]),
        st.text(max_size=12).filter(lambda s: not _parses(s)),
    ]
    if math.isfinite(hi):
        out.append(st.floats(hi * 1.001 + 1.0, 1e300).map(_num))
    if math.isfinite(lo):
        out.append(st.floats(-1e300, lo - abs(lo) * 0.001 - 1.0).map(_num))
    if inp.kind == "int":
        out.append(st.sampled_from(["1.5", str(2**64), str(-(2**64))]))
    return st.one_of(out)


def _parses(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.sampled_from(NUMERIC).flatmap(lambda n: st.tuples(st.just(n), _bad_values(n))))
def test_random_invalid_cli_values_name_the_flag(capsys, case: tuple[str, str]):
    name, value = case
    flag = "--" + name.replace("_", "-")
    argv = ["predict", "--launch-latitude", "52", "--launch-longitude", "0"]
    argv += ["--launch-datetime", WHEN, "--format", "csv"]
    if name in ("launch_latitude", "launch_longitude", "launch_datetime"):
        argv = [a for i, a in enumerate(argv) if flag not in argv[max(i - 1, 0) : i + 1]]
    with time_budget(INVALID_BUDGET_S):
        rc = cli.main([*argv, f"{flag}={value}"])
    err = capsys.readouterr().err
    assert rc == 2, (name, value, err)
    assert flag in err and "Traceback" not in err and "internal error" not in err
    assert err.count("\n") == 1


SERVER_BASE = {
    "launch_latitude": "52",
    "launch_longitude": "0",
    "launch_datetime": WHEN,
    "ascent_rate": "5",
    "burst_altitude": "30000",
    "descent_rate": "5",
}
SERVER_NUMERIC = [
    n for n in NUMERIC if INPUTS[n].api and n in SERVER_BASE | {"members": 0, "seed": 0}
]


@settings(max_examples=80, deadline=2000)
@given(
    st.sampled_from(SERVER_NUMERIC).flatmap(
        lambda n: st.tuples(st.just(n), _bad_values(n, server=True))
    )
)
def test_random_invalid_server_values_name_the_parameter(case: tuple[str, str]):
    name, value = case
    query = dict(SERVER_BASE, members="10") | {name: value}
    with pytest.raises(APIError) as info:
        parse_request(query)
    assert f"'{INPUTS[name].api_name}'" in str(info.value)


@settings(max_examples=80, deadline=2000)
@given(valid_flights, st.integers(1, 1000), st.integers(0, 2**63 - 1))
def test_random_valid_server_queries_parse(f: dict, members: int, seed: int):
    query = {k: _num(v) for k, v in f.items() if v is not None and k != "max_flight_time"}
    lon = f["launch_longitude"] % 360.0  # Tawhiri: 0 to 360 (360 itself excluded)
    lon = 0.0 if lon >= 360.0 else lon
    query["launch_longitude"] = _num(lon)
    query |= {"launch_datetime": WHEN, "members": str(members), "seed": str(seed)}
    req = parse_request(query)
    assert req["members"] == members and req["seed"] == seed
    assert req["launch_longitude"] == pytest.approx(lon)
    for k in ("launch_latitude", "ascent_rate", "burst_altitude", "descent_rate"):
        assert req[k] == pytest.approx(f[k])
