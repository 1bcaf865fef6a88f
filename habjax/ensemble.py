"""Monte Carlo ensembles: sample what a launch team is unsure of, run it in chunks.

Every member ``i`` draws its perturbations from ``fold_in(key, i)`` inside the compiled
chunk, so the same seed gives the same ensemble whatever the chunk size and however
many devices share the work (randomness is explicit: one key per member). A chunk is one jitted,
vmapped call; memory does not grow with N (each device holds one chunk at a time), and
a progress callback sees each finished chunk.

Several devices (``devices``, default: all local devices), ``split="chunks"`` (the
default): each chunk runs whole on one device, one host thread per device taking the
next chunk when its last one is done, so the devices run at once and none waits for
another's slowest member; each device's program is a kept one (:mod:`habjax.aot`) and
its inputs are put on it without a copy on the CPU (:func:`_on_device`: the memory-
mapped wind grid is shared). Every member's numbers are those of one device alone:
bitwise the same ensemble. On CPU, ``jax_num_cpu_devices`` (or
``XLA_FLAGS=--xla_force_host_platform_device_count=N``) gives N devices, and ``habjax
predict --members`` asks for one per usable core (:func:`habjax.startup.use_cpu_cores`):
XLA:CPU runs one program on one core at a time, so this is what uses a second core.
``split="members"``: each chunk's member axis is sharded over a one-dimensional
``jax.sharding.Mesh`` and XLA partitions the vmapped flight (nothing is communicated
but the loop's "anyone still flying" test); compiled in-process only.

Multi-host (for users who outgrow one machine): start every process with
``jax.distributed.initialize(coordinator_address, num_processes, process_id)`` and call
:func:`run_ensemble` with ``host_index=jax.process_index(),
host_count=jax.process_count()`` (devices default to each process's local devices), so
each process runs the chunks ``c`` with ``c % host_count == host_index``; then gather
the per-host arrays by ``EnsembleRun.member_index`` (members are addressed by their global
index, so the union is the same ensemble one process would produce; tested with two
local processes in ``tests/test_ensemble.py``).
"""

from __future__ import annotations

import dataclasses
import queue
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from habjax.aot import aot_jit
from habjax.inputs import INPUTS, InputError
from habjax.integrate import simulate_batch
from habjax.startup import prng_key
from habjax.state import Config, Env, FlightResult, Params
from habjax.uncertainty import Uncertainty
from habjax.vehicle import FloatRates, Rates, Vehicle

__all__ = [
    "Uncertainty",
    "sample_member",
    "run_ensemble",
    "EnsembleRun",
    "chunk_size_for",
    "AUTO_CHUNK_MEMBERS",
]


MAX_BURST_ALT_M = float(INPUTS["burst_altitude"].hi or 60000.0)  # members burst no higher


def _lognormal(key: jax.Array, x: jax.Array, frac: jax.Array | float) -> jax.Array:
    """Multiply a positive quantity by exp(frac * N(0,1)) (stays positive)."""
    return x * jnp.exp(frac * jax.random.normal(key, (), x.dtype))


def _perturb_vehicle(
    v: Vehicle, unc: Mapping[str, jax.Array], ks: jax.Array, launch_alt_m: jax.Array
) -> Vehicle:
    """The vehicle with the leaves its type has perturbed (keys ``ks[0..7]``).

    Each quantity draws from its own key whatever the vehicle, so a member's draws do
    not depend on which other quantities exist. A drag law scales the leaves it names
    (:meth:`habjax.drag.AscentDrag.scaled`); a law without leaves has no Cd spread.
    """
    if isinstance(v, Rates):
        return Rates(
            ascent_rate_m_s=_lognormal(ks[0], v.ascent_rate_m_s, unc["ascent_rate_frac"]),
            # capped like the nominal (the table's burst_altitude range): a member's draw
            # never bursts above it
            burst_alt_m=jnp.minimum(
                launch_alt_m
                + _lognormal(ks[1], v.burst_alt_m - launch_alt_m, unc["burst_alt_frac"]),
                MAX_BURST_ALT_M,
            ),
            descent_rate_sl_m_s=_lognormal(ks[2], v.descent_rate_sl_m_s, unc["descent_rate_frac"]),
        )
    if isinstance(v, FloatRates):
        return dataclasses.replace(
            v, ascent_rate_m_s=_lognormal(ks[0], v.ascent_rate_m_s, unc["ascent_rate_frac"])
        )
    b, chute = v.balloon, v.parachute
    cd_factor = jnp.exp(unc["balloon_cd_frac"] * jax.random.normal(ks[5], (), b.gas_moles.dtype))
    balloon = dataclasses.replace(
        b,
        gas_moles=_lognormal(ks[3], b.gas_moles, unc["fill_frac"]),
        burst_diameter_m=_lognormal(ks[4], b.burst_diameter_m, unc["burst_diameter_frac"]),
        drag=b.drag.scaled(cd_factor),
    )
    parachute = dataclasses.replace(
        chute, cda_m2=_lognormal(ks[6], chute.cda_m2, unc["parachute_cda_frac"])
    )
    return dataclasses.replace(
        v,
        balloon=balloon,
        parachute=parachute,
        payload_mass_kg=_lognormal(ks[7], v.payload_mass_kg, unc["payload_mass_frac"]),
    )


