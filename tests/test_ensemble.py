"""Ensembles: chunk-size and device-count invariance, determinism, sampling, dispersion."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import REPO_ROOT

import habjax
from habjax.dispersion import dispersion
from habjax.ensemble import AUTO_CHUNK_MEMBERS, Uncertainty, chunk_size_for, run_ensemble
from habjax.geodesy import to_latlon, to_local_m
from habjax.prediction import Flight, Launch, build
from habjax.winds.analytic import SeedProfileWind

T0 = "2026-05-01T18:00:00Z"


@pytest.fixture(scope="module")
def built():
    return build(
        Launch(52.0, 0.0, 0.0, T0), Flight(), SeedProfileWind(), dt_s=60.0, wind_error=True
    )


def test_chunk_size_invariance_and_determinism(built):
    b = built
    a = run_ensemble(b.params, b.env, b.cfg, 50, key=3, chunk_size=50)
    c = run_ensemble(b.params, b.env, b.cfg, 50, key=3, chunk_size=16)
    d = run_ensemble(b.params, b.env, b.cfg, 50, key=3, chunk_size=7)
    for r in (c, d):
        np.testing.assert_array_equal(a.results.land_lon_deg, r.results.land_lon_deg)
        np.testing.assert_array_equal(a.results.flight_time_s, r.results.flight_time_s)
    assert c.n_chunks == 4 and d.n_chunks == 8
    e = run_ensemble(b.params, b.env, b.cfg, 50, key=4, chunk_size=50)
    assert not np.array_equal(a.results.land_lon_deg, e.results.land_lon_deg)
    # Members differ from one another, and all landed.
    assert np.unique(a.results.land_lon_deg).size == 50
    assert a.results.landed.all()


def test_progress_callback(built):
    b = built
    seen = []
    run_ensemble(
        b.params,
        b.env,
        b.cfg,
        20,
        key=0,
        chunk_size=8,
        progress=lambda done, total: seen.append((done, total)),
    )
    assert seen == [(8, 20), (16, 20), (20, 20)]


def test_chunk_size_chosen_from_the_ensemble_size(built, monkeypatch):
    assert [chunk_size_for(n) for n in (1, 999, 10_000)] == [1, 999, 10_000]
    assert chunk_size_for(100_000) == chunk_size_for(10**6) == AUTO_CHUNK_MEMBERS == 10_000
    with pytest.raises(habjax.inputs.InputError, match="members"):
        chunk_size_for(0)
    # no size asked for: run_ensemble takes chunk_size_for's (here made small), progress
    # after each chunk, the same members as one call
    import habjax.ensemble as ens

    monkeypatch.setattr(ens, "AUTO_CHUNK_MEMBERS", 8)
    b, seen = built, []
    r = run_ensemble(b.params, b.env, b.cfg, 20, key=0, progress=lambda d, t: seen.append(d))
    assert (r.chunk_size, r.n_chunks, seen) == (8, 3, [8, 16, 20])
    one = run_ensemble(b.params, b.env, b.cfg, 20, key=0, chunk_size=20)
    np.testing.assert_array_equal(r.results.land_lon_deg, one.results.land_lon_deg)
    # the CLI asks for none by default
    from habjax.cli import build_parser

    argv = ["predict", "--launch-latitude", "52", "--launch-longitude", "0", "--members", "5"]
    args = build_parser().parse_args(argv)
    assert args.chunk_size is None


def test_no_uncertainty_gives_the_deterministic_flight(built):
    b = built
    det = habjax.predict(Launch(52.0, 0.0, 0.0, T0), Flight(), SeedProfileWind(), dt_s=60.0)
    r = run_ensemble(b.params, b.env, b.cfg, 4, uncertainty=Uncertainty.none())
    np.testing.assert_allclose(r.results.land_lon_deg, det.landing["longitude"], atol=1e-9)


def test_uncertainty_sampling_statistics(built):
    """Sampled ascent rates have the requested relative sigma (log-normal)."""
    import jax
    import jax.numpy as jnp

    from habjax.ensemble import sample_member

    unc = Uncertainty(ascent_rate_frac=0.1).as_arrays(jnp.float64)
    key = jax.random.PRNGKey(0)
    rates = jax.vmap(lambda i: sample_member(built.params, unc, key, i, 1).vehicle.ascent_rate_m_s)(
        jnp.arange(20000)
    )
    logr = np.log(np.asarray(rates) / float(built.params.vehicle.ascent_rate_m_s))
    assert abs(logr.std() - 0.1) < 0.003
    assert abs(logr.mean()) < 0.003


def test_bad_uncertainty_and_members(built):
    with pytest.raises(ValueError, match="ascent_rate_frac"):
        Uncertainty(ascent_rate_frac=-0.1)
    with pytest.raises(ValueError, match="members"):
        run_ensemble(built.params, built.env, built.cfg, 0)


_DEVICE_SCRIPT = """
import json, sys, jax
jax.config.update("jax_enable_x64", True)
from habjax import aot, cache, ensemble
from habjax.prediction import Flight, Launch, build
from habjax.winds.analytic import SeedProfileWind
split = sys.argv[1]
cache._aot_dir = cache.Path(sys.argv[2])
b = build(Launch(52.0, 0.0, 0.0, "2026-05-01T18:00:00Z"), Flight(), SeedProfileWind(),
          dt_s=60.0, wind_error=True)
