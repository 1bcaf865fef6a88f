"""``habjax fit`` on every telemetry format, launch-facts files, and the vehicle it writes.

Real EOSS flights are converted inside the tests into SondeHub JSON, radiosonde_auto_rx
CSV and a generic CSV (the formats habjax reads), fitted jointly through a TOML
launch-facts file with coarse settings (one compile), and the vehicle file is read back.
"""

from __future__ import annotations

import csv
import datetime as dt
import json
import math
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import SHARED_DATA, require_path

from habjax import fit, learned
from habjax.cli import fit as fit_cli
from habjax.io import Telemetry

jax.config.update("jax_enable_x64", True)

EOSS = SHARED_DATA / "flights" / "eoss"


def _iso(t: float) -> str:
    return dt.datetime.fromtimestamp(t, dt.UTC).isoformat().replace("+00:00", "Z")


def write_sondehub(tel: Telemetry, path: Path) -> Path:
    recs = []
    for i in range(len(tel)):
        r = {
            "datetime": _iso(float(tel.time_posix_s[i])),
            "serial": "EOSSTEST",
            "lat": float(tel.lat_deg[i]),
            "lon": float(tel.lon_deg[i]),
            "alt": float(tel.alt_m[i]),
        }
        if tel.pressure_pa is not None and np.isfinite(tel.pressure_pa[i]):
            r["pressure"] = float(tel.pressure_pa[i]) / 100.0
        recs.append(r)
    path.write_text(json.dumps(recs))
    return path


def write_autorx(tel: Telemetry, path: Path) -> Path:
    head = (
        "timestamp,serial,frame,lat,lon,alt,vel_v,vel_h,heading,temp,humidity,pressure,type,"
        "freq_mhz,snr,f_error_hz,sats,batt_v,burst_timer,aux_data"
    )
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head.split(","))
        for i in range(len(tel)):
            p = tel.pressure_pa[i] / 100.0 if tel.pressure_pa is not None else -1.0
            w.writerow(
                [
                    _iso(float(tel.time_posix_s[i])),
                    "EOSSTEST",
                    i,
                    f"{tel.lat_deg[i]:.6f}",
                    f"{tel.lon_deg[i]:.6f}",
                    f"{tel.alt_m[i]:.2f}",
                    0.0,
                    0.0,
                    0.0,
                    -273.0,
                    -1.0,
                    f"{p:.2f}" if np.isfinite(p) else -1.0,
                    "RS41",
                    403.0,
                    10.0,
                    0,
                    8,
                    3.0,
                    -1,
                    "",
                ]
            )
    return path


def write_generic(tel: Telemetry, path: Path) -> Path:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time", "latitude", "longitude", "altitude_m"])
        for i in range(len(tel)):
            w.writerow(
                [
                    f"{tel.time_posix_s[i]:.3f}",
                    f"{tel.lat_deg[i]:.6f}",
                    f"{tel.lon_deg[i]:.6f}",
                    f"{tel.alt_m[i]:.2f}",
                ]
            )
    return path


WRITERS = {"sondehub": write_sondehub, "auto_rx": write_autorx, "generic_csv": write_generic}
SUFFIX = {"sondehub": ".json", "auto_rx": "_sonde.log", "generic_csv": ".csv"}
# Which real flight goes into which format (EOSS-325 stays an EOSS log).
PLAN = {"EOSS-322": "sondehub", "EOSS-324": "auto_rx", "EOSS-340": "generic_csv"}


def _facts(fl: fit.FlightData) -> fit.LaunchFacts:
    return fit.LaunchFacts(
        neck_lift_kg=fl.neck_lift_kg,
        payload_mass_kg=fl.payload_mass_kg,
        balloon="k1500",
        balloon_mass_kg=fl.balloon_mass_kg,
        gas="hydrogen",
        name=fl.name,
    )


@pytest.fixture(scope="module")
def converted(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, fit.FlightData]]:
    """Each planned flight written in its format: (path, the EOSS original)."""
    d = tmp_path_factory.mktemp("logs")
    out = {}
    for name, kind in PLAN.items():
        src = require_path(EOSS / f"{name}-{22 if name < 'EOSS-330' else 23}.csv")
        orig = fit.load_eoss_flight(src)
        path = WRITERS[kind](orig.tel, d / f"{name}{SUFFIX[kind]}")
        out[name] = (path, orig)
    return out


