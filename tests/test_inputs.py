"""The table of inputs (habjax.inputs): every entry's bad value is refused by the CLI
(exit 2, naming its flag) and, for the server's parameters, by ``habjax serve`` over real
HTTP (400, Tawhiri's error JSON naming the parameter); both generated from the table.
And the walk of one input, the balloon's drag, from its flag to ``Params``."""

from __future__ import annotations

import math

import httpx
import numpy as np
import pytest
from conftest import TAWHIRI_QUERY

from habjax import cli, inputs
from habjax.cli.args import flight_from_args, launch_from_args
from habjax.inputs import INPUTS, Input, InputError
from habjax.prediction import Flight, Launch, build
from habjax.server import ServerThread, create_app
from habjax.winds.analytic import ConstantWind

T0 = "2026-05-01T18:00:00Z"


def _bad_value(inp: Input, api: bool = False) -> str:
    """A value the table itself says is out of range (or unparseable) for ``inp``."""
    if inp.kind == "time":
        return "not-a-time"
    if inp.kind == "choice":
        return "no-such-choice"
    lo, hi = inp.lo, inp.hi
    if api and inp.api_range is not None:
        lo, hi = inp.api_range[0], inp.api_range[1]
    if hi is not None and math.isfinite(hi):
        v = hi + max(1.0, abs(hi))
    else:
        v = (lo if lo is not None else 0.0) - max(1.0, abs(lo or 0.0))
    return str(int(v)) if inp.kind == "int" else repr(float(v))


CLI_BAD = {
    "out": "",
    "sites": "/nonexistent/sites.csv",
    "every": "often",
    "winds": "/nonexistent/winds",
    "terrain": "/nonexistent/dem.tif",
    "vehicle": "/nonexistent/vehicle.json",
    "terrain_fallback": "/nonexistent/orog.grb2",
}


def _cli_argv(name: str, value: str, tmp_path) -> list[str]:
    """A valid command line for the input's sub-command, with ``value`` for its flag."""
    inp = INPUTS[name]
    opts = {"--launch-latitude": "52.2", "--launch-longitude": "0.1"}
    if inp.owner == "batch":
        cmd = "batch"
        opts |= {"--start": T0, "--end": T0, "--members": "2", "--out": str(tmp_path / "b.csv")}
        if name == "sites":
            del opts["--launch-latitude"], opts["--launch-longitude"]
    else:
        cmd = "predict"
        opts["--out"] = str(tmp_path / "p.json")
    opts[inp.flag] = value
    return [cmd, *(f"{k}={v}" for k, v in opts.items())]


@pytest.mark.parametrize("name", list(INPUTS))
def test_every_input_bad_value_exits_2_naming_its_flag(name, tmp_path, capsys):
    inp = INPUTS[name]
    rc = cli.main(_cli_argv(name, CLI_BAD.get(name, _bad_value(inp)), tmp_path))
    err = capsys.readouterr().err
    assert rc == 2, err
    assert inp.flag in err.split("error:", 1)[1], err
    assert "Traceback" not in err and "\n" not in err.strip()


def test_input_error_carries_the_field_not_just_a_message():
    with pytest.raises(InputError) as e:
        Launch(91.0, 0.0)
    assert (e.value.field, e.value.value) == ("launch_latitude", 91.0)
    assert e.value.allowed == "-90.0 to 90.0 degrees"
    assert (
        str(e.value) == "launch latitude: 91.0 is outside the allowed range -90.0 to 90.0 degrees"
    )
    assert isinstance(e.value, ValueError)
    with pytest.raises(InputError) as e:
        Flight(neck_lift_kg=2.0, gas_volume_m3=3.0)
    assert e.value.fields == ("neck_lift", "gas_volume")


def test_every_flight_and_launch_field_is_in_the_table():
    """Each attribute of Launch and Flight is fed by exactly one table entry."""
    import dataclasses

    for cls, owner in ((Launch, "launch"), (Flight, "flight")):
        fed = [i.field for i in inputs.inputs_of(owner)]
        assert sorted(fed) == sorted(f.name for f in dataclasses.fields(cls)), cls
    assert set(inputs.CSV_COLUMNS.values()) == {f.name for f in dataclasses.fields(Flight)}


# --- the server ------------------------------------------------------------------------

QUERY = TAWHIRI_QUERY
FLOAT_QUERY = {
    "launch_latitude": "52.2",
    "launch_longitude": "0.1",
    "launch_datetime": T0,
    "ascent_rate": "5",
    "profile": "float_profile",
    "float_altitude": "25000",
    "stop_datetime": "2026-05-02T06:00:00Z",
}


@pytest.fixture(scope="module")
def client():
    app = create_app(ConstantWind(5.0, 0.0), batch_sizes=(4,), warmup=False)
    with ServerThread(app, timeout_s=300.0) as srv:
        with httpx.Client(base_url=srv.url, timeout=120.0) as c:
            yield c


API_INPUTS = [n for n, i in INPUTS.items() if i.api]