out = {"devices": len(jax.devices())}
for run in ("first", "second"):  # the second as a new process would: nothing in memory
    ensemble._chunk_kept = aot.aot_jit(ensemble._chunk_fn)
    r = ensemble.run_ensemble(b.params, b.env, b.cfg, 36, key=3, chunk_size=12, split=split)
    out[run] = {"stats": ensemble._chunk_kept.stats, "lon": r.results.land_lon_deg.tolist(),
                "index": r.member_index.tolist(), "n_devices": r.n_devices}
print(json.dumps(out))
"""


@pytest.mark.parametrize("split", ["chunks", "members"])
def test_two_devices_give_the_one_device_ensemble(split, built, tmp_path):
    """Two CPU devices (``jax_num_cpu_devices``), in a fresh process. ``split="chunks"``
    (the default): three chunks spread over the two devices, run at once from two host
    threads, bitwise the one-device ensemble (every member is flown by one device's
    program on its own); each device's chunk program is kept (:mod:`habjax.aot`: two
    stored, then two loaded and nothing compiled). ``split="members"``: each chunk
    sharded over both devices, equal to float64 rounding."""
    env = dict(os.environ, JAX_NUM_CPU_DEVICES="2", JAX_PLATFORMS="cpu")
    env.pop("HABJAX_NO_COMPILE_CACHE", None)
    env.pop("XLA_FLAGS", None)
    out = subprocess.run(
        [sys.executable, "-c", _DEVICE_SCRIPT, split, str(tmp_path)],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPO_ROOT,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["devices"] == 2 and got["first"]["n_devices"] == 2
    ref = run_ensemble(built.params, built.env, built.cfg, 36, key=3, chunk_size=12)
    assert ref.n_devices == 1
    for run in ("first", "second"):
        assert got[run]["index"] == list(range(36))
        lon = np.asarray(got[run]["lon"])
        if split == "chunks":
            np.testing.assert_array_equal(lon, ref.results.land_lon_deg)
        else:  # the SPMD-partitioned program may contract a multiply-add differently
            np.testing.assert_allclose(lon, ref.results.land_lon_deg, rtol=1e-12)
    if split == "chunks":
        assert got["first"]["stats"] == {"compiled": 2, "loaded": 0, "stored": 2}
        assert got["second"]["stats"] == {"compiled": 0, "loaded": 2, "stored": 0}


def test_unknown_split_is_named(built):
    with pytest.raises(ValueError, match="split"):
        run_ensemble(built.params, built.env, built.cfg, 10, split="rows")


def test_dispersion_of_a_known_gaussian():
    rng = np.random.default_rng(1)
    n = 20000
    east = rng.normal(0.0, 3000.0, n)
    north = rng.normal(0.0, 1000.0, n)
    c, s = math.cos(math.radians(30.0)), math.sin(math.radians(30.0))
    e, nn = c * east + s * north, -s * east + c * north  # major axis towards (c, -s): 120 deg
    lat, lon = to_latlon(e, nn, 45.0, 179.9)  # also crosses the antimeridian
    d = dispersion(lat, lon, deterministic_latlon=(45.0, 179.9))
    one = d.ellipses[0]
    assert one.semi_major_m == pytest.approx(3000.0, rel=0.02)
    assert one.semi_minor_m == pytest.approx(1000.0, rel=0.02)
    assert one.azimuth_deg == pytest.approx(120.0, abs=1.0)
    assert d.mean_lat_deg == pytest.approx(45.0, abs=2e-3)
    # CEP of an elliptical Gaussian, by Monte Carlo from the same law (independent draw).
    ref = np.hypot(rng.normal(0, 3000.0, 200000), rng.normal(0, 1000.0, 200000))
    assert d.cep50_m == pytest.approx(np.percentile(ref, 50), rel=0.03)
    assert d.cep90_m == pytest.approx(np.percentile(ref, 90), rel=0.03)
    assert d.cep50_about_deterministic_m == pytest.approx(d.cep50_m, rel=0.02)
    # The KDE contours hold about their probability of the members.
    from matplotlib.path import Path as MplPath

    pts_e, pts_n = to_local_m(lat, lon, d.mean_lat_deg, d.mean_lon_deg)
    for contour in d.contours:
        inside = np.zeros(n, bool)
        for poly in contour.polygons_latlon:
            pe, pn = to_local_m(poly[:, 0], poly[:, 1], d.mean_lat_deg, d.mean_lon_deg)
            inside |= MplPath(np.stack([pe, pn], 1)).contains_points(np.stack([pts_e, pts_n], 1))
        assert inside.mean() == pytest.approx(contour.probability, abs=0.03)
    # The ellipse for probability 0.95 holds 95 % of a Gaussian.
    assert d.ellipses[3].probability == pytest.approx(0.95)
    assert d.ellipses[3].semi_major_m == pytest.approx(
        3000.0 * math.sqrt(-2 * math.log(0.05)), rel=0.02
    )
    json.dumps(d.to_dict())  # JSON-ready


def test_predict_ensemble_end_to_end():
    e = habjax.predict_ensemble(Launch(52.0, 0.0, 0.0, T0), Flight(), members=200, dt_s=60.0)
    assert e.run.n_members == 200
    assert e.dispersion.n_landed == 200
    assert 1000.0 < e.dispersion.cep50_m < 50000.0
    d = e.to_dict()
    assert d["ensemble"]["members"] == 200
    assert len(d["ensemble"]["dispersion"]["contours"]) == 3


_HOST_SCRIPT = """
import json, sys, jax
jax.config.update("jax_enable_x64", True)
pid, port, out = int(sys.argv[1]), sys.argv[2], sys.argv[3]
jax.distributed.initialize(coordinator_address=f"127.0.0.1:{port}", num_processes=2,
                           process_id=pid, initialization_timeout=120)
