"""Predicting with a learned vehicle (habjax.learned_flight): ``vehicle=`` in the API,
``--vehicle`` on the CLI: the nominal flight flies the vehicle's values, the ensemble
samples its distributions, contradictions and bad files are errors naming ``vehicle``."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from habjax import balloon as bmod
from habjax import cli, drag, learned, parachute
from habjax.ensemble import Uncertainty, sample_member
from habjax.inputs import InputError
from habjax.learned_flight import REPLACED_UNCERTAINTY, vehicle_uncertainty
from habjax.prediction import Flight, Launch, build, predict, predict_ensemble

jax.config.update("jax_enable_x64", True)

LAUNCH = Launch(52.2, 0.1, 50.0, "2026-05-01T18:00:00Z")
FLIGHT = Flight(profile="physics", balloon="h1200", neck_lift_kg=2.6, payload_mass_kg=1.3)
NOMINAL_BURST_M = bmod.balloon_spec("h1200").burst_diameter_m


def _vehicle() -> learned.LearnedVehicle:
    """A vehicle written with habjax.learned from the shipped package data (the fitted
    crisis law and CdA slope of ``habjax/data/fitted_vehicle.json``), with between-flight
    scatters large enough to measure."""
    cov = np.array(
        [
            [0.010, 0.004, 0.0005, 0.0],
            [0.004, 0.008, -0.0004, 0.0],
            [0.0005, -0.0004, 0.0004, 0.0],
            [0.0, 0.0, 0.0, 0.004],
        ]
    )
    return learned.LearnedVehicle(
        name="test-rig",
        drag_law="crisis",
        drag_names=learned.DRAG_NAMES["crisis"],
        drag_values=drag.BALLOON_CD_FITTED,
        drag_log_scale=learned.DRAG_LOG["crisis"],
        drag_covariance=cov,
        fill=learned.Population("lognormal", 1.04, 0.05, 0.02, 6),
        cda=learned.Population("lognormal", 0.9 * 1.3, 0.12, 0.02, 6),
        cda_slope=learned.Population("normal", parachute.PARACHUTE_CDA_SLOPE_FITTED, 0.03, 0.01, 6),
        burst=learned.BurstLaw(11.0, 1.04, 12.3, learned.ASTRA_WEIBULL_K, 6),
        flights=[{"name": "EOSS-322"}, {"name": "EOSS-326"}],
    )


def test_file_drag_names_are_the_fit_s() -> None:
    """The file's drag names are the labels of the fitted leaves of each law's class
    (what habjax.fit reports), in the law's field order."""
    from habjax.fit import shooting

    assert learned.DRAG_NAMES == {"constant": ("cd",), "crisis": shooting.CRISIS_NAMES}
    assert shooting.CRISIS_NAMES == tuple(f.name for f in dataclasses.fields(drag.CrisisCd))
    assert learned.DRAG_LOG == {"constant": (True,), "crisis": (True, True, False, True)}


@pytest.fixture(scope="module")
def vehicle_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return learned.write_vehicle(_vehicle(), tmp_path_factory.mktemp("veh") / "rig.json")