def sample_member(
    nominal: Params,
    unc: Mapping[str, jax.Array],
    key: jax.Array,
    index: jax.Array,
    n_forecast: int,
    prior: Any = None,
) -> Params:
    """Params of ensemble member ``index`` (traced), drawn from ``fold_in(key, index)``.

    ``unc`` is :meth:`Uncertainty.as_arrays`. Positive quantities are perturbed
    log-normally (a relative sigma), times normally; the vehicle's own leaves by
    :func:`_perturb_vehicle`. ``prior`` (a learned vehicle's
    :class:`~habjax.learned.VehiclePrior`, or None) draws the quantities it knows from
    its distributions instead (:func:`habjax.learned_flight.perturb_member`, key
    ``fold_in(member key, 7)``; the ``unc`` fractions of those are 0 then).
    """
    k = jax.random.fold_in(key, index)
    ks = jax.random.split(k, 10)
    p = nominal
    t = p.launch_time_s + unc["launch_time_s"] * jax.random.normal(ks[8], (), p.launch_time_s.dtype)
    member = jnp.where(unc["forecast_members"], jnp.mod(index, n_forecast), p.member)
    vehicle = _perturb_vehicle(p.vehicle, unc, ks, p.launch_alt_m)
    if prior is not None:
        from habjax.learned_flight import perturb_member

        vehicle = perturb_member(prior, vehicle, jax.random.fold_in(k, 7))
    return dataclasses.replace(
        p,
        vehicle=vehicle,
        launch_time_s=t,
        wind_error_sigma_m_s=unc["wind_sigma_m_s"],
        wind_error_tau_s=unc["wind_tau_s"],
        wind_error_length_m=unc["wind_length_m"],
        member=member.astype(jnp.int32),
        key=ks[9],
    )


AUTO_CHUNK_MEMBERS = 10_000  # members per compiled call when none is asked for


def chunk_size_for(n_members: int) -> int:
    """Members per compiled call for an ensemble of ``n_members`` (no size asked for).

    All members in one call up to :data:`AUTO_CHUNK_MEMBERS`, else chunks of that size.
    Measured on 2 CPU cores (10^5 constant-rate members, ``benchmarks/PROFILE.md``):
    chunks of 10^4 take 0.55x the time of chunks of 10^3 and a third of that of one
    chunk of 10^5 (the chunk's arrays leave the caches, and a chunk runs until its slowest member
    has landed); 10^5 members still show ten progress steps, and memory is that of one
    chunk (10^6 members well under 2 GB).
    """
    if n_members < 1:
        raise InputError("members", n_members, ">= 1", f"must be >= 1, got {n_members}")
    return min(n_members, AUTO_CHUNK_MEMBERS)


@dataclass
class EnsembleRun:
    """Host-side (NumPy) per-member results of :func:`run_ensemble`."""

    results: FlightResult  # every leaf a numpy array with leading axis N
    member_index: np.ndarray  # global index of each row (all of 0..N-1 on one host)
    n_members: int
    n_chunks: int
    chunk_size: int
    n_devices: int