@pytest.mark.parametrize("name", API_INPUTS)
def test_every_api_input_bad_value_is_a_400_naming_the_parameter(name, client):
    inp = INPUTS[name]
    base = FLOAT_QUERY if name in ("float_altitude", "stop_datetime") else QUERY
    q = dict(base) | {name: _bad_value(inp, api=True)}
    if name == "seed":
        q["members"] = "2"
    r = client.get("/api/v1/", params=q)
    assert r.status_code == 400, r.text
    err = r.json()["error"]
    assert err["type"] == "RequestException"
    assert f"parameter '{name}'" in err["description"], err


def test_api_list_matches_what_the_server_reads():
    """The table's server inputs are those parse_request reads. ``profile`` and
    ``format`` are Tawhiri's own parameters there (``standard_profile``, ``json``/``csv``/
    ``kml``), other vocabularies than the CLI's inputs of the same names."""
    import inspect

    from habjax import server_tawhiri

    src = inspect.getsource(server_tawhiri.parse_request)
    src += inspect.getsource(server_tawhiri._parse)  # parse_request's body
    read = {n for n in INPUTS if f'"{n}"' in src}
    assert read - {"profile", "format"} == set(API_INPUTS)


# --- one input from flag to Params ------------------------------------------------------


def test_balloon_drag_walks_from_its_flag_to_params(monkeypatch):
    """``--balloon-cd`` is one table entry: its range is the CLI's and Flight's, and its
    value arrives in the engine's Params as the constant ascent Cd."""
    parser = cli.build_parser()
    launch = ["--launch-latitude", "52.2", "--launch-longitude", "0.1"]
    argv = ["predict", *launch, "--profile", "physics", "--balloon", "h1200", "--neck-lift"]
    argv = [*argv, "2.0", "--balloon-cd-model", "constant", "--balloon-cd"]
    args = parser.parse_args([*argv, "0.4"])
    built = build(launch_from_args(args), flight_from_args(args), ConstantWind(0.0, 0.0))
    drag = built.params.vehicle.balloon.drag
    assert type(drag).__name__ == "ConstantCd"
    assert float(np.asarray(drag.value)) == pytest.approx(0.4)
    # A Cd without the constant law is refused, naming the flag, never a silent switch.
    assert cli.main([*argv[:-3], "--balloon-cd", "0.4"]) == 2
    # Narrow the one entry: the flag and the Flight check follow it.
    entry = INPUTS["balloon_cd"]
    import dataclasses

    monkeypatch.setitem(INPUTS, "balloon_cd", dataclasses.replace(entry, hi=0.3))
    with pytest.raises(InputError, match="0.01 to 0.3"):
        flight_from_args(args)
    assert cli.main([*argv, "0.4"]) == 2


@pytest.mark.parametrize("name", API_INPUTS)
def test_api_errors_carry_their_parameter(name):
    """The parsed request's error names its parameter in ``field`` (the web page reads
    it from there, not from the message)."""
    from habjax.server_tawhiri import APIError, parse_request

    base = FLOAT_QUERY if name in ("float_altitude", "stop_datetime") else QUERY
    q = dict(base) | {name: _bad_value(INPUTS[name], api=True)}
    if name == "seed":
        q["members"] = "2"
    with pytest.raises(APIError) as e:
        parse_request(q)
    assert e.value.field == name and e.value.status == 400


def test_turbulence_intensity_walks_from_its_flag_to_params(tmp_path, capsys):
    """``--turbulence-intensity`` is one table entry: the CLI's predict and batch and
    :func:`habjax.build` refuse a value outside its 0-10 naming it, and a good value
    arrives in the engine's Params (its multiplier of the Dryden sigmas)."""
    parser = cli.build_parser()
    launch = ["--launch-latitude", "52.2", "--launch-longitude", "0.1"]
    argv = ["predict", *launch, "--profile", "physics", "--balloon", "h1200", "--neck-lift"]
    argv = [*argv, "2.0", "--turbulence", "--turbulence-intensity"]
    args = parser.parse_args([*argv, "4"])
    kw = cli.args.config_from_args(args)
    built = build(launch_from_args(args), flight_from_args(args), ConstantWind(0.0, 0.0), **kw)
    assert float(np.asarray(built.params.turbulence_intensity)) == 4.0
    batch = ["batch", *launch, "--start", T0, "--end", T0, "--members", "2"]
    batch += ["--out", str(tmp_path / "b.csv"), "--turbulence", "--turbulence-intensity"]
    for cmd in ([*argv, "10.5"], [*batch, "-1"], [*argv, "nan"]):
        assert cli.main(cmd) == 2
        err = capsys.readouterr().err
        assert "--turbulence-intensity" in err.split("error:", 1)[1], err
        assert "0.0 to 10.0" in err and "Traceback" not in err
    for bad in (10.5, math.nan, "severe"):
        with pytest.raises(InputError) as e:
            build(Launch(52.2, 0.1), Flight(), turbulence=True, turbulence_intensity=bad)
        assert e.value.fields == ("turbulence_intensity",)