def test_nominal_flight_is_the_vehicle_values_written_out(vehicle_file: Path) -> None:
    """The vehicle's deterministic flight equals the same flight with the vehicle's
    medians given explicitly (its law is the package's fitted one, so balloon_cd_model
    fitted is the same law): the parachute's median CdA, the slope, the Weibull median
    burst diameter, the neck-lift gas amount times the median fill."""
    v = _vehicle()
    p = predict(LAUNCH, FLIGHT, vehicle=vehicle_file)
    k, lam = v.burst.shape_k, v.burst.scale_ratio * NOMINAL_BURST_M
    d_med = lam * math.log(2.0) ** (1.0 / k)
    moles = 1.04 * bmod.gas_moles_from_neck_lift(2.6, 1.2, "helium")
    explicit = Flight(
        profile="physics",
        balloon="h1200",
        neck_lift_kg=bmod.neck_lift_from_gas_moles(moles, 1.2, "helium"),
        payload_mass_kg=1.3,
        burst_diameter_m=d_med,
        parachute_cda_m2=0.9 * 1.3,
        parachute_cda_slope=parachute.PARACHUTE_CDA_SLOPE_FITTED,
    )
    ref = predict(LAUNCH, explicit)
    assert p.info["burst_diameter_m"] == pytest.approx(d_med, rel=1e-12)
    assert p.info["parachute_cda_m2"] == pytest.approx(0.9 * 1.3, rel=1e-12)
    assert p.info["fill_correction"] == pytest.approx(1.04, rel=1e-12)
    for key in ("latitude", "longitude", "altitude"):
        assert p.landing[key] == pytest.approx(ref.landing[key], abs=1e-9)
        assert p.burst[key] == pytest.approx(ref.burst[key], abs=1e-9)
    # The catalogue defaults fly elsewhere (the vehicle changed the flight).
    plain = predict(LAUNCH, FLIGHT)
    assert abs(plain.burst["altitude"] - p.burst["altitude"]) > 100.0
    d = p.to_dict()["vehicle"]
    assert d["file"] == "rig.json" and d["flights"] == ["EOSS-322", "EOSS-326"]
    assert d["name"] == "test-rig"
    from habjax.io.formats import render

    for fmt in ("json", "geojson", "kml", "tawhiri-json"):  # every output names it
        text = render(p, fmt)
        assert "rig.json" in text and "EOSS-326" in text, fmt
    # The same vehicle given as an object flies the same flight.
    same = predict(LAUNCH, FLIGHT, vehicle=v)
    assert same.landing == p.landing


def test_members_sample_the_vehicle_distributions(vehicle_file: Path) -> None:
    """What every member flies (sample_member with the vehicle's prior, as
    run_ensemble calls it) has the vehicle's distributions: the drag parameters'
    covariance, the log-sd of fill and CdA, the slope's sd (between and within), the
    Weibull burst diameter; the quantities the vehicle does not know keep the hand-set
    defaults (payload mass, launch time). Tolerances are 5 standard errors of n draws."""
    v = _vehicle()
    b = build(LAUNCH, FLIGHT, vehicle=vehicle_file)
    unc = vehicle_uncertainty(Uncertainty())
    assert all(getattr(unc, f) == 0.0 for f in REPLACED_UNCERTAINTY)
    n = 20_000
    unc_arr = unc.as_arrays(b.params.launch_lat_deg.dtype)
    key = jax.random.PRNGKey(11)
    draw = jax.jit(jax.vmap(lambda i: sample_member(b.params, unc_arr, key, i, 1, b.prior)))
    m = jax.device_get(draw(np.arange(n)))
    bal, chute, nom = m.vehicle.balloon, m.vehicle.parachute, b.params.vehicle
    z = 5.0 / math.sqrt(n)
    # fill: the gas amount about the nominal, log-normal with the between-flight sd
    lf = np.log(bal.gas_moles / float(nom.balloon.gas_moles))
    assert abs(lf.mean()) < z * 0.05 and lf.std() == pytest.approx(0.05, rel=z * 0.8)
    lc = np.log(chute.cda_m2)
    assert lc.mean() == pytest.approx(math.log(0.9 * 1.3), abs=z * 0.12)
    assert lc.std() == pytest.approx(0.12, rel=z * 0.8)
    sd_slope = math.hypot(0.03, 0.01)
    assert chute.cda_slope.mean() == pytest.approx(
        parachute.PARACHUTE_CDA_SLOPE_FITTED, abs=z * sd_slope
    )
    assert chute.cda_slope.std() == pytest.approx(sd_slope, rel=z * 0.8)
    # burst diameter: Weibull(k, scale ratio x the catalogue's nominal)
    k, lam = 11.0, 1.04 * NOMINAL_BURST_M
    mean_w, sd_w = learned.weibull_mean_sd(k, lam)
    assert bal.burst_diameter_m.mean() == pytest.approx(mean_w, abs=z * sd_w)
    assert bal.burst_diameter_m.std() == pytest.approx(sd_w, rel=z * 1.5)
    from scipy import stats

    assert stats.kstest(bal.burst_diameter_m, stats.weibull_min(k, scale=lam).cdf).pvalue > 1e-3
    # drag: the unconstrained parameters' covariance is the fit's
    u = np.stack(
        [
            np.log(bal.drag.cd_subcritical),
            np.log(bal.drag.cd_supercritical),
            bal.drag.log10_re_critical,
            np.log(bal.drag.width_decades),
        ],
        axis=1,
    )
    c = v.drag_covariance
    se = np.sqrt((c**2 + np.outer(np.diag(c), np.diag(c))) / n)
    assert np.all(np.abs(np.cov(u.T) - c) < 5 * se + 1e-12)
    # not the vehicle's: the hand-set defaults
    lp = np.log(m.vehicle.payload_mass_kg / 1.3)
    assert lp.std() == pytest.approx(Uncertainty().payload_mass_frac, rel=z * 0.8)
    dt = m.launch_time_s - float(b.params.launch_time_s)
    assert dt.std() == pytest.approx(Uncertainty().launch_time_s, rel=z * 0.8)


