"""The batched launch-time sweep (:mod:`habjax.sweep`) against one ensemble per hour:
same seeds, same members, the same landing means, on the real GFS winds (float64)."""

from __future__ import annotations

import numpy as np
import pytest
from test_formats import GFS_LAUNCH, GFS_TIME, MEMBERS, gfs_winds

from habjax.inputs import InputError
from habjax.prediction import Flight, Launch, parse_time, predict_ensemble
from habjax.sweep import predict_sweep

HOURS = 3
SEED = 7


@pytest.fixture(scope="module")
def sweep():
    winds = gfs_winds()
    t0 = parse_time(GFS_TIME)
    times = [t0 + 3600.0 * h for h in range(HOURS)]
    seen: list[tuple[int, int]] = []
    got = predict_sweep(
        Launch(*GFS_LAUNCH, 0.0, GFS_TIME),
        times,
        Flight(),
        winds,
        members=MEMBERS,
        seed=SEED,
        dt_s=60.0,
        chunk_size=1000,
        progress=lambda d, n: seen.append((d, n)),
    )
    return winds, times, got, seen


def test_each_hour_is_that_hours_ensemble(sweep):
    winds, times, got, seen = sweep
    assert len(got) == HOURS
    # all hours x members in one call (one chunk: N + 1 = 301 slots pad to 512 per hour)
    assert seen == [(HOURS * MEMBERS, HOURS * MEMBERS)]
    assert {e.run.n_chunks for e in got} == {1}
    means = []
    for t, ens in zip(times, got, strict=True):
        ref = predict_ensemble(
            Launch(*GFS_LAUNCH, 0.0, t),
            Flight(),
            winds,
            members=MEMBERS,
            seed=SEED,
            dt_s=60.0,
            chunk_size=1000,
        )
        a, b = ens.run.results, ref.run.results
        assert a.land_lat_deg.dtype == np.float64
        np.testing.assert_allclose(a.land_lat_deg, b.land_lat_deg, rtol=0, atol=1e-10)
        np.testing.assert_allclose(a.land_lon_deg, b.land_lon_deg, rtol=0, atol=1e-10)
        np.testing.assert_array_equal(a.landed, b.landed)
        d, r = ens.dispersion, ref.dispersion
        assert d.mean_lat_deg == pytest.approx(r.mean_lat_deg, abs=1e-10)
        assert d.mean_lon_deg == pytest.approx(r.mean_lon_deg, abs=1e-10)
        assert d.cep50_m == pytest.approx(r.cep50_m, abs=1e-6)
        assert d.cep90_m == pytest.approx(r.cep90_m, abs=1e-6)
        assert ens.geography["water_probability"] == ref.geography["water_probability"]
        # The nominal flight rides in the same call (slot 0): the deterministic landing
        # to ~1 mm (1e-8 deg; the reference flies it in its own trajectory-saving
        # program).
        la, lb = ens.deterministic.landing, ref.deterministic.landing
        assert la["datetime"] == lb["datetime"]
        assert la["latitude"] == pytest.approx(lb["latitude"], abs=1e-7)
        assert la["longitude"] == pytest.approx(lb["longitude"], abs=1e-7)
        assert ens.deterministic.launch_posix_s == t
        means.append((d.mean_lat_deg, d.mean_lon_deg))
    # different launch times land in different places (the hours are not one ensemble)
    assert len({round(m[1], 6) for m in means}) == HOURS


def test_bad_launch_times_name_the_field(sweep):
    winds, times, _, _ = sweep
    launch = Launch(*GFS_LAUNCH, 0.0, GFS_TIME)
    with pytest.raises(InputError) as err:
        predict_sweep(launch, [], Flight(), winds, members=4)
    assert err.value.field == "launch_datetime"
    late = winds.time_range_posix_s[1] + 3600.0
    with pytest.raises(InputError) as err:
        predict_sweep(launch, [times[0], late], Flight(), winds, members=4)
    assert err.value.field == "launch_datetime" and "time range" in str(err.value)


def test_sweep_with_a_learned_vehicle_is_each_hours_vehicle_ensemble(tmp_path):
    """``vehicle=``: every hour flies the vehicle's nominal values and its members draw
    from the vehicle's distributions, exactly as ``predict_ensemble(..., vehicle=)``
    with the same seed (the same prior, the same member keys)."""
    from test_learned_predict import _vehicle

    from habjax import learned

    path = learned.write_vehicle(_vehicle(), tmp_path / "rig.json")
    winds = gfs_winds()
    t0 = parse_time(GFS_TIME)
    times = [t0, t0 + 3600.0]
    flight = Flight(profile="physics", balloon="h1200", neck_lift_kg=2.6, payload_mass_kg=1.3)
    kw = dict(members=6, seed=SEED, dt_s=5.0, chunk_size=64, vehicle=path)
    got = predict_sweep(Launch(*GFS_LAUNCH, 0.0, GFS_TIME), times, flight, winds, **kw)
    plain = predict_sweep(
        Launch(*GFS_LAUNCH, 0.0, GFS_TIME), times[:1], flight, winds, **(kw | {"vehicle": None})
    )
    for t, ens in zip(times, got, strict=True):
        ref = predict_ensemble(Launch(*GFS_LAUNCH, 0.0, t), flight, winds, **kw)
        a, b = ens.run.results, ref.run.results
        assert a.land_lat_deg.dtype == np.float64
        for name in ("land_lat_deg", "land_lon_deg", "burst_alt_m", "flight_time_s"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-9)
        # The nominal flight: the sweep's slot 0 (the batch runner) against
        # predict_ensemble's own single flight, two programs compiled apart (~1 cm).
        la, lb = ens.deterministic.landing, ref.deterministic.landing
        assert la["latitude"] == pytest.approx(lb["latitude"], abs=1e-6)
        assert la["longitude"] == pytest.approx(lb["longitude"], abs=1e-6)
        assert ens.deterministic.vehicle == ref.deterministic.vehicle
        assert ens.deterministic.vehicle["file"] == "rig.json"
        assert ens.to_dict()["ensemble"]["sampled_from_vehicle"]
    # the vehicle changes the flight (its burst diameters are drawn from its Weibull)
    assert not np.allclose(got[0].run.results.burst_alt_m, plain[0].run.results.burst_alt_m)
