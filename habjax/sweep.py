"""Launch-time sweeps: one flight launched at several times, as one batched ensemble.

A sweep is H launch times x N members. Each launch time's nominal :class:`Params` is
built on the host (:func:`habjax.prediction.build`: its own launch time and, in the
physics profile, its own fill from that hour's launch air); the H nominals are stacked
on a leading axis, every hour's members are drawn (``vmap`` over launch times of
``vmap`` over members) and flown as one batch (:func:`habjax.integrate.simulate_batch`):
one compiled program and one call per chunk of members for all hours at once,
so H hours cost about one compile and one run instead of H of each. Slot 0 of every
hour is the nominal (deterministic) flight itself, so it rides in the same call. Member
``i`` of every hour draws its perturbations from ``fold_in(key, i)`` exactly as
:func:`habjax.ensemble.run_ensemble` does, so hour ``h`` of a sweep is the ensemble
:func:`habjax.prediction.predict_ensemble` gives for that launch time with the same
seed (``tests/test_sweep.py``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from datetime import datetime
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from habjax.ensemble import EnsembleRun, Uncertainty, sample_member
from habjax.inputs import InputError
from habjax.integrate import simulate_batch
from habjax.prediction import (
    EnsemblePrediction,
    Flight,
    Launch,
    Prediction,
    build,
    resolve_launch,
    summarise_ensemble,
)
from habjax.state import Config, Env, FlightResult, Params
from habjax.winds.base import WindField

__all__ = ["predict_sweep", "run_sweep_ensemble"]


def _stack(trees: Sequence[Any]) -> Any:
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


@eqx.filter_jit
def _chunk(
    nominals: Params,
    unc_arr: dict[str, jax.Array],
    key: jax.Array,
    indices: jax.Array,
    env: Env,
    cfg: Config,
    n_forecast: int,
    prior: Any = None,
) -> FlightResult:
    def hour(nominal: Params) -> Params:
        def one(slot: jax.Array) -> Params:
            # slot 0: the nominal flight itself; slot j: member j - 1
            member = sample_member(nominal, unc_arr, key, slot - 1, n_forecast, prior)
            return jax.tree.map(lambda a, b: jnp.where(slot == 0, a, b), nominal, member)

        return jax.vmap(one)(indices)

    # Every hour's slots flown as one batch: the ensemble's runner (its compaction and
    # gated blocks), so hour h is bitwise the ensemble of that launch time.
    params = jax.vmap(hour)(nominals)
    h, c = params.launch_lat_deg.shape
    flat = jax.tree.map(lambda a: a.reshape(h * c, *a.shape[2:]), params)
    return jax.tree.map(lambda a: a.reshape(h, c, *a.shape[1:]), simulate_batch(flat, env, cfg))


def run_sweep_ensemble(
    nominals: Params,
    env: Env,
    cfg: Config,
    n_members: int,
    *,
    key: jax.Array | int = 0,
    uncertainty: Uncertainty | None = None,
    chunk_size: int = 10_000,
    progress: Callable[[int, int], None] | None = None,
    prior: Any = None,
) -> tuple[FlightResult, list[EnsembleRun]]:
    """The H nominal flights and ``n_members`` Monte Carlo members about each, at once.

    Args:
        nominals: :class:`Params` whose leaves have a leading axis H (one nominal flight
            per launch time; same vehicle type).
        env, cfg: shared winds/ground and static configuration.
        n_members: members N per nominal.
        key: PRNG key or integer seed; member i of every nominal uses ``fold_in(key, i)``.
        uncertainty: sigmas (default :class:`Uncertainty()`).
        chunk_size: member-flights per compiled call (H x slots of a chunk); a chunk
            holds the next power of two of N + 1 slots (the nominal and the members; at
            most ``chunk_size // H``), the padding discarded.
        progress: called as ``progress(member_flights_done, H * N)`` after each chunk.
        prior: a learned vehicle's :class:`~habjax.learned.VehiclePrior` (None: none),
            shared by every launch time and sampled by
            :func:`~habjax.ensemble.sample_member` as in
            :func:`~habjax.ensemble.run_ensemble`.

    Returns:
        The nominal flights (NumPy leaves with leading axis H) and one
        :class:`EnsembleRun` per nominal, in order.
    """
    if n_members < 1:
        raise InputError("members", n_members, ">= 1", f"must be >= 1, got {n_members}")
    n_hours = int(jax.tree.leaves(nominals)[0].shape[0])
    unc = Uncertainty() if uncertainty is None else uncertainty
    if isinstance(key, int):
        key = jax.random.PRNGKey(key)
    n_slots = n_members + 1
    chunk = min(1 << (n_slots - 1).bit_length(), max(chunk_size // n_hours, 2))
    n_chunks = -(-n_slots // chunk)
    n_forecast = max(int(env.wind.n_members), 1)
    unc_arr = unc.as_arrays(nominals.launch_lat_deg.dtype)
    parts: list[FlightResult] = []
    for c in range(n_chunks):
        idx = jnp.arange(c * chunk, (c + 1) * chunk, dtype=jnp.int32)
        res = jax.tree.map(
            np.asarray, _chunk(nominals, unc_arr, key, idx, env, cfg, n_forecast, prior)
        )
        keep = min(chunk, n_slots - c * chunk)
        parts.append(jax.tree.map(lambda a, k=keep: a[:, :k], res))
        if progress is not None:
            progress(n_hours * (c * chunk + keep - 1), n_hours * n_members)
    results = jax.tree.map(lambda *a: np.concatenate(a, axis=1), *parts)
    nominal = jax.tree.map(lambda a: a[:, 0], results)
    index = np.arange(n_members, dtype=np.int32)
    runs = [
        EnsembleRun(
            jax.tree.map(lambda a, h=h: a[h, 1:], results), index, n_members, n_chunks, chunk, 1
        )
        for h in range(n_hours)
    ]
    return nominal, runs


def _same_config(cfgs: Sequence[Config]) -> Config:
    """One Config for every launch time: the largest scan capacity (each flight keeps its
    own runtime bound ``Params.max_flight_time_s``, so a longer scan changes nothing)."""
    cap = max(c.max_flight_time_s for c in cfgs)
    out = {dataclasses.replace(c, max_flight_time_s=cap) for c in cfgs}
    if len(out) != 1:
        raise ValueError("sweep: the launch times need different compiled configurations")
    return out.pop()


def predict_sweep(
    launch: Launch,
    times: Sequence[str | datetime | float],
    flight: Flight | None = None,
    winds: WindField | None = None,
    *,
    members: int = 1000,
    seed: int = 0,
    uncertainty: Uncertainty | None = None,
    dt_s: float | None = None,
    chunk_size: int = 10_000,
    progress: Callable[[int, int], None] | None = None,
    max_flight_time_s: float | None = None,
    terrain: Any = None,
    vehicle: Any = None,
    **config: Any,
) -> list[EnsemblePrediction]:
    """An ensemble of ``members`` flights for each launch time in ``times``, batched.

    ``launch`` gives the place (its own time is replaced by each of ``times``); the
    other arguments are :func:`habjax.prediction.predict_ensemble`'s, and hour ``h`` of
    the result is what it returns for ``times[h]`` with the same seed: the deterministic
    flight (no trajectory: landing, burst, flags), the members and the dispersion.
    ``progress(member_flights_done, len(times) * members)`` after each chunk.
    ``vehicle`` (a ``vehicle.json`` path or a :class:`~habjax.learned.LearnedVehicle`):
    as in :func:`~habjax.prediction.predict_ensemble`, every hour's nominal flight flies
    its nominal values and the members draw from its distributions.
    Raises :class:`~habjax.inputs.InputError` naming the field for a bad input or a
    launch time outside the winds, before anything is compiled.
    """
    if not times:
        raise InputError("launch_datetime", times, "at least one launch time", "no launch time")
    flight = Flight() if flight is None else flight
    unc = Uncertainty() if uncertainty is None else uncertainty
    launch, terrain = resolve_launch(launch, terrain)
    if vehicle is not None:  # read once; its distributions replace those spreads
        from habjax.learned_flight import load_vehicle, vehicle_uncertainty

        vehicle = load_vehicle(vehicle)
        unc = vehicle_uncertainty(unc)
    launches = [dataclasses.replace(launch, time=t) for t in times]
    ens_cfg = dict(config)
    ens_cfg.setdefault("wind_error", unc.wind_sigma_m_s > 0)
    kw = dict(
        dt_s=dt_s,
        max_flight_time_s=max_flight_time_s,
        save_every=0,
        terrain=terrain,
        vehicle=vehicle,
    )
    built = [build(x, flight, winds, **kw, **ens_cfg) for x in launches]
    env = built[0].env
    det_res, runs = run_sweep_ensemble(
        _stack([b.params for b in built]),
        env,
        _same_config([b.cfg for b in built]),
        members,
        key=seed,
        uncertainty=unc,
        chunk_size=chunk_size,
        progress=progress,
        prior=built[0].prior,  # the vehicle's and the flight's: the same every hour
    )
    from habjax.terrain.flight import ground_report

    out = []
    for h, (b, run) in enumerate(zip(built, runs, strict=True)):
        res = {
            k: np.asarray(v[h])
            for k, v in dataclasses.asdict(det_res).items()
            if v is not None and k != "trajectory"
        }
        ground = ground_report(
            terrain,
            float(res["land_lat_deg"]),
            float(res["land_lon_deg"]),
            float(b.params.ground_alt_m),
        )
        det = Prediction(
            launches[h],
            flight,
            b.launch_posix_s,
            res,
            None,
            b.info,
            env.wind.describe(),
            ground,
            b.vehicle,
        )
        out.append(summarise_ensemble(det, run, unc, terrain))
    return out
