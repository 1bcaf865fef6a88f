"""Named errors instead of hangs, overflows and silent acceptance (issue 9, items 8-11):
time bounds, huge seeds, far-future dates, absurd uncertainties, negative numbers that
look like flags, non-ASCII digits on the server, flags the profile does not read, and
ensemble members bursting above the nominal's cap."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from habjax import cli
from habjax.ensemble import MAX_BURST_ALT_M, Uncertainty, sample_member
from habjax.prediction import Flight, Launch, build
from habjax.server_tawhiri import APIError, parse_request

LAUNCH = ["--launch-latitude", "52", "--launch-longitude", "0"]
WHEN = ["--launch-datetime", "2026-05-01T12:00Z"]


@pytest.mark.parametrize(
    ("argv", "flag", "says"),
    [
        (["--max-flight-time", "1e9"], "--max-flight-time", "allowed range 1.0 to 2592000.0 s"),
        (["--max-flight-time", "1e12"], "--max-flight-time", "allowed range"),
        (["--max-flight-time", "inf"], "--max-flight-time", "allowed range"),
        (["--max-flight-time", "nan"], "--max-flight-time", "allowed range"),
        (["--seed", str(2**70)], "--seed", "allowed range 0 to 9223372036854775807"),
        (["--unc-wind-sigma-m-s", "1e6"], "--unc-wind-sigma-m-s", "allowed range 0 to 30"),
        (["--unc-ascent-rate-frac", "nan"], "--unc-ascent-rate-frac", "allowed range 0 to 0.5"),
        (["--stop-datetime", "garbage"], "--stop-datetime", "not an ISO 8601 date-time"),
        (
            [
                "--profile",
                "float",
                "--float-altitude",
                "20000",
                "--stop-datetime",
                "9999-12-31T23:59:59Z",
            ],
            "--stop-datetime",
            "allowed range 1900-01-01T00:00:00Z to 2200-01-01T00:00:00Z",
        ),
    ],
)
def test_predict_refuses_by_name(argv: list[str], flag: str, says: str, capsys):
    rc = cli.main(["predict", *LAUNCH, *WHEN, "--members", "10", *argv])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith(f"habjax predict: error: {flag}:") and says in err
    assert err.count("\n") == 1 and "internal error" not in err


def test_negative_numbers_are_values_and_far_dates_are_named(capsys):
    rc = cli.main(["predict", "--launch-latitude", "52", "--launch-longitude", "-1e6", *WHEN])
    err = capsys.readouterr().err
    assert rc == 2 and "--launch-longitude: -1000000.0 is outside the allowed range" in err
    assert "expected one argument" not in err
    rc = cli.main(["predict", *LAUNCH, "--launch-datetime", "9999-12-31T23:59:59Z"])
    err = capsys.readouterr().err
    assert rc == 2 and "--launch-datetime: 9999-12-31T23:59:59Z is outside the allowed" in err
    assert "year 10000" not in err


def test_batch_checkpoint_must_be_finite(tmp_path, capsys):
    argv = ["batch", *LAUNCH, "--start", "2026-05-01T00:00Z", "--end", "2026-05-01T06:00Z"]
    for bad in ("nan", "inf", "0", "-5"):
        rc = cli.main([*argv, "--out", str(tmp_path / "b.csv"), "--checkpoint", bad])
        err = capsys.readouterr().err
        assert rc == 2 and "--checkpoint:" in err, (bad, err)
    assert not (tmp_path / "b.csv").exists()


def test_flags_the_profile_does_not_read_are_warned_about(tmp_path, capsys):
    out = tmp_path / "p.csv"
    argv = ["predict", *LAUNCH, *WHEN, "--neck-lift", "2.0", "--float-altitude", "20000"]
    argv += ["--turbulence", "--coriolis", "--balloon", "k1000"]
    assert cli.main([*argv, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    for name in ("--neck-lift", "--float-altitude", "--turbulence", "--coriolis", "--balloon"):
        assert f"warning: {name} is not used by --profile standard; ignored" in err, name


SERVER_QUERY = {
    "launch_latitude": "52",
    "launch_longitude": "0",
    "launch_datetime": "2026-05-01T12:00:00Z",
    "ascent_rate": "5",
    "burst_altitude": "30000",
    "descent_rate": "5",
}


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("seed", "\u0661\u0662"),  # Arabic-Indic 12
        ("members", "\uff11\uff10"),  # fullwidth 10
        ("launch_latitude", "\uff15\uff12"),  # fullwidth 52
        ("launch_datetime", "\u0662\u0660\u0662\u0666-05-01T12:00:00Z"),
        ("launch_datetime", "9999-12-31T23:59:59Z"),
        ("seed", str(2**70)),
    ],
)
def test_the_server_refuses_non_ascii_digits_and_far_values(name: str, value: str):
    with pytest.raises(APIError) as info:
        parse_request(dict(SERVER_QUERY, members="10") | {name: value})
    assert f"parameter '{name}'" in str(info.value)


def test_negative_zero_longitude_is_a_longitude():
    req = parse_request(dict(SERVER_QUERY, launch_longitude="-0"))
    assert req["launch_longitude"] == 0.0 and req["launch_latitude"] == 52.0


def test_ensemble_members_burst_no_higher_than_the_nominal_cap():
    b = build(Launch(52.2, 0.1, 0.0, "2026-05-01T18:00:00Z"), Flight(burst_altitude_m=59500.0))
    unc = Uncertainty(burst_alt_frac=0.1).as_arrays(jnp.float64)
    draw = jax.vmap(
        lambda i: sample_member(b.params, unc, jax.random.key(0), i, 1).vehicle.burst_alt_m
    )
    burst = np.asarray(draw(jnp.arange(2000)))
    assert burst.max() == pytest.approx(MAX_BURST_ALT_M) and MAX_BURST_ALT_M == 60000.0
    assert 0.3 < np.mean(burst == MAX_BURST_ALT_M) < 0.7  # half the draws would exceed it


def test_found_by_the_property_tests(capsys):
    """Arabic-Indic digits were a latitude on the CLI; the server refused the table's
    largest seeds (19 digits)."""
    rc = cli.main(["predict", "--launch-latitude", "\u0661", "--launch-longitude", "0", *WHEN])
    err = capsys.readouterr().err
    assert rc == 2 and "--launch-latitude" in err
    req = parse_request(dict(SERVER_QUERY, members="10", seed=str(2**63 - 1)))
    assert req["seed"] == 2**63 - 1
