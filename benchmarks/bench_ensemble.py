"""Ensemble speed: compile time, warm run time, member-steps/s and peak memory.

On the real GFS 0.5 deg winds of ``../shared/data/winds/gfs-2026050118z`` (CUSF ``.dat``),
for N = 1, 10^3, 10^4, 10^5 members in both flight models, plus 10^6 members in chunks
(peak RSS), each configuration in a fresh subprocess so its peak RSS is its own.

    python benchmarks/bench_ensemble.py            # full table (several minutes)
    python benchmarks/bench_ensemble.py --quick    # N <= 10^4 only
    python benchmarks/bench_ensemble.py --one MODE N CHUNK DT REPEATS   # one row
                                                   # (CHUNK 0: the library's choice)

Every row runs with the library's chunk size (``habjax.ensemble.chunk_size_for``: all
members up to 10^4, else chunks of 10^4), as the CLI does by default.

Targets (issue "Flight simulator and Monte Carlo ensemble", 2 CPU cores): constant-rate
10^4 members <= 0.5 s warm; physics with turbulence 10^4 members (~2.5 h flight) <= 10 s;
10^6 members in chunks under 2 GB peak RSS; compile under 10 s.

"member-steps" counts the steps each member actually flew (flight time / dt), so a run
that keeps stepping members that have already landed is not credited for them.
Writes ``benchmarks/results/bench_ensemble.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

from flights import LAUNCH, PHYSICS_VEHICLE  # benchmarks/flights.py (shared with the tests)

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "winds" / "gfs-2026050118z"
OUT = ROOT / "benchmarks" / "results" / "bench_ensemble.json"


def _one(mode: str, n: int, chunk: int, dt: float, repeats: int) -> dict:
    import jax
    import numpy as np

    from habjax import ensemble
    from habjax.prediction import Flight, Launch, build
    from habjax.winds.cusf_dat import read_cusf_dat

    t0 = time.perf_counter()
    wind = read_cusf_dat(DATA)
    load_s = time.perf_counter() - t0
    if mode == "standard":
        flight = Flight(ascent_rate_m_s=5.0, burst_altitude_m=30000.0, descent_rate_m_s=5.0)
        extra: dict = {}
    else:
        flight = Flight(**PHYSICS_VEHICLE)
        extra = {"turbulence": True}
    b = build(Launch(**LAUNCH), flight, wind, dt_s=dt, wind_error=True, **extra)
    unc = ensemble.Uncertainty()
    unc_arr = unc.as_arrays(b.params.launch_lat_deg.dtype)
    key = jax.random.PRNGKey(0)
    chunk_arg = chunk if chunk > 0 else None
    size = ensemble.chunk_size_for(n) if chunk_arg is None else min(chunk, n)
    size = min(size, 1 << max(n - 1, 0).bit_length())  # as run_ensemble rounds
    idx = jax.numpy.arange(size, dtype=jax.numpy.int32)
    t0 = time.perf_counter()
    ensemble._chunk.lower(b.params, unc_arr, key, idx, b.env, b.cfg, 1).compile()
    compile_s = time.perf_counter() - t0
    # First run (also fills the jit cache of run_ensemble), then timed warm runs.
    run = ensemble.run_ensemble(b.params, b.env, b.cfg, n, key=0, chunk_size=chunk_arg)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run = ensemble.run_ensemble(b.params, b.env, b.cfg, n, key=0, chunk_size=chunk_arg)
        times.append(time.perf_counter() - t0)
    warm = min(times)
    r = run.results
    member_steps = float(np.sum(r.flight_time_s) / dt)
    return {
        "mode": mode,
        "members": n,
        "chunk": run.chunk_size,
        "dt_s": dt,
        "wind_load_s": round(load_s, 3),
        "compile_s": round(compile_s, 3),
        "warm_s": round(warm, 4),
        "per_member_us": round(1e6 * warm / n, 2),
        "member_steps_per_s": round(member_steps / warm),
        "mean_flight_time_s": round(float(np.mean(r.flight_time_s)), 1),
        "fraction_landed": float(np.mean(r.landed)),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
        "load_average": round(os.getloadavg()[0], 2),
        "devices": jax.device_count(),
        "backend": jax.default_backend(),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N <= 10^4 only")
    ap.add_argument("--one", nargs=5, metavar=("MODE", "N", "CHUNK", "DT", "REPEATS"))
    args = ap.parse_args()
    if args.one:
        mode, n, chunk, dt, rep = args.one
        print(json.dumps(_one(mode, int(n), int(chunk), float(dt), int(rep))))
        return 0
    if not DATA.exists():
        print(f"shared data not found: {DATA}", file=sys.stderr)
        return 2
    dts = {"standard": 60.0, "physics": 10.0}
    sizes = [1, 1000, 10_000] + ([] if args.quick else [100_000])
    cases = [
        (m, n, 0, dts[m], 3 if n <= 10_000 else 1) for m in ("standard", "physics") for n in sizes
    ]
    if not args.quick:
        cases.append(("standard", 1_000_000, 0, dts["standard"], 1))
    rows = []
    header = f"{'mode':9s} {'N':>8s} {'chunk':>7s} {'dt':>4s} {'compile s':>9s} {'warm s':>8s}"
    header += f" {'us/member':>10s} {'Msteps/s':>9s} {'RSS MB':>8s} {'load':>5s}"
    print(header)
    for mode, n, chunk, dt, rep in cases:
        cmd = [sys.executable, __file__, "--one", mode, str(n), str(chunk), str(dt), str(rep)]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=os.environ.copy())
        if proc.returncode != 0:
            print(f"{mode} N={n}: failed\n{proc.stderr[-2000:]}", file=sys.stderr)
            return 1
        row = json.loads(proc.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(
            f"{mode:9s} {n:8d} {row['chunk']:7d} {dt:4.0f} {row['compile_s']:9.2f}"
            f" {row['warm_s']:8.3f} {row['per_member_us']:10.1f}"
            f" {row['member_steps_per_s'] / 1e6:9.2f} {row['peak_rss_mb']:8.0f}"
            f" {row['load_average']:5.1f}",
            flush=True,
        )
    OUT.parent.mkdir(parents=True, exist_ok=True)
    tmp = OUT.with_suffix(".tmp")
    tmp.write_text(
        json.dumps(
            {"machine": os.uname().nodename, "cpus": os.cpu_count(), "results": rows}, indent=2
        )
    )
    tmp.replace(OUT)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
