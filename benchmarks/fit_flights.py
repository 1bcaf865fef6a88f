"""The joint fit of habjax's vertical model to the six 1500 g EOSS flights: one command.

Run from the repository root: ``python benchmarks/fit_flights.py [--quick]``.
Data: ``../shared/data/flights/eoss``: the six 1 Hz flights of 1500 g hydrogen balloons.
The seventh flight there, EOSS-338 (3000 g), is left out on purpose: it is the check that
the default fitted here transfers to a balloon it was not fitted on
(``benchmarks/validate_flights.py``).

Fits (habjax.fit: multiple shooting through the engine's step, Huber loss, L-BFGS-B on
``jax.value_and_grad``, Laplace uncertainties; settings in the JSON):

* ``joint``: all six flights, one drag-crisis ascent Cd(Re) curve and one CdA altitude
  slope, per-flight fill and CdA_0: the values habjax documents as its defaults;
* ``per_flight``: every flight on its own (one fit each);
* ``joint_constant_cd`` and ``joint_constant_cda``: the joint fit with a constant
  ascent Cd, and with a constant CdA (do the data ask for Cd(Re) / CdA(z)?);
* ``loo``: leave-one-out joint fits (fit on five flights), for
  ``benchmarks/validate_flights.py``;
* ``effective_constant``: per flight, the constant Cd that reproduces the observed time
  to burst with the logged fill, and the constant CdA that reproduces the descent time
  (steady motion in US76 air; closed form, habjax.fit);
* ``baro_check``: the logged barometric pressure over US76 at burst, and what it would
  change in the burst diameter (``D ~ p^-1/3``).

Writes ``benchmarks/results/fit.json`` and prints the tables; the full run also writes the
package data file ``habjax/data/fitted_vehicle.json`` (the joint fit's shared Cd(Re) curve
and CdA slope, rounded to 3 decimals) that habjax's physics defaults load.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from habjax import drag, fit  # noqa: E402
from habjax.atmosphere import standard_atmosphere  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DATA = (REPO / ".." / "shared" / "data" / "flights" / "eoss").resolve()
RESULTS = REPO / "benchmarks" / "results" / "fit.json"
# The package data file the defaults load (habjax.drag.fitted_vehicle).
VEHICLE_DATA = REPO / "habjax" / "data" / "fitted_vehicle.json"
_DATA_DECIMALS = 3  # shipped precision: a tenth of the fitted 1-sigma or finer


def write_vehicle_data(documented: dict[str, object], path: Path = VEHICLE_DATA) -> None:
    """Write the joint fit's shared values (rounded) as the package data file, atomically."""
    keys = ("cd_subcritical", "cd_supercritical", "log10_re_critical", "width_decades")
    value = lambda k: round(float(documented[k]["value"]), _DATA_DECIMALS)  # type: ignore[index]
    old = json.loads(path.read_text("utf-8")) if path.exists() else {}
    data = {
        "description": old.get("description", "Vehicle values fitted to the EOSS flights."),
        "source": "benchmarks/results/fit.json",
        "balloon_drag": {"law": "CrisisCd", **{k: value(k) for k in keys}},
        "parachute": {"cda_slope": value("cda_slope")},
    }
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n", "utf-8")
    tmp.replace(path)
    print(f"wrote {path}")


def _baro_check(fl: fit.FlightData) -> dict[str, float]:
    tel, ph = fl.tel, fl.phases
    i = ph.burst_index
    lo, hi = max(i - 30, 0), i + 1
    p = np.nanmedian(tel.pressure_pa[lo:hi]) if tel.pressure_pa is not None else math.nan
    z = float(np.median(tel.alt_m[lo:hi]))
    p_std = float(standard_atmosphere(np.float64(z)).pressure)
    return {
        "alt_m": z,
        "baro_pa": float(p),
        "us76_pa": p_std,
        "ratio": float(p / p_std),
        "burst_diameter_factor": float((p / p_std) ** (-1.0 / 3.0)),
    }


def _summary(res: fit.FitResult) -> dict[str, object]:
    """The joint values as the documented defaults (shared curve, per-flight spread)."""
    v, s = res.values, res.sigmas
    out: dict[str, object] = {}
    for k in res.shared:
        out[k] = {"value": float(v[k][0]), "sigma": float(s[k][0])}
    for k in ("fill", "cda0_m2", "descent_rate_sl_m_s", "burst_diameter_m", "free_lift_kg"):
        a = np.asarray(v[k])
        out[k] = {
            "per_flight": a.tolist(),
            "sigma_per_flight": np.asarray(s[k]).tolist(),
            "mean": float(a.mean()),
            "sd_between_flights": float(a.std(ddof=1)) if a.size > 1 else 0.0,
        }
    per_kg = np.asarray(v["cda0_m2"]) / np.asarray(res.payload_mass_kg)
    out["cda0_per_kg_payload_m2_kg"] = {
        "per_flight": per_kg.tolist(),
        "geometric_mean": float(np.exp(np.mean(np.log(per_kg)))),
    }
    return out