@pytest.mark.parametrize("name", list(PLAN))
def test_every_format_gives_the_same_flight(
    converted: dict[str, tuple[Path, fit.FlightData]], name: str
) -> None:
    """A converted log, read with launch facts, is the EOSS flight: same fixes, same
    phases (launch, burst, landing), same masses and the same gas amount."""
    path, orig = converted[name]
    fl = fit.load_flight(path, _facts(orig))
    assert fl.format == PLAN[name]
    np.testing.assert_allclose(fl.tel.alt_m, orig.tel.alt_m, atol=0.01)
    np.testing.assert_allclose(fl.tel.time_posix_s, orig.tel.time_posix_s, atol=1e-3)
    assert fl.phases.burst_index == orig.phases.burst_index
    assert fl.phases.landing_index == orig.phases.landing_index
    assert fl.gas_moles == pytest.approx(orig.gas_moles, rel=1e-12)
    np.testing.assert_allclose(fl.vz_m_s, orig.vz_m_s, atol=1e-3, equal_nan=True)


def test_launch_facts_validation(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="neck_lift_kg"):
        fit.LaunchFacts(neck_lift_kg=-1.0, payload_mass_kg=5.0, balloon="k1500")
    with pytest.raises(ValueError, match="balloon"):
        fit.LaunchFacts(neck_lift_kg=7.0, payload_mass_kg=5.0)
    with pytest.raises(ValueError, match="gas"):
        fit.LaunchFacts(neck_lift_kg=7.0, payload_mass_kg=5.0, balloon="k1500", gas="neon")
    bad = tmp_path / "facts.csv"
    bad.write_text("log,neck_lift_kg,payload_mass_kg,balloon,colour\nx.csv,7,5,k1500,red\n")
    with pytest.raises(ValueError, match="colour: unknown launch fact"):
        fit.read_launch_facts(bad)
    bad.write_text("log,neck_lift_kg,balloon\nx.csv,7,k1500\n")
    with pytest.raises(ValueError, match="payload_mass_kg: missing"):
        fit.read_launch_facts(bad)


def test_cli_flags_name_the_bad_input(
    converted: dict[str, tuple[Path, fit.FlightData]], capsys: pytest.CaptureFixture[str]
) -> None:
    path, _ = converted["EOSS-322"]
    argv = [str(path), "--balloon", "k1500", "--neck-lift", "7.9", "--payload-mass", "-2"]
    assert fit_cli.main(argv) == 2
    assert "--payload-mass: must be finite and > 0" in capsys.readouterr().err
    assert fit_cli.main([str(path), "--balloon", "k1500", "--payload-mass", "6"]) == 2
    assert "--neck-lift: required" in capsys.readouterr().err
    assert fit_cli.main([str(path)]) == 2  # no facts, not an EOSS log
    assert "error" in capsys.readouterr().err


