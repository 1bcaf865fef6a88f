"""habjax's constant-rate mode against CUSF Tawhiri 0.2.0 on the same real GFS winds.

For several launches inside ``../shared/data/winds/gfs-2026050118z`` (ascent 5 m/s,
burst 30 km, descent 5 m/s, ground 0 m as Tawhiri without an elevation dataset), prints
Tawhiri's landing, habjax's, and the distance between them, in two settings:

* ``compat``: ``earth_model="sphere", density_model="tawhiri"`` (Tawhiri's sphere of
  radius 6371009 m and its NASA Glenn density for the descent rate): the same model, so
  the distance measures the engine and the wind interpolation alone;
* ``default``: habjax's defaults (WGS84 ellipsoid, US76 density). The difference is then
  dominated by the Earth model (0.2-0.3 % of the range);
* ``ascent120``: ``compat`` with the constant-rate climb in steps of 120 s
  (``ascent_dt_s``; the descent keeps 60 s): its distance to Tawhiri and to ``compat``.

Also times both, interleaved in the same run (three rounds, the best of each): Tawhiri
per trajectory (its median over the launches, each the best of 5 repeats) and habjax
per trajectory in an ensemble of ``--members`` members (default 10^5, issue 12's size;
warm, compile excluded, the library's default chunk size), at dt 60 s throughout and
with the 120 s climb. The ensemble runs on as many CPU devices as ``habjax predict``
asks for (one per usable core, ``habjax.startup.use_cpu_cores``: the chunks spread over
them; ``--devices 1`` for one), Tawhiri's solves on one core each, as each is run.
Writes ``benchmarks/results/vs_tawhiri.json``. Needs Tawhiri (see tawhiri_reference.py).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import tawhiri_reference as tr  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "winds" / "gfs-2026050118z"
OUT = ROOT / "benchmarks" / "results" / "vs_tawhiri.json"
SETTINGS = {
    "compat": {"earth_model": "sphere", "density_model": "tawhiri"},
    "default": {},
    # Tawhiri's model with the constant-rate climb in steps of 120 s (descent 60 s).
    "ascent120": {"earth_model": "sphere", "density_model": "tawhiri", "ascent_dt_s": 120.0},
}


def compare(launches=tr.EXAMPLE_LAUNCHES, dt_s: float = 60.0, wind=None) -> list[dict]:
    """Landings of Tawhiri and habjax (both settings) for each launch."""
    import habjax
    from habjax.prediction import parse_time
    from habjax.winds.cusf_dat import read_cusf_dat

    wind = read_cusf_dat(DATA) if wind is None else wind
    runs = tr.run_tawhiri(launches, tr.convert_dat_to_tawhiri(DATA), repeats=5)
    rows = []
    for launch, run in zip(launches, runs, strict=True):
        la = habjax.Launch(
            launch["launch_latitude"],
            launch["launch_longitude"],
            launch["launch_altitude"],
            launch["launch_datetime"],
        )
        fl = habjax.Flight(
            ascent_rate_m_s=launch["ascent_rate"],
            burst_altitude_m=launch["burst_altitude"],
            descent_rate_m_s=launch["descent_rate"],
            ground_altitude_m=0.0,
        )
        t_lat, t_lon = run.landing["latitude"], run.landing["longitude"]
        t_lon = (t_lon + 180.0) % 360.0 - 180.0
        row = {
            "launch": {
                k: launch[k] for k in ("launch_latitude", "launch_longitude", "launch_datetime")
            },
            "tawhiri": {
                "latitude": t_lat,
                "longitude": t_lon,
                "flight_time_s": run.landing["time_s"] - parse_time(launch["launch_datetime"]),
                "wall_time_s": run.wall_time_s,
            },
            "range_km": tr.great_circle_m(
                launch["launch_latitude"], launch["launch_longitude"], t_lat, t_lon
            )
            / 1000.0,
        }
        for name, cfg in SETTINGS.items():
            p = habjax.predict(la, fl, wind, dt_s=dt_s, save_every=0, **cfg)
            land = p.landing
            row[name] = {
                "latitude": land["latitude"],
                "longitude": land["longitude"],
                "flight_time_s": land["time_s"],
                "distance_m": tr.great_circle_m(land["latitude"], land["longitude"], t_lat, t_lon),
            }
        if "ascent120" in row:
            a, c = row["ascent120"], row["compat"]
            a["from_compat_m"] = tr.great_circle_m(
                a["latitude"], a["longitude"], c["latitude"], c["longitude"]
            )
        rows.append(row)
    return rows


def _habjax_ensemble(n: int, dt_s: float, wind, **cfg) -> tuple[dict, object]:
    """A warm n-member constant-rate ensemble's timing function (compiled here)."""
    import habjax

    la = habjax.Launch(38.0, -77.0, 0.0, "2026-05-01T18:00:00Z")
    fl = habjax.Flight(ground_altitude_m=0.0)
    b = habjax.build(la, fl, wind, dt_s=dt_s, wind_error=True, **cfg)
    run = lambda: habjax.run_ensemble(b.params, b.env, b.cfg, n, key=0)
    t0 = time.perf_counter()
    chunk = run().chunk_size
    info = {"members": n, "chunk": chunk, "dt_s": dt_s, **cfg}
    return info | {"first_s": time.perf_counter() - t0}, run