def _chunk_fn(
    nominal: Params,
    unc_arr: dict[str, jax.Array],
    key: jax.Array,
    indices: jax.Array,
    env: Env,
    cfg: Config,
    n_forecast: int,
    prior: Any = None,
) -> FlightResult:
    one = lambda i: sample_member(nominal, unc_arr, key, i, n_forecast, prior)
    return simulate_batch(jax.vmap(one)(indices), env, cfg)


#: One chunk of members, compiled; on one device also kept compiled across processes
#: (:mod:`habjax.aot`: a warm run neither traces nor lowers it). Sharded over several
#: devices it is the plain ``filter_jit`` (the kept program's key holds no sharding).
_chunk = eqx.filter_jit(_chunk_fn)
_chunk_kept = aot_jit(_chunk_fn)


def _on_device(tree: Any, device: jax.Device) -> Any:
    """``tree`` with every array leaf committed to ``device``. A CPU array moves to
    another CPU device through its NumPy view, which ``jax.device_put`` aliases (an
    aligned buffer is not copied: the memory-mapped wind grid is shared by every CPU
    device, and only the pages a flight reads are read); anything else is copied."""

    def put(x: Any) -> Any:
        if not isinstance(x, jax.Array):
            return x
        host = device.platform == "cpu" and isinstance(x.dtype, np.dtype)
        if host and all(d.platform == "cpu" for d in x.devices()):
            return jax.device_put(np.asarray(x), device)
        return jax.device_put(x, device)

    return jax.tree.map(put, tree)


def _run_streams(
    chunks: list[int],
    streams: Sequence[jax.Device | None],
    run_chunk: Callable[[int, jax.Device | None], Any],
    on_done: Callable[[int, Any], None],
) -> None:
    """``run_chunk(c, stream)`` for every chunk ``c``, ``on_done(c, result)`` in this
    (the calling) thread as each finishes. One stream: in order, here. Several: one
    thread per stream, each taking the next chunk when its last one is done; the first
    error stops the others after their current chunk and is raised here."""
    if len(streams) == 1:
        for c in chunks:
            on_done(c, run_chunk(c, streams[0]))
        return
    todo: queue.SimpleQueue[int] = queue.SimpleQueue()
    for c in chunks:
        todo.put(c)
    finished: queue.SimpleQueue[tuple[int, Any, BaseException | None]] = queue.SimpleQueue()
    stop = threading.Event()

    def work(stream: jax.Device | None) -> None:
        while not stop.is_set():
            try:
                c = todo.get_nowait()
            except queue.Empty:
                return
            try:
                finished.put((c, run_chunk(c, stream), None))
            except BaseException as e:  # handed to the calling thread
                finished.put((c, None, e))
                return

    threads = [
        threading.Thread(target=work, args=(s,), name=f"habjax-chunks-{i}", daemon=True)
        for i, s in enumerate(streams)
    ]
    for t in threads:
        t.start()
    try:
        for _ in chunks:
            c, res, err = finished.get()
            if err is not None:
                raise err
            on_done(c, res)
    finally:
        stop.set()
        for t in threads:
            t.join()