def test_ensemble_with_a_vehicle_runs_and_says_so(vehicle_file: Path) -> None:
    e = predict_ensemble(LAUNCH, FLIGHT, members=32, seed=1, vehicle=vehicle_file)
    d = e.to_dict()
    assert d["vehicle"]["file"] == "rig.json"
    assert d["ensemble"]["uncertainty"]["fill_frac"] == 0.0
    assert d["ensemble"]["uncertainty"]["payload_mass_frac"] == Uncertainty().payload_mass_frac
    assert d["ensemble"]["uncertainty_replaced_by_vehicle"] == list(REPLACED_UNCERTAINTY)
    assert np.std(e.run.results.burst_alt_m) > 100.0  # the Weibull burst spreads it
    # A hand-set spread of what the vehicle knows contradicts it.
    with pytest.raises(InputError) as exc:
        predict_ensemble(
            LAUNCH,
            FLIGHT,
            members=4,
            uncertainty=Uncertainty(fill_frac=0.2),
            vehicle=vehicle_file,
        )
    assert exc.value.fields == ("vehicle", "unc_fill_frac")


@pytest.mark.parametrize(
    ("change", "other"),
    [
        ({"profile": "standard"}, "profile"),
        ({"balloon_cd_model": "constant"}, "balloon_cd_model"),
        ({"parachute_cda_m2": 1.0}, "parachute_cda"),
        ({"burst_diameter_m": 9.0}, "burst_diameter"),
    ],
)
def test_flight_values_the_vehicle_sets_contradict_it(vehicle_file, change, other) -> None:
    import dataclasses

    with pytest.raises(InputError) as exc:
        build(LAUNCH, dataclasses.replace(FLIGHT, **change), vehicle=vehicle_file)
    assert exc.value.fields == ("vehicle", other)


ARGV = [
    "predict",
    "--launch-latitude=52.2",
    "--launch-longitude=0.1",
    "--launch-altitude=50",
    "--launch-datetime=2026-05-01T18:00:00Z",
    "--balloon=h1200",
    "--neck-lift=2.6",
    "--payload-mass=1.3",
]