from habjax.ensemble import run_ensemble
from habjax.prediction import Flight, Launch, build
from habjax.winds.analytic import SeedProfileWind
b = build(Launch(52.0, 0.0, 0.0, "2026-05-01T18:00:00Z"), Flight(), SeedProfileWind(),
          dt_s=60.0, wind_error=True)
r = run_ensemble(b.params, b.env, b.cfg, 24, key=3, chunk_size=6,
                 host_index=jax.process_index(), host_count=jax.process_count())
with open(out, "w") as f:
    json.dump({"idx": r.member_index.tolist(), "lon": r.results.land_lon_deg.tolist()}, f)
jax.distributed.shutdown()
"""


def test_two_process_jax_distributed_run_is_the_same_ensemble(built, tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)
    outs = [tmp_path / f"host{i}.json" for i in range(2)]
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _HOST_SCRIPT, str(i), str(port), str(outs[i])],
            cwd=REPO_ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        for i in range(2)
    ]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err.decode()[-2000:]
    idx, lon = [], []
    for o in outs:
        d = json.loads(o.read_text())
        idx += d["idx"]
        lon += d["lon"]
    assert sorted(idx) == list(range(24))
    assert len(set(json.loads(outs[0].read_text())["idx"])) == 12  # the work was split
    ref = run_ensemble(built.params, built.env, built.cfg, 24, key=3, chunk_size=24)
    got = np.empty(24)
    got[np.asarray(idx)] = lon
    np.testing.assert_allclose(got, ref.results.land_lon_deg, rtol=1e-12)


def test_forecast_members_map_onto_ensemble_members():
    """Member i flies in forecast member i % n of a GEFS-style wind source."""
    from habjax.winds.grid import grid_from_pressure_levels

    p = np.array([1000.0, 500.0, 100.0]) * 100.0
    lat, lon = np.arange(40.0, 56.0, 1.0), np.arange(-10.0, 11.0, 1.0)
    shp = (2, 2, 3, lat.size, lon.size)
    h = np.broadcast_to(np.array([100.0, 5500.0, 16000.0])[None, None, :, None, None], shp)
    u = np.zeros(shp)
    u[1] = 20.0  # forecast member 1 blows east at 20 m/s, member 0 is calm
    g = grid_from_pressure_levels(
        times_posix_s=[1.7e9, 1.7e9 + 21600.0],
        pressure_pa=p,
        lat_deg=lat,
        lon_deg=lon,
        height_m=h.copy(),
        u_m_s=u,
        v_m_s=np.zeros(shp),
        source="two-member",
        dz_m=100.0,
    )
    b = build(Launch(48.0, 0.0, 0.0, 1.7e9), Flight(burst_altitude_m=10000.0), g, dt_s=60.0)
    unc = Uncertainty.none()
    unc = Uncertainty(**{**unc.__dict__, "forecast_members": True})
    r = run_ensemble(b.params, b.env, b.cfg, 6, uncertainty=unc)
    lon_land = r.results.land_lon_deg
    np.testing.assert_allclose(lon_land[0::2], 0.0, atol=1e-6)
    assert np.all(lon_land[1::2] > 0.5)
    np.testing.assert_allclose(lon_land[1::2], lon_land[1], rtol=1e-9)
