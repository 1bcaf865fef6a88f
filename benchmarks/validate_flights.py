"""Calibration of habjax's ensembles on the seven EOSS flights, leave one flight out.

Run from the repository root: ``python benchmarks/validate_flights.py [--members N]``
(a few minutes on two cores: seven joint fits and 28 ensembles).

For every held-out flight: the joint fit (habjax.fit, default settings, Laplace
uncertainty) on the *other six* flights is turned into a vehicle (habjax.learned:
drag-law covariance, hierarchical fill and parachute-CdA populations with Student-t
predictive laws, a burst-diameter ratio to the catalogue nominal with an early-burst
part and a normal part whose family, Weibull, log-normal or normal, the training flights
choose by likelihood (habjax.burst_law), drawn averaged over its parameters' posterior),
and the
held-out flight is predicted as an ensemble
from its logged neck lift, payload and balloon mass, launched at its logged launch
point and time, in its own ascent-derived winds (habjax.winds.flight.flight_derived_wind,
the flight's barometer for air pressure; the ensemble's correlated wind error on), ground
at the observed landing elevation. Four vertical models side by side:

* ``default``: the shipped drag-crisis Cd(Re) (``habjax.drag.BALLOON_CD_FITTED``, fitted on
  the six 1500 g flights, so in-sample for them; EOSS-338, 3000 g, is out of sample),
  the catalogue burst diameter (Kaymont k1500 9.44 m, k3000 13.0 m), the parachute of the
  default 5 m/s sea-level descent rate, and the hand-set ``Uncertainty()`` spreads;
* ``constant_0.25``, ``constant_0.30``: the same with the CUSF constant ascent Cd band;
* ``vehicle``: the leave-one-out learned vehicle, its distributions sampled per member.

Quantities (observed from the log by habjax.io.segment_flight): mean ascent rate
(launch to burst, m/s), burst altitude, time to burst, descent time, landing point. For
each: the error of the ensemble mean (and of its median: the early-burst part pulls the
mean of the burst altitude down), the PIT (fraction of members below the observed
value), whether the central 50 % / 90 % member intervals hold the observed value, and for
the landing point the 50 % / 90 % KDE contours (habjax.dispersion). Coverage is pooled
over flights and quantities with its binomial standard error sqrt(p (1 - p) / n) at the
nominal p, and per quantity (which quantities miss) with the exact binomial probability
of its hits (loo_calibration.py); the members' joint ascent/burst spread behind the time
to burst, beside the held-out flights' errors (loo_calibration.time_to_burst_joint).

Writes ``benchmarks/results/validate_flights.json`` (with the SHA-256 of this script, which
tests/test_learned.py checks: edit the script, rerun it) and prints the tables; while it
runs, ``validate_flights.partial`` beside it holds the folds done so far (a failed run
leaves it; a finished one removes it, :func:`write_results`).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.path import Path as PolyPath  # noqa: E402
from scipy import stats  # noqa: E402

from habjax import balloon, drag, fit, learned, learned_flight, parachute  # noqa: E402
from habjax.atmosphere import G0_M_S2, standard_atmosphere, sutherland_viscosity  # noqa: E402
from habjax.dispersion import dispersion  # noqa: E402
from habjax.ensemble import Uncertainty, sample_member  # noqa: E402
from habjax.geodesy import to_local_m  # noqa: E402
from habjax.integrate import simulate  # noqa: E402
from habjax.prediction import Flight, Launch, build  # noqa: E402
from habjax.sphere import reynolds_number  # noqa: E402
from habjax.winds.flight import flight_derived_wind  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import loo_calibration as cal  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DATA = (REPO / ".." / "shared" / "data" / "flights" / "eoss").resolve()
RESULTS = REPO / "benchmarks" / "results" / "validate_flights.json"
# The script whose code path wrote the table (tests/test_learned.py checks the digest).
HASHED = ("benchmarks/validate_flights.py", "benchmarks/loo_calibration.py")
DT_S = 4.0
MAX_FLIGHT_S = 4.0 * 3600.0
MODELS = ("default", "constant_0.25", "constant_0.30", "vehicle")
QUANTITIES = ("ascent_rate_m_s", "burst_alt_m", "time_to_burst_s", "descent_time_s")
FILL_PRIOR = 0.15
_OUT_KEYS = ("burst_t_s", "burst_alt_m", "land_t_s", "land_lat_deg", "land_lon_deg", "landed")
EARLY_BURST = ("EOSS-323",)  # burst near 6 m, far below its siblings (PROVENANCE.md)


def source_hashes() -> dict[str, str]:
    """SHA-256 of the files whose code path produced the table."""
    return {p: hashlib.sha256((REPO / p).read_bytes()).hexdigest() for p in HASHED}


def observed(fl: fit.FlightData) -> dict[str, float]:
    ph = fl.phases
    return {
        "ascent_rate_m_s": (ph.burst_alt_m - ph.launch_alt_m) / ph.ascent_time_s,
        "burst_alt_m": ph.burst_alt_m,
        "time_to_burst_s": ph.ascent_time_s,
        "descent_time_s": ph.landing_time_posix_s - ph.burst_time_posix_s,
        "landing_lat_deg": float(fl.tel.lat_deg[ph.landing_index]),
        "landing_lon_deg": float(fl.tel.lon_deg[ph.landing_index]),
        "landing_alt_m": ph.landing_alt_m,
    }


def _nominal_burst_m(fl: fit.FlightData) -> float:
    assert fl.balloon is not None
    d = balloon.balloon_spec(fl.balloon).burst_diameter_m
    assert d is not None
    return d


def _built(fl: fit.FlightData, wind: Any, cda_m2: float, d_burst: float, ground_m: float):
    ph = fl.phases
    i = ph.launch_index
    launch = Launch(float(fl.tel.lat_deg[i]), float(fl.tel.lon_deg[i]), ph.launch_alt_m)
    flight = Flight(
        profile="physics",
        balloon_mass_kg=fl.balloon_mass_kg,
        burst_diameter_m=d_burst,
        gas=fl.gas,
        neck_lift_kg=fl.neck_lift_kg,
        payload_mass_kg=fl.payload_mass_kg,
        parachute_cda_m2=cda_m2,
        parachute_cda_slope=0.0,
        ground_altitude_m=ground_m,
        balloon_cd_model="fitted",  # a CrisisCd: every model below is one (its leaves)
    )
    b = build(launch, flight, wind, dt_s=DT_S, max_flight_time_s=MAX_FLIGHT_S, wind_error=True)
    return b.params, b.env, b.cfg


def ensemble(
    fl: fit.FlightData,
    wind: Any,
    model: str,
    veh: learned.LearnedVehicle,
    members: int,
    seed: int,
    ground_m: float,
) -> dict[str, np.ndarray]:
    """Members of one model (module docstring), drawn by the ensemble's own
    ``sample_member`` (with the learned vehicle's prior for ``vehicle``, as ``predict
    --vehicle`` does) and flown by the engine's ``simulate``. Every model of a flight
    runs through one compiled program (the model is data: the drag law's leaves)."""
    nominal_d = _nominal_burst_m(fl)
    cda_default = float(
        parachute.descent_rate_to_cda(Flight().descent_rate_m_s, fl.payload_mass_kg)
    )
    params, env, cfg = _built(fl, wind, cda_default, nominal_d, ground_m)
    cd = {"default": drag.BALLOON_CD_FITTED}.get(model)
    if cd is None:  # the CUSF constants; the vehicle's law is drawn from its prior
        c = float(model.split("_")[1]) if model != "vehicle" else 0.27
        cd = (c, c, 5.4, 0.15)  # a crisis with equal ends is the constant
    dtype = params.launch_lat_deg.dtype
    hand = eqx.tree_at(
        lambda p: p.vehicle.balloon.drag, params, drag.CrisisCd(*jnp.asarray(cd, dtype))
    )
    prior = veh.prior(
        fl.payload_mass_kg,
        nominal_d,
        free_lift_fraction=learned.free_lift_fraction(
            fl.neck_lift_kg, fl.balloon_mass_kg, fl.payload_mass_kg
        ),
    )
    # The vehicle's nominal gas is the logged amount times its median fill
    # (habjax.learned_flight.perturb_member draws the fill relative to it).
    fill0 = prior.mean()["fill"]
    learned_p = eqx.tree_at(
        lambda p: p.vehicle.balloon.gas_moles, hand, hand.vehicle.balloon.gas_moles * fill0
    )
    unc = Uncertainty()
    out = _members(
        hand,
        learned_p,
        env,
        cfg,
        unc.as_arrays(dtype),
        learned_flight.vehicle_uncertainty(unc).as_arrays(dtype),
        jax.random.PRNGKey(seed),
        prior,
        jnp.asarray(model == "vehicle"),
        jnp.arange(members),
    )
    return jax.device_get(out)


@eqx.filter_jit
def _members(
    hand: Any,
    learned_p: Any,
    env: Any,
    cfg: Any,
    unc_hand: dict[str, jax.Array],
    unc_vehicle: dict[str, jax.Array],
    key: jax.Array,
    prior: learned.VehiclePrior,
    use_vehicle: jax.Array,
    idx: jax.Array,
) -> dict[str, jax.Array]:
    def one(i: jax.Array) -> dict[str, jax.Array]:
        p_hand = sample_member(hand, unc_hand, key, i, 1)
        p_vehicle = sample_member(learned_p, unc_vehicle, key, i, 1, prior)
        p = jax.tree.map(lambda a, b: jnp.where(use_vehicle, b, a), p_hand, p_vehicle)
        r = simulate(p, env, cfg)
        return {k: getattr(r, k) for k in _OUT_KEYS}

    return jax.vmap(one)(idx)


def _contains(contours: list, lat: float, lon: float) -> dict[str, bool]:
    out = {}
    for c in contours:
        inside = any(
            PolyPath(p).contains_point((lat, lon)) for p in c.polygons_latlon if len(p) >= 3
        )
        out[f"p{round(100 * c.probability)}"] = bool(inside)
    return out


def score(e: dict[str, np.ndarray], obs: dict[str, float], launch_alt_m: float) -> dict[str, Any]:
    """Ensemble-mean error, PIT and interval hits per quantity; landing contours."""
    ok = np.asarray(e["landed"], bool) & np.isfinite(e["burst_t_s"])
    vals = {
        "ascent_rate_m_s": (e["burst_alt_m"] - launch_alt_m) / e["burst_t_s"],
        "burst_alt_m": e["burst_alt_m"],
        "time_to_burst_s": e["burst_t_s"],
        "descent_time_s": e["land_t_s"] - e["burst_t_s"],
    }
    out: dict[str, Any] = {"n_landed": int(ok.sum()), "n_members": int(ok.size)}
    for q, v in vals.items():
        x = np.asarray(v)[ok]
        o = obs[q]
        lo50, hi50, lo90, hi90 = np.quantile(x, [0.25, 0.75, 0.05, 0.95])
        out[q] = {
            "mean": float(x.mean()),
            "median": float(np.median(x)),
            "error": float(x.mean() - o),
            "median_error": float(np.median(x) - o),
            "error_frac": float((x.mean() - o) / o),
            "sd": float(x.std()),
            "pit": float(np.mean(x < o)),
            "in50": bool(lo50 <= o <= hi50),
            "in90": bool(lo90 <= o <= hi90),
        }
    out["time_to_burst_joint"] = cal.time_to_burst_joint(
        np.asarray(vals["ascent_rate_m_s"])[ok],
        np.asarray(e["burst_alt_m"])[ok] - launch_alt_m,
        np.asarray(e["burst_t_s"])[ok],
    )
    disp = dispersion(
        e["land_lat_deg"], e["land_lon_deg"], landed=ok, contour_probabilities=(0.5, 0.9)
    )
    ee, nn = to_local_m(
        np.asarray(obs["landing_lat_deg"]),
        np.asarray(obs["landing_lon_deg"]),
        disp.mean_lat_deg,
        disp.mean_lon_deg,
    )
    hit = _contains(disp.contours, obs["landing_lat_deg"], obs["landing_lon_deg"])
    out["landing"] = {
        "error_km": float(np.hypot(ee, nn)) / 1000.0,
        "cep50_km": disp.cep50_m / 1000.0,
        "in50": hit.get("p50", False),
        "in90": hit.get("p90", False),
    }
    return out


def implied_cd(fl: fit.FlightData) -> dict[str, np.ndarray]:
    """Along the ascent (1 min after launch to 10 s before burst, rising > 1 m/s): the Cd
    that the steady force balance ``F g = 0.5 rho Cd A v^2`` implies at the logged fill
    (free lift ``F`` of the logged neck lift, ideal-gas volume in US76 air, observed
    ``v``), with ``log10 Re``, altitude [km] and diameter over the catalogue's nominal
    burst diameter, the three candidate variables of a drag law."""
    ph = fl.phases
    sel = slice(ph.launch_index + 60, ph.burst_index - 10)
    z, v = fl.tel.alt_m[sel], fl.vz_m_s[sel]
    atm = standard_atmosphere(z)
    temp, rho = np.asarray(atm.temperature), np.asarray(atm.density)
    n = fl.gas_moles
    lift = balloon.neck_lift_from_gas_moles(n, fl.balloon_mass_kg, fl.gas) - fl.payload_mass_kg
    d = np.asarray(balloon.volume_diameter(n * balloon.R_UNIVERSAL * temp / atm.pressure))
    ok = v > 1.0
    cd = 2.0 * lift * G0_M_S2 / (rho * 0.25 * math.pi * d * d * v * v)
    re = np.asarray(reynolds_number(v, d, rho, sutherland_viscosity(temp)))
    return {
        "cd": cd[ok],
        "log10_re": np.log10(re[ok]),
        "alt_km": z[ok] / 1000.0,
        "size_frac": d[ok] / _nominal_burst_m(fl),
    }


_DIAG_BINS = {
    "log10_re": np.arange(4.6, 6.25, 0.1),
    "alt_km": np.arange(2.0, 32.1, 2.0),
    "size_frac": np.arange(0.25, 1.01, 0.05),
}


def transfer_diagnosis(flights: list[fit.FlightData]) -> dict[str, Any]:
    """Does the 3000 g balloon follow the 1500 g flights' drag curve? Per variable
    (``_DIAG_BINS``): each flight's binned median log implied Cd (:func:`implied_cd`)
    against the mean curve of the *other* 1500 g flights: the level offset (mean of the
    log differences; a flight-to-flight free-lift or drag level) and the shape residual
    (their sd about that level: how well the variable collapses the flights)."""
    cds = {f.name: implied_cd(f) for f in flights}
    small = [f.name for f in flights if f.balloon_mass_kg < 2.0]
    out: dict[str, Any] = {
        "log10_re_range": {
            k: [float(c["log10_re"].min()), float(c["log10_re"].max())] for k, c in cds.items()
        }
    }
    for var, bins in _DIAG_BINS.items():
        curves = {}
        for name, c in cds.items():
            idx = np.digitize(c[var], bins) - 1
            curves[name] = np.array(
                [
                    np.median(np.log(c["cd"][idx == b])) if np.sum(idx == b) > 20 else np.nan
                    for b in range(len(bins) - 1)
                ]
            )
        per = {}
        for name, cur in curves.items():
            others = np.array([curves[o] for o in small if o != name])
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # bins no other flight saw
                diff = cur - np.nanmean(others, axis=0)
            level = float(np.nanmean(diff))
            per[name] = {
                "log_level_offset": level,
                "log_shape_residual": float(np.nanstd(diff - level)),
                "bins_covered": int(np.isfinite(diff).sum()),
            }
        out[var] = {
            "bin_edges": bins.tolist(),
            "median_cd": {k: np.exp(c).tolist() for k, c in curves.items()},
            "flights": per,
            "mean_shape_residual_1500g": float(
                np.mean([per[k]["log_shape_residual"] for k in small])
            ),
            "level_offset_sd_1500g": float(np.std([per[k]["log_level_offset"] for k in small])),
        }
    # The level offsets against the logged free-lift fraction (1500 g flights only).
    phi = {
        f.name: learned.free_lift_fraction(f.neck_lift_kg, f.balloon_mass_kg, f.payload_mass_kg)
        for f in flights
    }
    lev = {k: out["log10_re"]["flights"][k]["log_level_offset"] for k in cds}
    slope, icpt = np.polyfit(np.log([phi[k] for k in small]), [lev[k] for k in small], 1)
    resid = [lev[k] - icpt - slope * math.log(phi[k]) for k in small]
    out["level_vs_free_lift_fraction"] = {
        "free_lift_fraction": phi,
        "log10_re_level_offset": lev,
        "slope_dlog_cd_dlog_fraction_1500g": float(slope),
        "residual_sd_1500g": float(np.std(resid, ddof=2)),
        "predicted_offset": {k: float(icpt + slope * math.log(phi[k])) for k in cds},
    }
    return out


def early_burst_probability(
    fl: fit.FlightData, veh: learned.LearnedVehicle, unc: Uncertainty
) -> dict[str, float]:
    """P(burst diameter <= the observed one) for an early burst, from each model's burst
    law: the vehicle's two-part law (normal part and early part, habjax.burst_law.BurstLaw;
    at its fill median for the flight), and the hand-set log-normal
    ``Uncertainty.burst_diameter_frac`` about the catalogue value (logged fill) of the
    other models. The observed diameter is the gas's at the observed burst altitude
    (logged pressure there, habjax.fit.burst_diameter_at)."""
    nominal = _nominal_burst_m(fl)
    ph = fl.phases

    def d_obs(fill: float) -> float:
        return float(
            fit.burst_diameter_at(fill * fl.gas_moles, ph.burst_alt_m, fl.burst_pressure_pa)
        )

    phi = learned.free_lift_fraction(fl.neck_lift_kg, fl.balloon_mass_kg, fl.payload_mass_kg)
    ratio_v = d_obs(veh.fill.center_at(phi)) / nominal
    ratio_d = d_obs(1.0) / nominal
    p_hand = float(stats.norm.cdf(math.log(ratio_d) / unc.burst_diameter_frac))
    return {
        "observed_ratio_vehicle_fill": ratio_v,
        "observed_ratio_logged_fill": ratio_d,
        "vehicle": veh.burst.cdf_ratio(ratio_v),
        "vehicle_early_fraction": veh.burst.early_fraction,
        "vehicle_family": veh.burst.family,
        **{m: p_hand for m in MODELS if m != "vehicle"},
    }


def coverage(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Pooled coverage over flights and quantities, landing included (loo_calibration)."""
    return cal.coverage(rows, (*QUANTITIES, "landing"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--members", type=int, default=256, help="ensemble members per case")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--only",
        nargs="+",
        default=None,
        help="hold out only these flights (exploring; the README table needs all seven)",
    )
    ap.add_argument("--out", type=Path, default=RESULTS, help="where the JSON goes")
    args = ap.parse_args()
    t_all = time.perf_counter()
    flights = fit.load_eoss_flights(DATA)
    names = [f.name for f in flights]
    # The logged neck lift is trusted to 15 % (fill prior): the seven flights' effective
    # constant Cds at their logged fills span 0.24-0.44, a +-15 % free-lift scatter, so
    # a tighter prior would hide that scatter from the vehicle's fill population.
    settings = fit.FitSettings(fill_prior_frac=FILL_PRIOR)
    n_seg = max(fit.build_segments([g for g in flights if g is not f], settings).n for f in flights)
    n_seg = -(-n_seg // 8) * 8
    out: dict[str, Any] = {
        "command": f"python benchmarks/validate_flights.py --members {args.members}"
        + (f" --only {' '.join(args.only)}" if args.only else ""),
        "sources_sha256": source_hashes(),
        "members": args.members,
        "dt_s": DT_S,
        "flights": {},
    }
    for fl in flights:
        if args.only and fl.name not in args.only:
            continue
        t0 = time.perf_counter()
        train = [g for g in flights if g is not fl]
        problem = fit.FitProblem.create(train, settings, joint=True, n_segments=n_seg)
        res = fit.fit_flights(problem, references=False)
        veh = learned.vehicle_from_fit(res, train, name=f"loo-{fl.name}")
        t_fit = time.perf_counter() - t0
        obs = observed(fl)
        wind = flight_derived_wind(fl.tel, "ascent", phases=fl.phases)
        rec: dict[str, Any] = {
            "observed": obs,
            "early_burst": fl.name in EARLY_BURST,
            "fit_wall_s": t_fit,
            "learned_vehicle": veh.to_json(),
        }
        for model in MODELS:
            e = ensemble(fl, wind, model, veh, args.members, args.seed, obs["landing_alt_m"])
            rec[model] = score(e, obs, fl.phases.launch_alt_m)
        if rec["early_burst"]:
            rec["early_burst_probability"] = early_burst_probability(fl, veh, Uncertainty())
        rec["wall_s"] = time.perf_counter() - t0
        out["flights"][fl.name] = rec
        args.out.with_suffix(".partial").write_text(json.dumps(out))  # kept if a later fold fails
        v = rec["vehicle"]
        print(
            f"{fl.name}: fit {t_fit:.0f} s, all {rec['wall_s']:.0f} s; vehicle ascent "
            f"{100 * v['ascent_rate_m_s']['error_frac']:+.1f} % (PIT "
            f"{v['ascent_rate_m_s']['pit']:.2f}), burst {v['burst_alt_m']['error'] / 1e3:+.1f}"
            f" km (PIT {v['burst_alt_m']['pit']:.2f})",
            flush=True,
        )
    out["summary"] = summarise(list(out["flights"].values()))
    out["transfer_diagnosis"] = transfer_diagnosis(flights)
    out["flight_names"] = names
    out["burst_family_by_fold"] = {
        k: r["learned_vehicle"]["burst"]["distribution"] for k, r in out["flights"].items()
    }
    out["readme_table_markdown"] = markdown(out)
    out["wall_s"] = time.perf_counter() - t_all
    print(out["readme_table_markdown"])
    write_results(out, args.out)
    print(f"wrote {args.out} ({out['wall_s']:.0f} s)")


def write_results(out: dict[str, Any], path: Path) -> None:
    """Write the finished run's JSON atomically (a temporary file, then rename) and
    remove the run's ``.partial`` file of folds done so far."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=1))
    tmp.replace(path)
    path.with_suffix(".partial").unlink(missing_ok=True)


def summarise(recs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per model: pooled and per-quantity coverage, worst errors, PITs of the flights'
    records ``recs``."""
    summary = {
        m: {
            "coverage": coverage([r[m] for r in recs]),
            "coverage_normal_bursts": coverage([r[m] for r in recs if not r["early_burst"]]),
            "max_abs_ascent_rate_error_frac": max(
                abs(r[m]["ascent_rate_m_s"]["error_frac"]) for r in recs
            ),
            "max_abs_burst_error_km_normal": max(
                (abs(r[m]["burst_alt_m"]["error"]) / 1000.0 for r in recs if not r["early_burst"]),
                default=math.nan,
            ),
            "max_abs_burst_median_error_km_normal": max(
                (
                    abs(r[m]["burst_alt_m"]["median_error"]) / 1000.0
                    for r in recs
                    if not r["early_burst"]
                ),
                default=math.nan,
            ),
            "coverage_by_quantity": cal.coverage_by_quantity(
                list(r[m] for r in recs), (*QUANTITIES, "landing")
            ),
            "held_out_joint_normal_bursts": cal.held_out_joint(
                [r[m] for r in recs if not r["early_burst"]]
            ),
            "mean_landing_error_km": float(np.mean([r[m]["landing"]["error_km"] for r in recs])),
        }
        for m in MODELS
    }
    for m in MODELS:
        summary[m]["pit"] = {q: [r[m][q]["pit"] for r in recs] for q in QUANTITIES}
    return summary


def markdown(out: dict[str, Any]) -> str:
    lines = [
        "| held out | model | ascent m/s (obs) | err % / PIT | burst km (obs) | err km / PIT | "
        "to burst min (obs) | descent min (obs) | landing err km | in 50/90 % (5 quantities) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in out["flights"].items():
        o = r["observed"]
        for m in MODELS:
            s = r[m]
            a, b = s["ascent_rate_m_s"], s["burst_alt_m"]
            tb, td = s["time_to_burst_s"], s["descent_time_s"]
            hits = [s[q] for q in (*QUANTITIES, "landing")]
            h50 = sum(h["in50"] for h in hits)
            h90 = sum(h["in90"] for h in hits)
            lines.append(
                f"| {name} | {m} | {a['mean']:.2f} ({o['ascent_rate_m_s']:.2f}) | "
                f"{100 * a['error_frac']:+.1f} / {a['pit']:.2f} | "
                f"{b['mean'] / 1000:.1f} ({o['burst_alt_m'] / 1000:.1f}) | "
                f"{b['error'] / 1000:+.1f} / {b['pit']:.2f} | "
                f"{tb['mean'] / 60:.0f} ({o['time_to_burst_s'] / 60:.0f}) | "
                f"{td['mean'] / 60:.0f} ({o['descent_time_s'] / 60:.0f}) | "
                f"{s['landing']['error_km']:.1f} | {h50}/5, {h90}/5 |"
            )
    lines.append("")
    lines.append(
        "| model | max abs ascent-rate error | max abs burst error of the mean (median), "
        "normal bursts | mean landing error | 50 % coverage (n) | 90 % coverage (n) |"
    )
    lines.append("|---|---|---|---|---|---|")
    for m in MODELS:
        s = out["summary"][m]
        c = s["coverage"]
        lines.append(
            f"| {m} | {100 * s['max_abs_ascent_rate_error_frac']:.1f} % | "
            f"{s['max_abs_burst_error_km_normal']:.2f} "
            f"({s['max_abs_burst_median_error_km_normal']:.2f}) km | "
            f"{s['mean_landing_error_km']:.1f} km | "
            f"{c['in50']['fraction']:.2f} +- {c['in50']['binomial_se_at_nominal']:.2f} "
            f"({c['in50']['n']}) | {c['in90']['fraction']:.2f} +- "
            f"{c['in90']['binomial_se_at_nominal']:.2f} ({c['in90']['n']}) |"
        )
    lines.append("")
    lines.append(
        "| model | 90 % (50 %) coverage by quantity [binomial p]: ascent, burst, to burst, "
        "descent, landing |"
    )
    lines.append("|---|---|")
    for m in MODELS:
        cq = out["summary"][m]["coverage_by_quantity"]
        cells = [
            f"{cq[q]['in90']['fraction']:.2f} ({cq[q]['in50']['fraction']:.2f}) "
            f"[{cq[q]['in90']['binomial_p_two_sided']:.2f}]"
            for q in (*QUANTITIES, "landing")
        ]
        lines.append(f"| {m} | " + ", ".join(cells) + " |")
    j = out["summary"]["vehicle"]["held_out_joint_normal_bursts"]
    lines.append("")
    lines.append(
        f"Vehicle, normal bursts: held-out ascent/burst errors correlate {j['corr_held_out']:+.2f}"
        f" (n {j['n']}); members' ln v / ln H correlation {j['corr_members_mean']:+.2f} (mean)"
    )
    for name, r in out["flights"].items():
        if "early_burst_probability" in r:
            p = r["early_burst_probability"]
            lines.append("")
            lines.append(
                f"{name} burst early (diameter {p['observed_ratio_vehicle_fill']:.2f} of "
                f"nominal): P(burst diameter <= observed) = {p['vehicle']:.2g} (vehicle: "
                f"{p.get('vehicle_family', 'weibull')} normal part with an early-burst part of "
                f"probability {p['vehicle_early_fraction']:.2f}), {p['default']:.2g} (hand-set 4 % "
                "log-normal)"
            )
    diag = out.get("transfer_diagnosis")
    if diag:
        lines.append("")
        lines.append(
            "| drag-law variable | 1500 g shape residual | 1500 g level sd | "
            "EOSS-338 level offset | EOSS-338 shape residual |"
        )
        lines.append("|---|---|---|---|---|")
        for var in _DIAG_BINS:
            d = diag[var]
            f338 = d["flights"].get("EOSS-338")
            if f338 is None:
                continue
            lines.append(
                f"| {var} | {d['mean_shape_residual_1500g']:.3f} | "
                f"{d['level_offset_sd_1500g']:.3f} | {f338['log_level_offset']:+.3f} | "
                f"{f338['log_shape_residual']:.3f} |"
            )
        lv = diag["level_vs_free_lift_fraction"]
        if "EOSS-338" in lv["predicted_offset"]:
            lines.append("")
            lines.append(
                "Re-curve level offset ~ log(logged free-lift fraction), 1500 g flights: "
                f"slope {lv['slope_dlog_cd_dlog_fraction_1500g']:.2f}, residual sd "
                f"{lv['residual_sd_1500g']:.3f}; EOSS-338 (fraction "
                f"{lv['free_lift_fraction']['EOSS-338']:.3f}) predicted "
                f"{lv['predicted_offset']['EOSS-338']:+.3f}, measured "
                f"{lv['log10_re_level_offset']['EOSS-338']:+.3f}"
            )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
