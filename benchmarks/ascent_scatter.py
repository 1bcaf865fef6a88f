"""How much of a held-out flight's ascent-rate error the logged fill alone explains, and
how likely issue 15's ascent and burst goals are even for a predictor with no other error.

Run from the repository root after ``benchmarks/validate_flights.py``:
``python benchmarks/ascent_scatter.py [--fold EOSS-322]`` (a few minutes: no fit, it
reads the leave-one-out vehicles of ``benchmarks/results/validate_flights.json``).

1. The held-out fill error. In the fold that holds flight j out, the vehicle predicts
   j's fill (median at j's logged free-lift fraction, Student-t scale
   ``Population.predictive_sd``). j's own fill is what the fits of the *other* folds
   found for it as a training flight, put on this fold's level (the fill level and the
   Cd curve's level are degenerate, so each fold's fills carry a common factor: the
   median ratio of this fold's fills to that fold's over the flights both fitted), the
   median over those folds. Printed per flight: the log error, its z (over the
   predictive sd), and the ascent sensitivity ``d ln v / d ln fill = 0.5 (L + m_b) /
   (L - m_p)`` (v ~ sqrt(free lift); L the neck lift, m_b, m_p the balloon and payload
   masses), whose product (negated: predicted minus observed) is the ascent error the
   fill alone makes.
2. The model at the training flights' own values (``--fold``): each training flight of
   that fold flown forward by the engine (``integrate.simulate``, its own ascent winds,
   the fold's drag law, its fitted fill, CdA and burst diameter): its ascent rate
   against the observed one.

3. The goals at best. A predictor whose only error is one irreducible scatter: the
   ascent's, the held-out fill's (its fold's Student-t predictive, times the ascent
   sensitivity of part 1); the burst altitude's, the normal burst diameter's (its fold's
   Student-t predictive of the log ratio, times ``dz / d ln D`` at the observed burst:
   a burst at ambient temperature has ``ln D = (ln T - ln p) / 3 + const``, US76).
   Printed: each flight's chance to fall within the goal (ascent 5 %, burst 0.5 km on
   the normal bursts) and the chance that every flight does.

Writes ``benchmarks/results/ascent_scatter.json`` and prints the tables.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import validate_flights as vf  # noqa: E402

from habjax import drag, fit, learned  # noqa: E402
from habjax.balloon import us76_air  # noqa: E402
from habjax.integrate import simulate  # noqa: E402

RESULTS = vf.REPO / "benchmarks" / "results" / "ascent_scatter.json"
ASCENT_GOAL_FRAC, BURST_GOAL_M = 0.05, 500.0  # issue 15's goals


def held_out_fill_errors(loo: dict[str, Any]) -> dict[str, dict[str, float]]:
    """Part 1 of the module docstring, per held-out flight."""
    folds = {n: {x["name"]: x for x in f["learned_vehicle"]["flights"]} for n, f in loo.items()}
    out: dict[str, dict[str, float]] = {}
    for j, rec in loo.items():
        veh = learned.LearnedVehicle.from_json(rec["learned_vehicle"])
        own = []
        for other, rows in folds.items():
            if other == j or j not in rows:
                continue
            shared = [i for i in folds[j] if i in rows]
            level = float(np.median([folds[j][i]["fill"] / rows[i]["fill"] for i in shared]))
            own.append(rows[j]["fill"] * level)
        row = next(iter(r for r in folds.values() if j in r))[j]
        big_l, mb, mp = row["neck_lift_kg"], row["balloon_mass_kg"], row["payload_mass_kg"]
        phi = learned.free_lift_fraction(big_l, mb, mp)
        err = math.log(float(np.median(own)) / veh.fill.center_at(phi))
        sens = 0.5 * (big_l + mb) / (big_l - mp)
        out[j] = {
            "free_lift_fraction": phi,
            "log_fill_error": err,
            "z": err / veh.fill.predictive_sd(phi),
            "ascent_sensitivity": sens,
            "ascent_error_from_fill_frac": -sens * err,  # predicted minus observed
            "vehicle_ascent_error_frac": rec["vehicle"]["ascent_rate_m_s"]["error_frac"],
        }
    return out


def goals_at_best(loo: dict[str, Any], part1: dict[str, dict[str, float]]) -> dict[str, Any]:
    """Part 3 of the module docstring."""

    def ln_d(z: float) -> float:  # a burst at ambient temperature, up to a constant
        t, p, _, _ = us76_air(np.asarray(z, float))
        return (math.log(float(t)) - math.log(float(p))) / 3.0

    ascent, burst = {}, {}
    for j, rec in loo.items():
        veh = learned.LearnedVehicle.from_json(rec["learned_vehicle"])
        phi = part1[j]["free_lift_fraction"]
        sd = part1[j]["ascent_sensitivity"] * veh.fill.predictive_sd(phi)
        ascent[j] = float(2.0 * stats.t.cdf(ASCENT_GOAL_FRAC / sd, veh.fill.dof) - 1.0)
        if rec["early_burst"]:
            continue
        b = veh.burst
        z = rec["observed"]["burst_alt_m"]
        dz_dln_d = 200.0 / (ln_d(z + 100.0) - ln_d(z - 100.0))
        sd_m = dz_dln_d * b.sd * math.sqrt(1.0 + 1.0 / b.n_eff)
        burst[j] = {
            "dz_dln_diameter_m": dz_dln_d,
            "sd_m": sd_m,
            "p_within": float(2.0 * stats.t.cdf(BURST_GOAL_M / sd_m, b.dof) - 1.0),
        }
    return {
        "ascent_p_within": ascent,
        "ascent_p_all": float(np.prod(list(ascent.values()))),
        "burst": burst,
        "burst_p_all": float(np.prod([r["p_within"] for r in burst.values()])),
    }


def forward_at_own_values(loo: dict[str, Any], fold: str) -> dict[str, dict[str, float]]:
    """Part 2 of the module docstring: the training flights of ``fold``."""
    flights = {f.name: f for f in fit.load_eoss_flights(vf.DATA)}
    veh = learned.LearnedVehicle.from_json(loo[fold]["learned_vehicle"])
    sim = eqx.filter_jit(simulate)
    out: dict[str, dict[str, float]] = {}
    for row in veh.flights:
        fl = flights[row["name"]]
        obs = vf.observed(fl)
        wind = vf.flight_derived_wind(fl.tel, "ascent", phases=fl.phases)
        params, env, cfg = vf._built(
            fl, wind, row["cda0_m2"], row["burst_diameter_m"], obs["landing_alt_m"]
        )
        dt = params.launch_lat_deg.dtype
        p = eqx.tree_at(
            lambda q: q.vehicle.balloon.drag,
            params,
            drag.CrisisCd(*jnp.asarray(veh.drag_values, dt)),
        )
        p = eqx.tree_at(
            lambda q: q.vehicle.balloon.gas_moles, p, p.vehicle.balloon.gas_moles * row["fill"]
        )
        r = sim(p, env, cfg)
        v = (float(r.burst_alt_m) - fl.phases.launch_alt_m) / float(r.burst_t_s)
        out[row["name"]] = {
            "ascent_rate_m_s": v,
            "observed_m_s": obs["ascent_rate_m_s"],
            "error_frac": v / obs["ascent_rate_m_s"] - 1.0,
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fold", default="EOSS-322", help="the fold whose training flights fly")
    ap.add_argument("--no-forward", action="store_true", help="part 1 only (seconds)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    loo = json.loads(vf.RESULTS.read_text())["flights"]
    part1 = held_out_fill_errors(loo)
    print(
        "| held out | free-lift fraction | log fill error | z | d ln v / d ln fill | "
        "ascent error from the fill | vehicle ascent error |"
    )
    print("|---|---|---|---|---|---|---|")
    for j, r in part1.items():
        print(
            f"| {j} | {r['free_lift_fraction']:.3f} | {100 * r['log_fill_error']:+.1f} % | "
            f"{r['z']:+.2f} | {r['ascent_sensitivity']:.2f} | "
            f"{100 * r['ascent_error_from_fill_frac']:+.1f} % | "
            f"{100 * r['vehicle_ascent_error_frac']:+.1f} % |"
        )
    errs = np.array([r["log_fill_error"] for r in part1.values()])
    zs = np.array([r["z"] for r in part1.values()])
    from_fill = np.array([r["ascent_error_from_fill_frac"] for r in part1.values()])
    summary = {
        "rms_log_fill_error": float(np.sqrt(np.mean(errs**2))),
        "rms_z": float(np.sqrt(np.mean(zs**2))),
        "rms_ascent_error_from_fill_frac": float(np.sqrt(np.mean(from_fill**2))),
    }
    print(
        f"rms: log fill error {100 * summary['rms_log_fill_error']:.1f} %, z "
        f"{summary['rms_z']:.2f}, ascent error from the fill alone "
        f"{100 * summary['rms_ascent_error_from_fill_frac']:.1f} %"
    )
    best = goals_at_best(loo, part1)
    for j, pa in best["ascent_p_within"].items():
        b = best["burst"].get(j)
        tail = (
            f"burst sd {b['sd_m'] / 1e3:.2f} km (dz/dlnD {b['dz_dln_diameter_m'] / 1e3:.1f} km),"
            f" P(within 0.5 km) {b['p_within']:.2f}"
            if b
            else "early burst"
        )
        print(f"at best, {j}: P(ascent within 5 %) {pa:.2f}; {tail}")
    print(
        f"at best, every flight: P(ascent within 5 %) {best['ascent_p_all']:.3f}; "
        f"P(every normal burst within 0.5 km) {best['burst_p_all']:.1e}"
    )
    out: dict[str, Any] = {
        "command": "python benchmarks/ascent_scatter.py"
        + (" --no-forward" if args.no_forward else f" --fold {args.fold}"),
        "held_out_fill": part1,
        "summary": summary,
        "goals_at_best": best,
    }
    if not args.no_forward:
        part2 = forward_at_own_values(loo, args.fold)
        out["forward_at_own_values"] = {"fold": args.fold, "flights": part2}
        for name, r in part2.items():
            print(
                f"{args.fold} fold, {name} flown at its own fitted values: ascent "
                f"{r['ascent_rate_m_s']:.3f} m/s (observed {r['observed_m_s']:.3f}, "
                f"{100 * r['error_frac']:+.1f} %)",
                flush=True,
            )
    out["wall_s"] = time.perf_counter() - t0
    tmp = RESULTS.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=1))
    tmp.replace(RESULTS)
    print(f"wrote {RESULTS} ({out['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
