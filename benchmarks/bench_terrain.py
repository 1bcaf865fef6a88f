"""Cost of landing on terrain: the ensemble with and without a DEM as its ground.

The real GFS 0.5 deg forecast of ``../shared/data/winds/gfs-2026050118z`` and a standard
flight launched to land in the Jacksboro hills (matplotlib's real 3" DEM, written to a
GeoTIFF, with the real GFS ``orog`` of ``gfs-grib2/gfs.grb`` as the fallback outside
it, read whole as the CLI's ``--terrain-fallback`` does). Constant-rate, 10^4 members
in one chunk, dt 60 s, wind error on.

One measurement (a fresh process): flat and terrain runs interleaved (flat, terrain,
then terrain, flat, ... so a drift in the machine's speed hits both alike),
``--repeats`` rounds; each case reports the min and median of its warm runs; the ratio
is given from the mins, from the medians, and as the median over the rounds of each
round's own ratio (its two runs are adjacent, so a drift between rounds cancels). Per
member-step means per step flown by a member (its flight time / dt), the same count in
both cases up to the landing height. Also the bare lookup: ``jax.vmap(terrain)`` on
10^6 points.

The measurement runs ``--processes`` times in each threading mode, alternating: XLA's
default (each kernel split over the cores) and one thread per kernel
(``--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1``, the process
pinned to one CPU where the OS allows: the work itself, without the fork/join of every
kernel over two shared vCPUs). Each process compiles its
own programs, and on this VM the same tree reads a few per cent apart from one process
to the next (buffer layout, scheduling), so the headline is the median over the
processes of the rounds' ratio, per mode.

    python benchmarks/bench_terrain.py [--members 10000] [--repeats 21] [--processes 3]
                                       [--threads both|default|one_thread]

Issue 10's target: the terrain lookup costs at most 10 % of the step (ratio <= 1.10).
Writes ``benchmarks/results/bench_terrain.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "winds"
OUT = ROOT / "benchmarks" / "results" / "bench_terrain.json"
sys.path.insert(0, str(ROOT / "tests"))
CASES = ("flat", "terrain")
TARGET = 1.10
#: XLA_FLAGS of each threading mode (appended to the caller's).
MODES = {
    "default": "",
    "one_thread": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
}


def _peak_rss_mb() -> float:
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=21, help="interleaved rounds (>= 1)")
    ap.add_argument("--processes", type=int, default=3, help="fresh processes per mode (>= 1)")
    ap.add_argument("--threads", choices=("both", *MODES), default="both")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.members < 1 or args.repeats < 1 or args.processes < 1:
        print("--members, --repeats and --processes: must be at least 1", file=sys.stderr)
        return 2
    if not DATA.exists():
        print(f"shared data not found: {DATA}", file=sys.stderr)
        return 2
    if args.child:
        if os.environ.get("_BENCH_TERRAIN_PIN") and hasattr(os, "sched_setaffinity"):
            try:  # before jax starts its threads
                os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})
            except OSError as err:
                print(f"not pinned to one CPU: {err}", file=sys.stderr)
        print("RESULT " + json.dumps(measure(args.members, args.repeats)))
        return 0
    modes = list(MODES) if args.threads == "both" else [args.threads]
    load_start = os.getloadavg()
    runs: dict[str, list[dict]] = {m: [] for m in modes}
    for i in range(args.processes):
        for mode in modes if i % 2 == 0 else modes[::-1]:
            env = os.environ.copy()
            # The caller's XLA_FLAGS are kept (both modes), the mode's appended.
            env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {MODES[mode]}".strip()
            env.pop("_BENCH_TERRAIN_PIN", None)
            if mode == "one_thread":
                env["_BENCH_TERRAIN_PIN"] = "1"
            cmd = [sys.executable, __file__, "--child", "--members", str(args.members)]
            cmd += ["--repeats", str(args.repeats)]
            try:
                proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1800)
            except subprocess.TimeoutExpired:
                print(f"measurement {i + 1} ({mode}) ran past 30 min", file=sys.stderr)
                return 1
            line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")]
            if proc.returncode != 0 or not line:
                print(proc.stdout + proc.stderr, file=sys.stderr)
                print(f"measurement {i + 1} ({mode}) failed", file=sys.stderr)
                return 1
            r = json.loads(line[-1][len("RESULT ") :])
            runs[mode].append(r)
            print(
                f"{mode:10s} process {i + 1}: flat {r['flat']['warm_min_s']:.4f} s, terrain"
                f" {r['terrain']['warm_min_s']:.4f} s (mins); terrain/flat per member-step"
                f" {r['ratio_min']:.3f} (mins), {r['ratio_median']:.3f} (medians),"
                f" {r['ratio_paired_median']:.3f} (rounds' ratios)",
                flush=True,
            )
    summary = {}
    for mode, rs in runs.items():
        summary[mode] = {
            key: round(statistics.median(r[key] for r in rs), 4)
            for key in ("ratio_min", "ratio_median", "ratio_paired_median")
        }
        summary[mode]["ratio_paired_range"] = [
            min(r["ratio_paired_median"] for r in rs),
            max(r["ratio_paired_median"] for r in rs),
        ]
    load_end = os.getloadavg()
    result = {
        "machine": os.uname().nodename,
        "cpus": os.cpu_count(),
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "load_average_start": [round(x, 2) for x in load_start],
        "load_average_end": [round(x, 2) for x in load_end],
        "members": args.members,
        "repeats": args.repeats,
        "processes": args.processes,
        "target_ratio": TARGET,
        "headline": "per mode, the median over the processes of the median of the rounds'"
        " own terrain/flat ratios per member-step",
        "xla_flags": {m: MODES[m] for m in modes},
        "summary": summary,
        "runs": runs,
    }
    for mode, v in summary.items():
        lo, hi = v["ratio_paired_range"]
        met = "met" if v["ratio_paired_median"] <= TARGET else "not met"
        print(
            f"{mode:10s} terrain/flat per member-step over {args.processes} processes (medians):"
            f" {v['ratio_paired_median']:.3f} (rounds' ratios; {lo:.3f}-{hi:.3f}),"
            f" {v['ratio_min']:.3f} (mins), {v['ratio_median']:.3f} (medians); target <="
            f" {TARGET:.2f}: {met}"
        )
    print(f"load average {load_start[0]:.2f} -> {load_end[0]:.2f}")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = OUT.with_suffix(".tmp")
    tmp_out.write_text(json.dumps(result, indent=2))
    tmp_out.replace(OUT)
    print(f"wrote {OUT}")
    return 0


def measure(members: int, repeats: int) -> dict:
    """One measurement in this process (see the module docstring): the result row."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from dem_files import jacksboro, write_geotiff

    from habjax import ensemble
    from habjax.prediction import Flight, Launch, build
    from habjax.terrain import load_terrain
    from habjax.terrain.grid import chain_lookup
    from habjax.winds.cusf_dat import read_cusf_dat

    load_start = os.getloadavg()
    orog = load_terrain(DATA / "gfs-grib2" / "gfs.grb")
    with tempfile.TemporaryDirectory() as tmp:  # the DEM is read into memory
        dem = load_terrain(write_geotiff(Path(tmp) / "jacksboro.tif", jacksboro()), fallback=orog)
    wind = read_cusf_dat(DATA / "gfs-2026050118z")
    flight = Flight(ascent_rate_m_s=5.0, burst_altitude_m=12000.0, descent_rate_m_s=5.0)
    launch = Launch(36.5182, -85.9135, 300.0, "2026-05-01T18:00:00Z")
    n, dt = members, 60.0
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
    for rep in range(repeats):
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
    # The bare lookup (DEM + fallback chain) on 10^6 points in the flight's box: the
    # Terrain chain's own, and the one lookup the engine reads it as (ChainLookup).
    rng = np.random.default_rng(0)
    lat = jnp.asarray(rng.uniform(36.3, 36.9, 1_000_000), jnp.float32)
    lon = jnp.asarray(rng.uniform(-84.6, -83.9, 1_000_000), jnp.float32)
    lookup_ns = {}
    for name, fn in (("chain", dem), ("one_lookup", chain_lookup(dem))):
        look = jax.jit(jax.vmap(fn))
        look(lat, lon).block_until_ready()
        ts = []
        for _ in range(5):
            t0 = time.perf_counter()
            look(lat, lon).block_until_ready()
            ts.append(time.perf_counter() - t0)
        lookup_ns[name] = round(1e9 * min(ts) / lat.size, 2)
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
        "repeats": repeats,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "cpus_used": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "order": "interleaved: flat, terrain, then terrain, flat, alternating",
        "dem": dem.describe(),
        "flat": f,
        "terrain": t,
        "ratio_min": round(ratio_min, 4),
        "ratio_median": round(ratio_median, 4),
        "ratio_paired_median": round(ratio_paired, 4),
        "step_overhead_fraction": round(ratio_min - 1.0, 4),
        "lookup_ns_per_point": lookup_ns,
        "peak_rss_mb": _peak_rss_mb(),
    }
    return result


if __name__ == "__main__":
    raise SystemExit(main())