#: habjax's ensembles timed: the defaults (dt 60 s throughout, as Tawhiri) and the
#: 120 s constant-rate climb (``Config.ascent_dt_s``).
ENSEMBLES = {"dt60": {}, "ascent120": {"ascent_dt_s": 120.0}}


def time_interleaved(
    n: int, wind, rounds: int = 3, dt_s: float = 60.0
) -> tuple[float, dict[str, dict]]:
    """Tawhiri's per-trajectory time and habjax's ensemble timings, alternated."""
    runs = {k: _habjax_ensemble(n, dt_s, wind, **cfg) for k, cfg in ENSEMBLES.items()}
    dat = tr.convert_dat_to_tawhiri(DATA)
    tw, best = np.inf, dict.fromkeys(runs, np.inf)
    for _ in range(rounds):
        solves = tr.run_tawhiri(tr.EXAMPLE_LAUNCHES, dat, repeats=5)
        tw = min(tw, float(np.median([min(r.wall_times_s) for r in solves])))
        for k, (_, run) in runs.items():
            t0 = time.perf_counter()
            run()
            best[k] = min(best[k], time.perf_counter() - t0)
    out = {
        k: info | {"warm_s": best[k], "per_trajectory_s": best[k] / n}
        for k, (info, _) in runs.items()
    }
    return tw, out


def main() -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=100_000, help="habjax ensemble size")
    ap.add_argument(
        "--devices", type=int, default=0, help="CPU devices (0: one per usable core, as the CLI)"
    )
    args = ap.parse_args()
    if args.devices < 0:
        print("--devices: must be >= 0", file=sys.stderr)
        return 2
    import jax

    from habjax.startup import CPU_DEVICES_ENV, use_cpu_cores

    if args.devices:
        os.environ[CPU_DEVICES_ENV] = str(args.devices)
    use_cpu_cores(-(-args.members // 10_000))
    devices = len(jax.devices("cpu"))
    if not DATA.exists():
        print(f"shared data not found: {DATA}", file=sys.stderr)
        return 2
    from habjax.winds.cusf_dat import read_cusf_dat

    wind = read_cusf_dat(DATA)
    rows = compare(wind=wind)
    print(
        f"{'launch':>28s} {'range km':>8s} {'Tawhiri landing':>22s}"
        f" {'compat m':>9s} {'default m':>9s} {'asc120 m':>9s}"
    )
    for r in rows:
        la = r["launch"]
        print(
            f"{la['launch_latitude']:6.2f} {la['launch_longitude']:7.2f} "
            f"{la['launch_datetime'][5:16]:>13s} {r['range_km']:8.1f} "
            f"{r['tawhiri']['latitude']:10.4f} {r['tawhiri']['longitude']:10.4f} "
            f"{r['compat']['distance_m']:9.0f} {r['default']['distance_m']:9.0f}"
            f" {r['ascent120']['distance_m']:9.0f}"
        )
    tw, ens = time_interleaved(args.members, wind)
    print(f"Tawhiri: {tw * 1e3:.3f} ms per trajectory (median of the launches)")
    for k, e in ens.items():
        print(
            f"habjax {k:9s}: {e['per_trajectory_s'] * 1e6:.1f} us per trajectory in a"
            f" {e['members']}-member ensemble (chunks of {e['chunk']}, {e['warm_s']:.3f} s"
            f" warm, {devices} CPU device(s)): {tw / e['per_trajectory_s']:.1f}x"
        )
    print(f"load average {os.getloadavg()[0]:.1f}")
    summary = {
        "max_distance_compat_m": max(r["compat"]["distance_m"] for r in rows),
        "max_distance_default_m": max(r["default"]["distance_m"] for r in rows),
        "max_distance_ascent120_m": max(r["ascent120"]["distance_m"] for r in rows),
        "max_ascent120_from_compat_m": max(r["ascent120"]["from_compat_m"] for r in rows),
        "tawhiri_per_trajectory_s": tw,
        "habjax_ensemble": ens["dt60"],
        "speedup_per_trajectory": tw / ens["dt60"]["per_trajectory_s"],
        "habjax_ensemble_ascent120": ens["ascent120"],
        "speedup_per_trajectory_ascent120": tw / ens["ascent120"]["per_trajectory_s"],
        "load_average": os.getloadavg()[0],
        "cpu_devices": devices,
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    tmp = OUT.with_suffix(".tmp")
    tmp.write_text(json.dumps({"launches": rows, "summary": summary}, indent=2))
    tmp.replace(OUT)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