def _rms_summary(res: fit.FitResult) -> dict[str, float]:
    """Vertical-speed RMS over all flights (pooled per flight, then averaged)."""
    keys = sorted({k for d in res.rms.values() for k in d if k.endswith("_vz_m_s")})
    return {k: float(np.mean([d[k] for d in res.rms.values() if k in d])) for k in keys}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--quick",
        action="store_true",
        help="coarse settings (dt 8 s, 15 min segments) and no LOO: a smoke run",
    )
    args = ap.parse_args()
    t_all = time.perf_counter()
    flights = [f for f in fit.load_eoss_flights(DATA) if f.balloon_mass_kg < 2.0]  # 1500 g
    names = [f.name for f in flights]
    settings = fit.FitSettings()
    if args.quick:
        settings = fit.FitSettings(dt_s=8.0, segment_s=900.0, sample_s=15.0, max_iter=100)
    out: dict[str, object] = {
        "command": "python benchmarks/fit_flights.py" + (" --quick" if args.quick else ""),
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "jax": jax.__version__,
            "devices": [str(d) for d in jax.devices()],
        },
        "flights": names,
        "data": "../shared/data/flights/eoss (PROVENANCE.md)",
        "reference_cds": {**fit.REFERENCE_CDS, "habjax_default": drag.BALLOON_CD_ASCENT_DEFAULT},
    }

    def run(
        label: str, fls: list[fit.FlightData], st: fit.FitSettings, joint: bool, **kw: object
    ) -> fit.FitResult:
        t = time.perf_counter()
        res = fit.fit_flights(fls, st, joint=joint, **kw)  # type: ignore[arg-type]
        print(
            f"[{label}] {time.perf_counter() - t:.0f} s, {res.n_iterations} iterations, "
            f"{res.message}; at bounds: {res.at_bounds or 'none'}"
        )
        return res

    joint = run("joint", flights, settings, True)
    print(fit.format_table(joint))
    out["joint"] = joint.to_dict()
    out["documented_default"] = _summary(joint)
    out["joint_rms_mean"] = _rms_summary(joint)

    per = run("per_flight", flights, settings, False, references=False)
    print(fit.format_table(per))
    out["per_flight"] = per.to_dict()

    # A constant Cd with free fills is degenerate (each fill sets its flight's free lift
    # over Cd): compare it at the logged fill (prior 0.5 %).
    const_cd = fit.FitSettings(
        **{**settings.__dict__, "cd_model": "constant", "fill_prior_frac": 0.005}
    )
    jc = run("joint_constant_cd", flights, const_cd, True, references=False)
    print(fit.format_table(jc))
    out["joint_constant_cd"] = jc.to_dict()

    const_cda = fit.FitSettings(**{**settings.__dict__, "cda_model": "constant"})
    jd = run("joint_constant_cda", flights, const_cda, True, uncertainty=False, references=False)
    out["joint_constant_cda"] = jd.to_dict()

    out["effective_constant"] = {
        f.name: {
            "cd_logged_fill": fit.effective_constant_cd(f),
            "cd_joint_fill": fit.effective_constant_cd(f, float(joint.values["fill"][i])),
            "cda_m2": fit.effective_constant_cda(f),
            "time_to_burst_s": f.phases.ascent_time_s,
            "descent_time_s": f.phases.landing_time_posix_s - f.phases.burst_time_posix_s,
        }
        for i, f in enumerate(flights)
    }
    out["baro_check"] = {f.name: _baro_check(f) for f in flights}

    loo: dict[str, object] = {}
    if not args.quick:
        n_seg = max(
            fit.build_segments([g for g in flights if g is not f], settings).n for f in flights
        )
        n_seg = -(-n_seg // 8) * 8
        for f in flights:
            train = [g for g in flights if g is not f]
            problem = fit.FitProblem.create(train, settings, joint=True, n_segments=n_seg)
            res = fit.fit_flights(problem, uncertainty=False, references=False)
            print(f"[loo without {f.name}] {res.wall_s:.0f} s, {res.n_iterations} iterations")
            pv = fit.prediction_values(res)  # the vehicle's CdA, whatever the payload
            loo[f.name] = {
                "fit": res.to_dict(),
                "new_flight_model": {
                    "cd_model": res.settings.cd_model,
                    "cd_params": [float(getattr(pv["law"], k)) for k in type(pv["law"]).fit_bounds],
                    **{k: pv[k] for k in ("fill", "cda0_m2", "cda_slope", "burst_diameter_m")},
                    "mean_free_lift_kg": float(np.mean(res.values["free_lift_kg"])),
                    "effective_constant_cd": float(
                        np.mean([fit.effective_constant_cd(g) for g in train])
                    ),
                    "effective_constant_cda_per_kg": float(
                        np.exp(
                            np.mean(
                                [
                                    math.log(fit.effective_constant_cda(g) / g.payload_mass_kg)
                                    for g in train
                                ]
                            )
                        )
                    ),
                },
            }
    out["loo"] = loo
    out["wall_s"] = time.perf_counter() - t_all

    print("\nMean vertical-speed RMS over the flights [m/s] (joint fit vs references):")
    for k, val in out["joint_rms_mean"].items():  # type: ignore[attr-defined]
        print(f"  {k}: {val:.2f}")
    print("\nEffective constant values (reproduce the observed times; logged fill):")
    for name, d in out["effective_constant"].items():  # type: ignore[attr-defined]
        print(f"  {name}: Cd {d['cd_logged_fill']:.3f}, CdA {d['cda_m2']:.2f} m^2")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=1))
    print(f"\nwrote {RESULTS} ({out['wall_s']:.0f} s)")
    if not args.quick:  # the defaults follow the full fit only
        write_vehicle_data(out["documented_default"])  # type: ignore[arg-type]


if __name__ == "__main__":
    main()
