"""Physics-mode step size: the ensemble's mean landing at dt 10/20/30 s against dt 1 s.

The rows at dt 10/20/30 s run as built by default (the climb above 15 km in 3 dt steps,
``Config.stratosphere_step_factor``); the dt 1 s reference and a dt 30 s row run at one
step throughout (factor 1).

10^3 members of the benchmark's k1500 flight with turbulence and wind error on the real
GFS 0.5 deg winds (``../shared/data/winds/gfs-2026050118z``), float32 as the CLI runs
it. Each member draws the same vehicle and
launch perturbations at every step size (the same key), but its per-step noise (gusts,
wind error: one draw per step) differs, so two runs' landings differ by the step's
error plus sampling error. Reported: the distance between the two means
(``mean_vs_dt1_m``), and the paired mean of the members' landing differences
(``paired_mean_m``) with its standard error (``paired_se_m``: std / sqrt(n) of the
north and east differences, in quadrature). Issue 12's goal: within 100 m of dt 1 s.

    python benchmarks/physics_dt.py [N]      # N members (default 1000)

Writes ``benchmarks/results/physics_dt.json``.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
from flights import LAUNCH, PHYSICS_VEHICLE  # benchmarks/flights.py

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "winds" / "gfs-2026050118z"
OUT = ROOT / "benchmarks" / "results" / "physics_dt.json"
EARTH_R_M = 6371008.8  # mean Earth radius [m], for metre offsets of nearby points


def _landings(
    wind, dt: float, factor: float | None, n: int
) -> tuple[np.ndarray, np.ndarray, float, float]:
    from habjax import ensemble
    from habjax.prediction import Flight, Launch, build

    b = build(
        Launch(**LAUNCH),
        Flight(**PHYSICS_VEHICLE),
        wind,
        dt_s=dt,
        wind_error=True,
        turbulence=True,
        **({} if factor is None else {"stratosphere_step_factor": factor}),
    )
    t0 = time.perf_counter()
    run = ensemble.run_ensemble(b.params, b.env, b.cfg, n, key=0)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    run = ensemble.run_ensemble(b.params, b.env, b.cfg, n, key=0)
    warm = time.perf_counter() - t0
    r = run.results
    ll = np.stack([np.asarray(r.land_lat_deg, float), np.asarray(r.land_lon_deg, float)], 1)
    return ll, np.asarray(r.landed), first, warm


def main() -> int:
    if not DATA.exists():
        print(f"shared data not found: {DATA}", file=sys.stderr)
        return 2
    from habjax.winds.cusf_dat import read_cusf_dat

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    wind = read_cusf_dat(DATA)
    lat0 = math.radians(LAUNCH["latitude_deg"])
    to_m = np.array([EARTH_R_M * math.pi / 180.0, EARTH_R_M * math.pi / 180.0 * math.cos(lat0)])
    rows, ref = [], None
    for dt, factor in ((1.0, 1.0), (10.0, None), (20.0, None), (30.0, None), (30.0, 1.0)):
        ll_all, landed, first, warm = _landings(wind, dt, factor, n)
        xy_all = ll_all * to_m  # north, east [m] (a flat map around the launch latitude)
        xy, ll = xy_all[landed], ll_all[landed]
        mean = xy.mean(0)
        row = {
            "dt_s": dt,
            "stratosphere_step_factor": 3.0 if factor is None else factor,
            "members_landed": len(xy),
            "mean_lat_deg": float(ll[:, 0].mean()),
            "mean_lon_deg": float(ll[:, 1].mean()),
            "spread_m": [round(float(s), 1) for s in xy.std(0, ddof=1)],
            "first_s": round(first, 2),
            "warm_s": round(warm, 3),
        }
        if ref is None:
            ref = (mean, xy_all, landed)
        else:
            both = landed & ref[2]
            diff = xy_all[both] - ref[1][both]
            se = diff.std(0, ddof=1) / math.sqrt(len(diff))
            row["mean_vs_dt1_m"] = round(float(np.hypot(*(mean - ref[0]))), 1)
            row["paired_mean_m"] = round(float(np.hypot(*diff.mean(0))), 1)
            row["paired_se_m"] = round(float(np.hypot(*se)), 1)
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = {
        "members": n,
        "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "load_average": round(os.getloadavg()[0], 2),
        "rows": rows,
    }
    OUT.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