def test_cli_predict_with_a_vehicle_is_the_api_flight(vehicle_file: Path, tmp_path: Path) -> None:
    """A subprocess ``habjax predict --vehicle FILE`` (profile physics implied): the
    same landing as the API, and the output names the vehicle file and its flights."""
    out = tmp_path / "p.json"
    argv = [*ARGV, f"--vehicle={vehicle_file}", "--float64", f"--out={out}"]
    r = subprocess.run(
        [sys.executable, "-m", "habjax.cli", *argv], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert doc["vehicle"]["file"] == "rig.json"
    assert doc["vehicle"]["flights"] == ["EOSS-322", "EOSS-326"]
    assert doc["flight"]["profile"] == "physics"
    ref = predict(LAUNCH, FLIGHT, vehicle=vehicle_file)
    for key in ("latitude", "longitude"):
        assert doc["landing"][key] == pytest.approx(ref.landing[key], abs=1e-7)


def test_cli_vehicle_errors_name_the_flag(vehicle_file: Path, tmp_path: Path, capsys) -> None:
    bad_json = tmp_path / "bad.json"
    bad_json.write_text("{not json")
    wrong = tmp_path / "wrong.json"
    d = json.loads(vehicle_file.read_text())
    d["burst"]["shape_k"] = -3
    wrong.write_text(json.dumps(d))
    cases = [
        ([f"--vehicle={tmp_path / 'missing.json'}"], "--vehicle:", "not found"),
        ([f"--vehicle={bad_json}"], "--vehicle:", "JSON"),
        ([f"--vehicle={wrong}"], "--vehicle:", "burst.shape_k"),
        (
            [f"--vehicle={vehicle_file}", "--balloon-cd-model=constant"],
            "--vehicle/--balloon-cd-model:",
            "contradicts",
        ),
        ([f"--vehicle={vehicle_file}", "--profile=standard"], "--vehicle/--profile:", "physics"),
    ]
    for extra, flag, why in cases:
        rc = cli.main([*ARGV, *extra, f"--out={tmp_path / 'p.json'}"])
        err = capsys.readouterr().err
        assert rc == 2, err
        assert flag in err and why in err, err
        assert "Traceback" not in err
    assert not (tmp_path / "p.json").exists()


def test_batch_with_a_run_wide_vehicle(vehicle_file: Path, tmp_path: Path) -> None:
    """``habjax batch --vehicle FILE``: every row flies the vehicle (its landing mean is
    the API ensemble's with the same seed) and names it in the ``vehicle`` column."""
    from habjax import batch

    out = tmp_path / "b.csv"
    argv = [
        "batch",
        "--launch-latitude=52.2",
        "--launch-longitude=0.1",
        "--launch-altitude=50",
        "--start=2026-05-01T18:00:00Z",
        "--end=2026-05-01T18:00:00Z",
        "--balloon=h1200",
        "--neck-lift=2.6",
        "--payload-mass=1.3",
        "--members=16",
        "--float64",
        f"--vehicle={vehicle_file}",
        f"--out={out}",
    ]
    assert cli.main(argv) == 0
    (row,) = batch.read_rows(out)
    assert row["status"] == "ok", row["message"]
    assert row["vehicle"] == "rig.json (fit on EOSS-322, EOSS-326)"
    e = predict_ensemble(LAUNCH, FLIGHT, members=16, seed=0, vehicle=vehicle_file)
    assert float(row["mean_latitude"]) == pytest.approx(e.dispersion.mean_lat_deg, abs=1e-6)


def test_batch_rows_name_their_own_vehicle(vehicle_file: Path, tmp_path: Path, capsys) -> None:
    """A sites CSV's ``vehicle`` column (a name: ``NAME.json`` beside the CSV; or a file):
    that row equals ``habjax predict --vehicle FILE`` of the same launch and flight (same
    members and seed: the same ensemble mean), and names the vehicle; a row without it
    flies the run's flight (no vehicle, the standard profile here). A missing vehicle is
    an error naming ``--vehicle`` and the line."""
    from habjax import batch

    (tmp_path / "rig.json").write_bytes(vehicle_file.read_bytes())
    sites = tmp_path / "sites.csv"
    sites.write_text(
        "name,latitude,longitude,altitude,datetime,vehicle\n"
        "a,52.2,0.1,50,2026-05-01T18:00:00Z,rig\n"
        "b,52.2,0.1,50,2026-05-01T18:00:00Z,\n"
        f"c,52.2,0.1,50,2026-05-01T18:00:00Z,{vehicle_file}\n"
    )
    flight_args = ["--balloon=h1200", "--neck-lift=2.6", "--payload-mass=1.3", "--float64"]
    out = tmp_path / "b.csv"
    argv = ["batch", f"--sites={sites}", "--members=16", *flight_args, f"--out={out}"]
    assert cli.main(argv) == 0, capsys.readouterr().err
    rows = {r["name"]: r for r in batch.read_rows(out)}
    assert all(r["status"] == "ok" for r in rows.values()), rows
    assert rows["a"]["vehicle"] == "rig.json (fit on EOSS-322, EOSS-326)"
    assert rows["b"]["vehicle"] == ""
    pred = tmp_path / "p.json"
    argv = [*ARGV, f"--vehicle={vehicle_file}", "--members=16", "--float64", f"--out={pred}"]
    assert cli.main(argv) == 0, capsys.readouterr().err
    mean = json.loads(pred.read_text())["ensemble"]["dispersion"]["mean"]
    for name in ("a", "c"):
        assert float(rows[name]["mean_latitude"]) == pytest.approx(mean["latitude"], abs=1e-6)
        assert float(rows[name]["mean_longitude"]) == pytest.approx(mean["longitude"], abs=1e-6)
    # The row without a vehicle is not the vehicle's flight.
    assert abs(float(rows["b"]["mean_latitude"]) - mean["latitude"]) > 1e-4
    # A vehicle that is not there: exit 2, the flag and the line named, nothing written.
    sites.write_text(
        "name,latitude,longitude,datetime,vehicle\nz,52.2,0.1,2026-05-01T18:00:00Z,nope\n"
    )
    out2 = tmp_path / "b2.csv"
    rc = cli.main(["batch", f"--sites={sites}", "--members=4", *flight_args, f"--out={out2}"])
    err = capsys.readouterr().err
    assert rc == 2 and "--vehicle:" in err and "line 2" in err and "Traceback" not in err, err
    assert not out2.exists()


def test_server_offers_registered_vehicles_by_name(vehicle_file: Path) -> None:
    """``habjax serve --vehicle rig=FILE`` (create_app(vehicles=...)) on loopback: the
    page's info lists the names, a plan's ``vehicle=rig`` flies it (the Python API's
    flight), an unknown name is a 400 naming ``vehicle`` and the allowed names."""
    import httpx
    from test_web_api import wait

    from habjax.learned_flight import load_registry
    from habjax.server import ServerThread, create_app

    reg = load_registry([f"rig={vehicle_file}"])
    form = {
        "launch_latitude": "52.2",
        "launch_longitude": "0.1",
        "launch_datetime": "2026-05-01T18:00:00Z",
        "profile": "physics",
        "balloon": "h1200",
        "payload_mass": "1.3",
        "ascent_rate": "5",
        "descent_rate": "5",
        "members": "8",
        "vehicle": "rig",
    }
    with ServerThread(create_app(None, vehicles=reg), timeout_s=300.0) as srv:
        with httpx.Client(base_url=srv.url, timeout=120.0) as client:
            assert client.get("/web/api/info").json()["vehicles"] == ["rig"]
            doc = wait(client, client.post("/web/api/predict", json=form))
            assert doc["state"] == "done", doc
            res = doc["result"]
            assert res["vehicle"]["file"] == "rig.json"
            assert res["vehicle"]["flights"] == ["EOSS-322", "EOSS-326"]
            r = client.post("/web/api/predict", json=form | {"vehicle": "../etc/passwd"})
            assert r.status_code == 400, r.text
            err = r.json()["error"]
            assert err["field"] == "vehicle" and "allowed: rig" in err["description"]
            r = client.post(
                "/web/api/predict",
                json=form | {"profile": "standard_profile", "burst_altitude": "30000"},
            )
            assert r.status_code == 400 and r.json()["error"]["field"] == "vehicle"
    flight = Flight(profile="physics", balloon="h1200", payload_mass_kg=1.3, ground_altitude_m=0.0)
    ref = predict(Launch(52.2, 0.1, 0.0, "2026-05-01T18:00:00Z"), flight, vehicle=vehicle_file)
    assert res["landing"]["latitude"] == pytest.approx(ref.landing["latitude"], abs=1e-9)
    assert res["landing"]["longitude"] == pytest.approx(ref.landing["longitude"], abs=1e-9)


def test_server_registry_errors_name_vehicle(vehicle_file: Path, tmp_path: Path) -> None:
    from habjax.learned_flight import load_registry

    for pairs, directory, why in [
        (["rig"], None, "NAME=FILE"),
        ([f"a={vehicle_file}", f"a={vehicle_file}"], None, "twice"),
        ([f"a={tmp_path / 'none.json'}"], None, "not found"),
        ([], tmp_path / "nodir", "not a directory"),
    ]:
        with pytest.raises(InputError, match=why) as exc:
            load_registry(pairs, directory)
        assert exc.value.field == "vehicle"
    assert list(load_registry([], vehicle_file.parent)) == ["rig"]