def run_ensemble(
    nominal: Params,
    env: Env,
    cfg: Config,
    n_members: int,
    *,
    key: jax.Array | int = 0,
    uncertainty: Uncertainty | None = None,
    chunk_size: int | None = None,
    devices: Sequence[jax.Device] | None = None,
    split: str = "chunks",
    progress: Callable[[int, int], None] | None = None,
    host_index: int = 0,
    host_count: int = 1,
    prior: Any = None,
) -> EnsembleRun:
    """Run ``n_members`` Monte Carlo members of the nominal flight, in chunks.

    Args:
        nominal: the nominal member's :class:`Params` (scalar leaves).
        env, cfg: shared wind/ground and static configuration.
        n_members: ensemble size N (any size: 10^6 runs in chunks).
        key: PRNG key or integer seed; member i uses ``fold_in(key, i)``.
        uncertainty: sigmas (default :class:`Uncertainty()`).
        chunk_size: members per compiled call (None: :func:`chunk_size_for`; ensembles
            smaller than that use the next power of two; with ``split="members"``
            rounded up to a multiple of the device count); the last chunk is padded and
            the padding discarded.
        devices: the devices that run the chunks (default: ``jax.local_devices()``).
        split: with several devices, ``"chunks"`` (each chunk whole on one device, the
            devices running at once, one host thread each) or ``"members"`` (each
            chunk's member axis sharded over all of them); see the module docstring.
        progress: called as ``progress(members_done, n_members)`` after each chunk.
        host_index, host_count: multi-host split of the chunks (see module docstring).
        prior: a learned vehicle's :class:`~habjax.learned.VehiclePrior` (None: none),
            sampled by :func:`sample_member`.

    Returns:
        :class:`EnsembleRun` with NumPy arrays (the trajectory too, if configured).
    """
    if n_members < 1:
        raise InputError("members", n_members, ">= 1", f"must be >= 1, got {n_members}")
    if chunk_size is None:
        chunk_size = chunk_size_for(n_members)
    if chunk_size < 1:
        raise InputError("chunk_size", chunk_size, ">= 1", f"must be >= 1, got {chunk_size}")
    unc = Uncertainty() if uncertainty is None else uncertainty
    if isinstance(key, int):
        key = prng_key(key)  # host-built, bitwise jax.random.PRNGKey (habjax.startup)
    devs = list(devices) if devices is not None else jax.local_devices()
    nd = len(devs)
    # Small ensembles use the next power of two (at most 2x padding), so a server asked
    # for many different sizes compiles a handful of programs, not one per size.
    chunk = min(chunk_size, 1 << max(n_members - 1, 0).bit_length())
    if split not in ("chunks", "members"):
        raise InputError("split", split, "chunks or members", f"unknown split {split!r}")
    if split == "members":
        chunk = -(-chunk // nd) * nd
    n_chunks = -(-n_members // chunk)
    sharding = None
    if nd > 1 and split == "members":
        mesh = Mesh(np.array(devs), ("members",))
        sharding = NamedSharding(mesh, PartitionSpec("members"))
    n_forecast = max(int(env.wind.n_members), 1)
    unc_arr = unc.as_arrays(nominal.launch_lat_deg.dtype)
    mine = [c for c in range(n_chunks) if c % host_count == host_index]
    # split="chunks": one stream per device, at most one per chunk; a single stream on
    # one device keeps the default placement (the kept program of a one-device run).
    streams: list[jax.Device | None] = [None]
    if split == "chunks" and nd > 1 and len(mine) > 1:
        streams = list(devs[: len(mine)])
    inputs: dict[Any, tuple[Any, ...]] = {}

    def run_chunk(c: int, stream: jax.Device | None) -> FlightResult:
        idx = np.arange(c * chunk, (c + 1) * chunk, dtype=np.int32)
        run = _chunk_kept if sharding is None else _chunk
        args: tuple[Any, ...] = (nominal, unc_arr, key, env, prior)
        if stream is None:  # one device, or sharded over all of them
            idx_dev = jax.device_put(idx, sharding)  # (None: the default device; no program)
        else:  # this stream's device, its inputs put there once (no copy on the CPU)
            if stream not in inputs:
                inputs[stream] = _on_device(args, stream)
            args, idx_dev = inputs[stream], jax.device_put(idx, stream)
        p, u, k, e, pr = args
        return jax.tree.map(np.asarray, run(p, u, k, idx_dev, e, cfg, n_forecast, pr))

    parts: dict[int, FlightResult] = {}
    done = 0

    def on_done(c: int, res: FlightResult) -> None:
        nonlocal done
        keep = min(chunk, n_members - c * chunk)
        parts[c] = jax.tree.map(lambda a: a[:keep], res)
        done += keep
        if progress is not None:
            progress(done, n_members)

    if mine:
        _run_streams(mine, streams, run_chunk, on_done)
    if not parts:
        raise ValueError(
            f"host index: host {host_index} of {host_count} has no chunk of {n_chunks}"
        )
    results = jax.tree.map(lambda *a: np.concatenate(a, axis=0), *(parts[c] for c in mine))
    indices = [np.arange(c * chunk, min((c + 1) * chunk, n_members), dtype=np.int32) for c in mine]
    return EnsembleRun(results, np.concatenate(indices), n_members, n_chunks, chunk, nd)