def test_joint_fit_of_four_formats_writes_a_vehicle(
    converted: dict[str, tuple[Path, fit.FlightData]],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``habjax fit --facts flights.toml --vehicle v.json`` over SondeHub JSON, auto_rx
    CSV, generic CSV and EOSS logs of four real flights: every flight is fitted (its
    fill within the prior box, a parachute CdA near its effective value), the vehicle
    holds the four flights with their formats, and it reads back identically (without
    the Laplace step: the covariance's way into a vehicle is checked by
    ``notebooks/learned_vehicle.ipynb``, which fits with it)."""
    lines = []
    for name, (path, orig) in converted.items():
        lines.append(
            f'[[flight]]\nlog = "{path}"\nname = "{name}"\nballoon = "k1500"\n'
            f"balloon_mass_kg = {orig.balloon_mass_kg}\n"
            f"neck_lift_kg = {orig.neck_lift_kg}\npayload_mass_kg = {orig.payload_mass_kg}\n"
        )
    eoss = require_path(EOSS / "EOSS-325-22.csv")
    orig325 = fit.load_eoss_flight(eoss)
    lines.append(
        f'[[flight]]\nlog = "{eoss}"\nballoon = "k1500"\ngas = "hydrogen"\n'
        f"neck_lift_kg = {orig325.neck_lift_kg}\npayload_mass_kg = {orig325.payload_mass_kg}\n"
    )
    facts = tmp_path / "flights.toml"
    facts.write_text("\n".join(lines))
    out = tmp_path / "v.json"
    res_json = tmp_path / "fit.json"
    # No Laplace step (its Jacobian was 40 % of this test's compiles): the fit's
    # covariance carried into a vehicle is checked in notebooks/learned_vehicle.ipynb.
    argv = ["--facts", str(facts), "--dt", "10", "--segment", "1200", "--max-iter", "25"]
    argv += ["--no-uncertainty"]
    argv += ["--vehicle", str(out), "--json", str(res_json), "--name", "eoss-1500"]
    assert fit_cli.main(argv) == 0
    assert "wrote" in capsys.readouterr().out
    res = json.loads(res_json.read_text())
    assert len(res["per_flight"]) == 4
    for row in res["per_flight"]:
        assert 0.85 < row["fill"] < 1.15
        assert 3.0 < row["cda0_m2"] < 8.0
        assert row["rms"]["fit_ascent_vz_m_s"] < row["rms"]["default_ascent_vz_m_s"]
    veh = learned.read_vehicle(out)
    assert veh.name == "eoss-1500" and veh.drag_law == "crisis"
    assert {r["format"] for r in veh.flights} == {"sondehub", "auto_rx", "generic_csv", "eoss"}
    assert veh.burst.n == 4 and veh.fill.n == 4
    again = learned.LearnedVehicle.from_json(json.loads(out.read_text()))
    assert again.to_json() == veh.to_json()
    # The vehicle's per-flight values are the fit's.
    by_name = {r["name"]: r for r in veh.flights}
    for row in res["per_flight"]:
        assert by_name[row["flight"]]["cda0_m2"] == pytest.approx(row["cda0_m2"], rel=1e-12)
    # The parachute population is of the flights' CdA [m^2], not per kg of payload.
    cdas = [row["cda0_m2"] for row in res["per_flight"]]
    assert not veh.cda_per_payload_kg and min(cdas) <= veh.cda.center <= max(cdas)
    # Without the Laplace step the vehicle carries no made-up drag spread.
    assert veh.drag_covariance.shape == (4, 4) and not np.any(veh.drag_covariance)


def _result(cda0_m2: list[float], payload_kg: list[float], rel_sigma: list[float]):
    """A joint constant-Cd fit's result with these per-flight CdA_0, payloads [kg] and
    relative sigmas."""
    n = len(cda0_m2)
    values = {"cd": np.full(n, 0.3), "fill": np.full(n, 1.02), "cda0_m2": np.asarray(cda0_m2)}
    values |= {"cda_slope": np.full(n, -0.18), "burst_diameter_m": np.full(n, 9.0)}
    sigmas = {k: np.asarray(rel_sigma) * v for k, v in values.items()}
    return fit.FitResult(
        flights=[f"F{i}" for i in range(n)],
        payload_mass_kg=payload_kg,
        settings=fit.FitSettings(cd_model="constant"),
        joint=True,
        theta=None,
        covariance=np.zeros((0, 0)),
        values=values,
        sigmas=sigmas,
        loss=0.0,
        loss_initial=0.0,
        n_iterations=0,
        n_evaluations=0,
        converged=True,
        message="",
        wall_s=0.0,
        residual_scale={},
        residual_lag1={},
    )


def test_unseen_flights_parachute_is_the_vehicles_cda_not_scaled_by_payload() -> None:
    """``fit.prediction_values`` gives a flight the fit has not seen the learned
    vehicle's parachute, the centre of its sea-level CdA_0 population (precision-weighted
    over the flights), whatever the payload: with equal relative sigmas the geometric
    mean of the flights' CdA_0 (the old rule, payload x the per-kg mean, gave the 9.4 kg
    EOSS-325 payload 8.2 m^2 from these flights, above every one of them); a seen
    flight keeps its own value."""
    cdas, payloads = [4.8, 5.8, 6.1, 6.5], [5.5, 9.4, 6.0, 6.2]
    res = _result(cdas, payloads, [0.02] * 4)
    got = fit.prediction_values(res)["cda0_m2"]
    assert got == pytest.approx(math.exp(np.mean(np.log(cdas))), rel=1e-12)
    uneven = _result(cdas, payloads, [0.005, 0.05, 0.01, 0.2])
    assert fit.prediction_values(uneven)["cda0_m2"] == learned.parachute_population(uneven).center
    heavier = _result(cdas, [2 * m for m in payloads], [0.02] * 4)
    assert fit.prediction_values(heavier)["cda0_m2"] == got
    assert fit.prediction_values(res, "F1")["cda0_m2"] == 5.8
