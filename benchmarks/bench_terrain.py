"""Cost of landing on terrain: the ensemble with and without a DEM as its ground.

The real GFS 0.5 deg forecast of ``../shared/data/winds/gfs-2026050118z`` and a standard
flight launched to land in the Jacksboro hills (matplotlib's real 3" DEM, written to a
GeoTIFF, with the real GFS ``orog`` of ``gfs-grib2/gfs.grb`` as the fallback outside
it, read whole as the CLI's ``--terrain-fallback`` does). Constant-rate, 10^4 members
in one chunk, dt 60 s, wind error on.

Flat and terrain runs are interleaved in one process (flat, terrain, then terrain,
flat, ... so a drift in the machine's speed hits both alike), ``--repeats`` rounds;
each case reports the min and median of its warm runs, and the overhead is the ratio
of the mins (the medians' ratio is printed too, and the median over the rounds of each
round's own ratio, which cancels a drift between rounds). Per member-step means per step flown by
a member (its flight time / dt), the same count in both cases up to the landing
height. Also the bare lookup: ``jax.vmap(terrain)`` on 10^6 points.

    python benchmarks/bench_terrain.py [--members 10000] [--repeats 21]

Issue 10's target: the terrain lookup costs at most 10 % of the step (ratio <= 1.10).
Writes ``benchmarks/results/bench_terrain.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "winds"
OUT = ROOT / "benchmarks" / "results" / "bench_terrain.json"
sys.path.insert(0, str(ROOT / "tests"))
CASES = ("flat", "terrain")


def _peak_rss_mb() -> float:
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=21, help="interleaved rounds (>= 1)")
    args = ap.parse_args(argv)
    if args.members < 1 or args.repeats < 1:
        print("--members and --repeats: must be at least 1", file=sys.stderr)
        return 2

    import jax
    import jax.numpy as jnp
    import numpy as np
    from dem_files import jacksboro, write_geotiff

    from habjax import ensemble
    from habjax.prediction import Flight, Launch, build
    from habjax.terrain import load_terrain
    from habjax.winds.cusf_dat import read_cusf_dat

    if not DATA.exists():
        print(f"shared data not found: {DATA}", file=sys.stderr)
        return 2
    load_start = os.getloadavg()
    tmp = Path(tempfile.mkdtemp())
    orog = load_terrain(DATA / "gfs-grib2" / "gfs.grb")
    dem = load_terrain(write_geotiff(tmp / "jacksboro.tif", jacksboro()), fallback=orog)
    wind = read_cusf_dat(DATA / "gfs-2026050118z")
    flight = Flight(ascent_rate_m_s=5.0, burst_altitude_m=12000.0, descent_rate_m_s=5.0)
    launch = Launch(36.5182, -85.9135, 300.0, "2026-05-01T18:00:00Z")
    n, dt = args.members, 60.0
    built = {
        k: build(launch, flight, wind, dt_s=dt, ground_fn=g, wind_error=True)
        for k, g in zip(CASES, (None, dem), strict=True)
    }

    def run(k: str) -> tuple[float, object]:
        b = built[k]
        t0 = time.perf_counter()
        out = ensemble.run_ensemble(b.params, b.env, b.cfg, n, key=0, chunk_size=n)
        return time.perf_counter() - t0, out

    rows: dict[str, dict] = {}
    for k in CASES:
        first_s, out = run(k)
        r = out.results  # type: ignore[attr-defined]
        rows[k] = {
            "first_call_s": round(first_s, 3),
            "member_steps": float(np.sum(r.flight_time_s) / dt),
            "landed_fraction": float(np.mean(r.landed)),
            "land_alt_p50_m": round(float(np.median(r.land_alt_m)), 1),
            "times_s": [],
        }
    for rep in range(args.repeats):
        for k in CASES if rep % 2 == 0 else CASES[::-1]:
            rows[k]["times_s"].append(round(run(k)[0], 4))
    for row in rows.values():
        ts = row["times_s"]
        row["warm_min_s"] = min(ts)
        row["warm_median_s"] = round(statistics.median(ts), 4)
        row["compile_s"] = round(row["first_call_s"] - row["warm_min_s"], 3)
        row["ns_per_member_step_min"] = round(1e9 * min(ts) / row["member_steps"], 1)
        row["ns_per_member_step_median"] = round(
            1e9 * row["warm_median_s"] / row["member_steps"], 1
        )
        row["member_steps_per_s"] = round(row["member_steps"] / min(ts))
    f, t = rows["flat"], rows["terrain"]
    ratio_min = t["ns_per_member_step_min"] / f["ns_per_member_step_min"]
    ratio_median = t["ns_per_member_step_median"] / f["ns_per_member_step_median"]
    # Each round's own ratio (its flat and terrain runs are adjacent): drift between
    # rounds cancels; the median over the rounds.
    per_step = f["member_steps"] / t["member_steps"]
    paired = [b / a * per_step for a, b in zip(f["times_s"], t["times_s"], strict=True)]
    ratio_paired = statistics.median(paired)
    # The bare lookup (DEM + fallback chain) on 10^6 points in the flight's box.
    rng = np.random.default_rng(0)
    lat = jnp.asarray(rng.uniform(36.3, 36.9, 1_000_000), jnp.float32)
    lon = jnp.asarray(rng.uniform(-84.6, -83.9, 1_000_000), jnp.float32)
    look = jax.jit(jax.vmap(dem))
    look(lat, lon).block_until_ready()
    ts = []
    for _ in range(5):
        t0 = time.perf_counter()
        look(lat, lon).block_until_ready()
        ts.append(time.perf_counter() - t0)
    lookup_ns = 1e9 * min(ts) / lat.size
    load_end = os.getloadavg()
    result = {
        "machine": os.uname().nodename,
        "cpus": os.cpu_count(),
        "backend": jax.default_backend(),
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "load_average_start": [round(x, 2) for x in load_start],
        "load_average_end": [round(x, 2) for x in load_end],
        "members": n,
        "dt_s": dt,
        "repeats": args.repeats,
        "order": "interleaved: flat, terrain, then terrain, flat, alternating",
        "dem": dem.describe(),
        "flat": f,
        "terrain": t,
        "ratio_min": round(ratio_min, 4),
        "ratio_median": round(ratio_median, 4),
        "ratio_paired_median": round(ratio_paired, 4),
        "step_overhead_fraction": round(ratio_min - 1.0, 4),
        "lookup_ns_per_point": round(lookup_ns, 1),
        "peak_rss_mb": _peak_rss_mb(),
    }
    print(f"{n} members, dt {dt:g} s, {args.repeats} interleaved rounds")
    print(
        f"{'case':8s} {'compile s':>9s} {'min s':>7s} {'median s':>8s}"
        f" {'ns/m-step min':>13s} {'median':>7s} {'Msteps/s':>8s}"
    )
    for k in CASES:
        r = rows[k]
        print(
            f"{k:8s} {r['compile_s']:9.2f} {r['warm_min_s']:7.3f} {r['warm_median_s']:8.3f}"
            f" {r['ns_per_member_step_min']:13.1f} {r['ns_per_member_step_median']:7.1f}"
            f" {r['member_steps_per_s'] / 1e6:8.2f}"
        )
    print(
        f"terrain/flat per member-step: {ratio_min:.3f} (mins), {ratio_median:.3f} (medians),"
        f" {ratio_paired:.3f} (median of the rounds' ratios); target <= 1.10; bare lookup"
        f" {lookup_ns:.1f} ns/point; peak RSS {result['peak_rss_mb']:.0f} MB;"
        f" load average {load_start[0]:.2f} -> {load_end[0]:.2f}"
    )
    OUT.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = OUT.with_suffix(".tmp")
    tmp_out.write_text(json.dumps(result, indent=2))
    tmp_out.replace(OUT)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
