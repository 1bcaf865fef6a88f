"""Batched constant-rate flights for the server: a few compiled programs per profile
and batch size, whatever the request.

Every Tawhiri request (standard or float profile, any launch altitude, start phase, float
stop time, launch time inside the winds) is a row of runtime values, and a batch flies
on the engine's own loop: :func:`habjax.integrate.initial_state` then
:func:`habjax.integrate.run_steps` in blocks of 16 steps (the trajectory kept), vmapped
over the padded batch, until every member has landed, ended its float or passed its own
flight-time bound (``Params.max_flight_time_s``: the end of the wind data), as
:func:`habjax.integrate.simulate`'s early exit does; at most ``chunk_steps`` steps per
call (the trajectory buffer's length), called again for longer flights; on terrain
:func:`habjax.integrate.settle_landing`: the same step, stages and landing as ``habjax
predict``. The state crosses between calls as one array per batch; the first call of
a batch starts it inside the same program (a runtime flag), so a batch that ends within
``chunk_steps`` is one call. Nothing about a request is static: the programs (chunk and
settle per profile and batch size, reverse per batch size) are compiled once, by
:meth:`BatchEngine.warm_up` at start-up, and a batch costs what its longest flight
costs, rounded up to a block.

``reverse_profile`` (the ascent flown back in time to the launch site) still has its own
loop here (:func:`_reverse`): the engine's step runs forward in time only.

Batches are padded to the next of ``batch_sizes`` (padding rows repeat the first row);
larger batches run in chunks of the largest size.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.flatten_util import ravel_pytree

from habjax.geodesy import displace
from habjax.ground_lookup import with_ground_bound
from habjax.integrate import initial_state, run_steps, settle_landing
from habjax.state import ASCENT, DESCENT, FLOAT, LANDED, Config, Env, Params, State
from habjax.vehicle import FloatRates, Rates, Vehicle
from habjax.winds.base import WindField

__all__ = ["FlightRow", "FlightOut", "BatchEngine", "PROFILES"]

PROFILES = ("standard", "float", "reverse")
#: Flight-time bound for winds without a time axis (the embedded profile) [s].
TIMELESS_MAX_FLIGHT_S = 12 * 3600.0


@dataclass(frozen=True)
class FlightRow:
    """One constant-rate flight, host side (units in the names; longitudes either way).

    ``profile``: ``"standard"`` (ascent to ``burst_alt_m``, descent at the sea-level
    rate ``descent_rate_m_s``), ``"float"`` (ascent to ``float_alt_m``, float until
    ``stop_posix_s``) or ``"reverse"`` (the ascent so far, flown back in time from the
    given point at ``ascent_rate_m_s`` down to the ground: where and when it was
    launched). ``ground_alt_m``: the landing (launch, for reverse) elevation.
    """

    profile: str
    lat_deg: float
    lon_deg: float
    alt_m: float
    launch_posix_s: float
    ascent_rate_m_s: float
    burst_alt_m: float = 0.0
    descent_rate_m_s: float = 5.0
    float_alt_m: float = 0.0
    stop_posix_s: float = 0.0
    ground_alt_m: float = 0.0
    #: The engine (so the winds) to fly it on; None: the batcher's current one.
    engine: Any = field(default=None, compare=False, repr=False)


@dataclass
class FlightOut:
    """One flight's trajectory (numpy, from launch to landing / float end / bound) and
    its outcome. ``t_s`` is seconds since launch; ``phase`` the engine phase of each
    point; ``split`` the index of the burst (standard) or float-reached (float) point,
    or None when it never happened."""

    row: FlightRow
    t_s: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_m: np.ndarray
    phase: np.ndarray
    split: int | None
    ended: bool  # landed (standard) or reached the stop time (float)
    left_domain: bool  # met winds outside the data's space or time range
    time_bound: bool  # stopped at the end of the wind data before ending


def _init(params: Params, env: Env, cfg: Config) -> State:
    """The start state of every member of a batch (leading axis of ``params``): the
    engine's :func:`~habjax.integrate.initial_state`, vmapped (its ``start_phase``)."""
    return jax.vmap(initial_state, in_axes=(0, None, None))(params, env, cfg)


BLOCK_STEPS = 16  # steps of one run_steps call inside a chunk (the early-exit grain)


def _flying(state: State, params: Params) -> jax.Array:
    return (state.phase != LANDED) & (state.t_s < params.max_flight_time_s)


def _more(state: State, params: Params, env: Env, cfg: Config, n_steps: int) -> tuple:
    """Up to ``n_steps`` more steps of every member: blocks of :data:`BLOCK_STEPS`
    engine steps (:func:`~habjax.integrate.run_steps`, vmapped; ended members and
    members past their ``max_flight_time_s`` are frozen by the step itself), stopping
    after the block in which the last member ended, as :func:`habjax.integrate.simulate`
    does. Returns the state and the trajectory ``(B, n_steps + 1)`` (``state`` first;
    columns after the last block are zeros: the host cuts each member at its
    ``State.step``)."""
    vrun = jax.vmap(run_steps, in_axes=(0, 0, None, None, None))
    n_blocks = -(-n_steps // BLOCK_STEPS)
    width = n_blocks * BLOCK_STEPS + 1
    keep = ("t_s", "lat_deg", "lon_deg", "alt_m", "phase")
    first = (state.t_s, state.lat_deg, state.lon_deg, state.alt_m, state.phase)
    bufs = tuple(jnp.zeros((x.shape[0], width), x.dtype).at[:, 0].set(x) for x in first)

    def cond(carry: tuple) -> jax.Array:
        s, i, _ = carry
        return (i < n_blocks) & jnp.any(_flying(s, params))

    def body(carry: tuple) -> tuple:
        s, i, bufs = carry
        s, traj = vrun(s, params, env, cfg, BLOCK_STEPS)
        at = (jnp.zeros((), jnp.int32), 1 + i * BLOCK_STEPS)
        bufs = tuple(
            lax.dynamic_update_slice(buf, traj[k][:, 1:].astype(buf.dtype), at)
            for buf, k in zip(bufs, keep, strict=True)
        )
        return s, i + 1, bufs

    final, _, bufs = lax.while_loop(cond, body, (state, jnp.zeros((), jnp.int32), bufs))
    return final, bufs


def _status(state: State, params: Params) -> tuple:
    """What the host loop needs: steps taken and left-the-data flag per member, and
    whether any member still flies."""
    return state.step, state.left_domain, jnp.any(_flying(state, params))


def _settle(state: State, params: Params, env: Env, cfg: Config) -> tuple:
    """Landings on a ground function located on the terrain (the engine's
    :func:`~habjax.integrate.settle_landing`): the final point of every member."""
    s = jax.vmap(settle_landing, in_axes=(0, 0, None, None))(state, params, env, cfg)
    return s.t_s, s.lat_deg, s.lon_deg, s.alt_m, s.phase


def _reverse(params: Params, bound_s: jax.Array, env: Env, cfg: Config, n_max: int) -> tuple:
    """Fly a batch backwards in time from the launch point (the balloon's position now)
    at the constant ascent rate, against the wind, to the ground: the ascent it made.
    Same outputs as :func:`_fly`; times are negative (seconds before the given time).
    Each step uses the wind at its midpoint (predicted with the previous step's wind)."""
    dt = cfg.dt_s
    half = 0.5 * dt
    lat0, lon0, alt0 = params.launch_lat_deg, params.launch_lon_deg, params.launch_alt_m
    t_w0 = params.launch_time_s
    wind = jax.vmap(env.wind.uv, in_axes=(0, 0, 0, 0, 0))
    u0, v0, in0 = wind(t_w0, lat0, lon0, alt0, params.member)
    rate = params.vehicle.ascent_rate_m_s  # type: ignore[union-attr]
    ground = params.ground_alt_m
    move = jax.vmap(lambda la, lo, al, e, m: displace(la, lo, al, e, m, cfg.earth_model))
    b = lat0.shape[0]
    done0 = alt0 <= ground
    phase0 = jnp.where(done0, LANDED, DESCENT).astype(jnp.int32)
    t0 = jnp.zeros_like(alt0)
    snap0 = (t0, lat0, lon0, alt0, phase0)
    bufs = tuple(jnp.zeros((n_max + 1, b), x.dtype).at[0].set(x) for x in snap0)

    def cond(carry: tuple) -> jax.Array:
        (t, _, _, _, _, _, done, _), i, _, _ = carry
        return (i < n_max) & jnp.any(~done & (-t < bound_s))

    def body(carry: tuple) -> tuple:
        (t, lat, lon, alt, u, v, done, left), i, bufs, last = carry
        on = ~done & (-t < bound_s)
        pred = jnp.stack([-half * u, -half * v, -half * rate], axis=-1)
        lat_m, lon_m, alt_m = move(lat, lon, alt, pred, lat)
        um, vm, inside = wind(t_w0 + t - half, lat_m, lon_m, alt_m, params.member)
        disp = jnp.stack([-dt * um, -dt * vm, -dt * rate], axis=-1)
        lat1, lon1, alt1 = move(lat, lon, alt, disp, lat_m)
        hit = alt1 <= ground
        frac = jnp.where(hit, jnp.clip((alt - ground) / jnp.maximum(alt - alt1, 1e-9), 0, 1), 1.0)
        lat2, lon2, alt2 = move(lat, lon, alt, disp * frac[:, None], lat_m)
        alt2 = jnp.where(hit, ground, alt2)
        pick = lambda new, old: jnp.where(on, new, old)
        t = pick(t - frac * dt, t)
        lat, lon, alt = pick(lat2, lat), pick(lon2, lon), pick(alt2, alt)
        u, v = pick(um, u), pick(vm, v)
        left = left | (on & ~inside)
        done = done | (on & hit)
        phase = jnp.where(done, LANDED, DESCENT).astype(jnp.int32)
        bufs = tuple(
            lax.dynamic_update_slice(buf, x[None], (i + 1, jnp.zeros((), jnp.int32)))
            for buf, x in zip(bufs, (t, lat, lon, alt, phase), strict=True)
        )
        last = jnp.where(on, i + 1, last)
        return (t, lat, lon, alt, u, v, done, left), i + 1, bufs, last

    state0 = (t0, lat0, lon0, alt0, u0, v0, done0, ~in0)
    carry0 = (state0, jnp.zeros((), jnp.int32), bufs, jnp.zeros((b,), jnp.int32))
    s, _, bufs, last = lax.while_loop(cond, body, carry0)
    return bufs, last, s[7]


#: The packed batch's columns (:meth:`BatchEngine._columns`), units in the names:
#: ``launch_time_s`` since the winds' epoch, ``top_alt_m`` the burst (standard) or float
#: (float) altitude, ``float_stop_s`` seconds after launch (inf: never), ``max_flight_s``
#: the flight's own time bound.
COLUMNS = (
    "lat_deg",
    "lon_deg",
    "alt_m",
    "launch_time_s",
    "ground_alt_m",
    "ascent_rate_m_s",
    "top_alt_m",
    "descent_rate_m_s",
    "float_stop_s",
    "max_flight_s",
)


def unpack_params(profile: str, cols: jax.Array) -> Params:
    """The engine's :class:`~habjax.state.Params` of a packed batch (traced: inside the
    compiled programs). The profile is the vehicle's type (:mod:`habjax.vehicle`;
    reverse flies the ascent); no wind error, member 0."""
    c = {name: cols[:, j] for j, name in enumerate(COLUMNS)}
    size = cols.shape[0]
    vehicle: Vehicle
    if profile == "float":
        vehicle = FloatRates(c["ascent_rate_m_s"], c["top_alt_m"])
    else:
        vehicle = Rates(c["ascent_rate_m_s"], c["top_alt_m"], c["descent_rate_m_s"])
    z = jnp.zeros((size,), cols.dtype)
    return Params(
        launch_lat_deg=c["lat_deg"],
        launch_lon_deg=c["lon_deg"],
        launch_alt_m=c["alt_m"],
        launch_time_s=c["launch_time_s"],
        ground_alt_m=c["ground_alt_m"],
        vehicle=vehicle,
        start_phase=jnp.full((size,), ASCENT, jnp.int32),
        float_stop_s=c["float_stop_s"],
        max_flight_time_s=c["max_flight_s"],
        wind_error_sigma_m_s=z,
        wind_error_tau_s=z + 21600.0,
        wind_error_length_m=z + 3000.0,
        turbulence_intensity=z + 1.0,
        member=jnp.zeros((size,), jnp.int32),
        key=jnp.zeros((size, 2), jnp.uint32),
    )


class BatchEngine:
    """Compiled batched flights over one wind field (see the module docstring).

    ``config``: further :class:`~habjax.state.Config` fields (e.g. Tawhiri's sphere and
    density); ``dt_s`` the step [s] (Tawhiri: 60); ``ground_fn`` an optional traceable
    ``(lat, lon) -> elevation`` (terrain) that replaces the rows' ``ground_alt_m``;
    ``chunk_steps`` the most steps per compiled call (512: every standard flight and a
    float of up to 8.5 h at 60 s in one call).
    """

    def __init__(
        self,
        winds: WindField,
        config: dict[str, Any] | None = None,
        *,
        dt_s: float = 60.0,
        batch_sizes: Sequence[int] = (32, 256),
        ground_fn: Any = None,
        chunk_steps: int = 512,
    ):
        self.winds = winds
        self.dt_s = float(dt_s)
        self.batch_sizes = tuple(sorted(int(n) for n in batch_sizes))
        tr = winds.time_range_posix_s
        self.time_range = tr
        span = (tr[1] - tr[0]) if tr is not None else TIMELESS_MAX_FLIGHT_S
        self.n_max = int(math.ceil(span / self.dt_s)) + 3
        self.max_flight_s = span
        cfg_extra = dict(config or {})
        self.cfgs = {
            p: Config(
                dt_s=self.dt_s,
                max_flight_time_s=span + self.dt_s,
                save_every=0,
                **cfg_extra,
            )
            for p in ("standard", "float")
        }
        self.cfgs["reverse"] = self.cfgs["standard"]
        # The ground's bounds and one lookup for its chain, once: the step looks the
        # terrain up only near it (habjax.ground_lookup.with_ground_bound).
        self.env = with_ground_bound(Env(winds, ground_fn))
        self.dtype = np.dtype(jnp.result_type(float))
        self.compiles = 0  # traces of the batched programs (each one is a compilation)
        self.chunk_steps = int(chunk_steps)
        self._lock = threading.Lock()
        self._fn = eqx.filter_jit(self._traced)
        # The forward programs take the wind field's arrays as arguments (never baked
        # into the program) through plain jax.jit: its C++ dispatch is the fast path.
        self._env_dyn, env_static = eqx.partition(self.env, eqx.is_array)
        self._blanks: dict[int, jax.Array] = {}
        self._programs = {
            p: self._forward(p, self.cfgs[p], env_static) for p in ("standard", "float")
        }

    def _forward(self, profile: str, cfg: Config, env_static: Any) -> tuple[Any, Any]:
        """(more, settle) jitted for one profile's Config (one compilation per batch size
        each; ``settle`` only runs on terrain). Each takes the batch as the packed
        ``(B, len(COLUMNS))`` array of :meth:`_columns` (one transfer per call).
        ``more(env, flat, cols, fresh)`` flies up to ``chunk_steps`` steps from the
        packed state ``flat``, or, where the runtime flag ``fresh`` is set, from the
        batch's start state (:func:`_init`, computed inside the same program: a batch
        that ends within one chunk is one call, no separate start program)."""
        k = self.chunk_steps

        # The state crosses the host boundary as one (B, n) array (ravel_pytree of a
        # member's State): one buffer instead of ~30 per call.
        params0 = unpack_params(profile, jnp.zeros((1, len(COLUMNS)), self.dtype))
        one = jax.eval_shape(lambda p: _init(p, self.env, cfg), params0)
        proto = jax.tree.map(lambda x: jnp.zeros(x.shape[1:], x.dtype), one)
        flat0, unravel = ravel_pytree(proto)
        self.state_width = int(flat0.shape[0])

        def pack(state: State) -> jax.Array:
            return jax.vmap(lambda s: ravel_pytree(s)[0])(state)

        def more(env_dyn: Any, flat: jax.Array, cols: jax.Array, fresh: jax.Array) -> tuple:
            self.compiles += 1
            params = unpack_params(profile, cols)
            env = eqx.combine(env_dyn, env_static)
            begin = jnp.where(fresh, pack(_init(params, env, cfg)), flat)
            final, traj = _more(jax.vmap(unravel)(begin), params, env, cfg, k)
            return pack(final), traj, _status(final, params)

        def settle(env_dyn: Any, flat: jax.Array, cols: jax.Array) -> tuple:
            self.compiles += 1
            params = unpack_params(profile, cols)
            return _settle(jax.vmap(unravel)(flat), params, eqx.combine(env_dyn, env_static), cfg)

        return jax.jit(more), jax.jit(settle)

    def _traced(self, cols: Any, env: Env, cfg: Config, reverse: bool) -> tuple:
        self.compiles += 1
        params = unpack_params("reverse", cols)
        return _reverse(params, params.max_flight_time_s, env, cfg, self.n_max)

    # --- host side ------------------------------------------------------------------

    def bucket(self, n: int) -> int:
        """The compiled batch size that holds ``n`` rows (the largest for more)."""
        for size in self.batch_sizes:
            if n <= size:
                return size
        return self.batch_sizes[-1]

    def _blank(self, size: int) -> jax.Array:
        """The packed state a fresh batch of ``size`` passes (unused: ``fresh``)."""
        blank = self._blanks.get(size)
        if blank is None:
            blank = self._blanks[size] = jnp.zeros((size, self.state_width), self.dtype)
        return blank

    def _columns(self, rows: Sequence[FlightRow], size: int, reverse: bool = False) -> np.ndarray:
        """The batch as one ``(size, len(COLUMNS))`` array of the engine's dtype (the
        rows' runtime values in :data:`COLUMNS` order, padded with the first row): what
        the compiled programs take (:func:`unpack_params` builds the Params inside)."""
        profile = rows[0].profile
        n = len(rows)
        raw = np.array(
            [
                (
                    r.lat_deg,
                    r.lon_deg,
                    r.alt_m,
                    r.launch_posix_s,
                    r.ground_alt_m,
                    r.ascent_rate_m_s,
                    r.float_alt_m if profile == "float" else r.burst_alt_m,
                    r.descent_rate_m_s,
                    r.stop_posix_s,
                )
                for r in rows
            ],
            np.float64,
        ).reshape(n, 9)
        launch = raw[:, 3]
        out = np.empty((size, len(COLUMNS)), np.float64)
        out[:n, :3] = raw[:, :3]
        out[:n, 1] = (raw[:, 1] + 180.0) % 360.0 - 180.0
        epoch = self.winds.epoch_posix_s if self.time_range is not None else None
        out[:n, 3] = launch - epoch if epoch is not None else 0.0
        out[:n, 4:8] = raw[:, 4:8]
        out[:n, 8] = raw[:, 8] - launch if profile == "float" else np.inf
        if self.time_range is not None and reverse:
            out[:n, 9] = np.minimum(launch - self.time_range[0], self.max_flight_s)
        elif self.time_range is not None:
            out[:n, 9] = np.minimum(self.time_range[1] - launch, self.max_flight_s)
        else:
            out[:n, 9] = self.max_flight_s
        out[n:] = out[0]
        return out.astype(self.dtype, copy=False)

    def _fly(self, profile: str, packed: np.ndarray) -> tuple:
        """Fly a padded batch forward on the engine's loop, ``chunk_steps`` steps per
        call, until every member has ended or passed its bound (or ``n_max`` steps).
        Returns the trajectory columns ``(size, steps + 1)`` (t, lat, lon, alt, phase),
        each member's index of its last point, and its left-the-wind-data flag."""
        more, settle = self._programs[profile]
        env = self._env_dyn
        params = jax.device_put(packed)
        state = self._blank(packed.shape[0])
        parts: list[tuple] = []
        steps, flying = 0, True
        while flying and steps < self.n_max:
            state, traj, status = more(env, state, params, not parts)
            traj, (last, left, flying) = jax.device_get((traj, status))
            parts.append(tuple(x[:, 1:] for x in traj) if parts else traj)
            steps += traj[0].shape[1] - 1
        cols = [np.concatenate(c, axis=1) for c in zip(*parts, strict=True)]
        last = np.minimum(last, cols[0].shape[1] - 1)
        if self.env.ground_fn is not None:
            # On terrain the landing step ends below the ground; settle_landing puts the
            # last point on it (habjax.integrate).
            rows = np.arange(len(last))
            for c, x in zip(cols, jax.device_get(settle(env, state, params)), strict=True):
                c[rows, last] = x
        return cols, last, left

    def _run_chunk(self, profile: str, rows: Sequence[FlightRow]) -> list[FlightOut]:
        size = self.bucket(len(rows))
        reverse = profile == "reverse"
        packed = self._columns(rows, size, reverse)
        with self._lock:  # the compiled calls are thread safe; this keeps the counter
            # exact and the CPU to one batch at a time
            if reverse:
                bufs, last, left = self._fn(packed, self.env, self.cfgs[profile], True)
                bufs, last, left = jax.device_get((bufs, last, left))
                t, lat, lon, alt, phase = (b.T for b in bufs)
            else:
                (t, lat, lon, alt, phase), last, left = self._fly(profile, packed)
        n_rows = len(rows)
        last = np.asarray(last[:n_rows], np.int64)
        # Per row, at once: the split (first point past the ascent, or first float point),
        # whether it ended (landed), as float64 columns (views of one array each).
        ph = phase[:n_rows]
        width = ph.shape[1]
        valid = np.arange(width)[None, :] <= last[:, None]
        hit = (ph == FLOAT) if profile == "float" else (ph != ASCENT)
        hit &= valid
        has = hit.any(axis=1)
        first = hit.argmax(axis=1)
        ended = ph[np.arange(n_rows), last] == LANDED
        t, lat, lon, alt = (np.asarray(c[:n_rows], np.float64) for c in (t, lat, lon, alt))
        out = []
        for i, row in enumerate(rows):
            n = int(last[i]) + 1
            split = 0 if reverse else (int(first[i]) if has[i] else None)
            done = bool(ended[i])
            out.append(
                FlightOut(
                    row=row,
                    t_s=t[i, :n],
                    lat_deg=lat[i, :n],
                    lon_deg=lon[i, :n],
                    alt_m=alt[i, :n],
                    phase=ph[i, :n],
                    split=split,
                    ended=done,
                    left_domain=bool(left[i]),
                    time_bound=not done,
                )
            )
        return out

    def run(self, rows: Sequence[FlightRow]) -> list[FlightOut]:
        """Fly every row (any mix of profiles); results in the order of ``rows``."""
        results: list[FlightOut | None] = [None] * len(rows)
        biggest = self.batch_sizes[-1]
        for profile in PROFILES:
            idx = [i for i, r in enumerate(rows) if r.profile == profile]
            for k in range(0, len(idx), biggest):
                part = idx[k : k + biggest]
                for i, res in zip(
                    part, self._run_chunk(profile, [rows[j] for j in part]), strict=True
                ):
                    results[i] = res
        if any(r is None for r in results):
            bad = {r.profile for r, x in zip(rows, results, strict=True) if x is None}
            raise ValueError(f"profile: unknown {sorted(bad)}; allowed: {', '.join(PROFILES)}")
        return results  # type: ignore[return-value]

    def warm_up(self) -> float:
        """Compile every (profile, batch size) program; returns the seconds it took."""
        t0 = time.perf_counter()
        lat_r = getattr(self.winds, "lat_range_deg", None)
        lon_r = getattr(self.winds, "lon_range_deg", None)
        lat = 0.5 * (lat_r[0] + lat_r[1]) if lat_r else 0.0
        lon = 0.5 * (lon_r[0] + lon_r[1]) if lon_r else 0.0
        when = self.time_range[0] if self.time_range is not None else 0.0
        rows = {
            "standard": FlightRow("standard", lat, lon, 0.0, when, 5.0, 1000.0, 5.0),
            "float": FlightRow(
                "float", lat, lon, 0.0, when, 5.0, float_alt_m=1000.0, stop_posix_s=when + 600
            ),
            "reverse": FlightRow("reverse", lat, lon, 1000.0, when + 600, 5.0),
        }
        for profile, row in rows.items():
            for size in self.batch_sizes:
                self._run_chunk(profile, [row] * size)
                if profile == "reverse":
                    continue
                # Every program of the forward loop, whatever the warm-up flight needed.
                more, settle = self._programs[profile]
                params = jax.device_put(self._columns([row] * size, size))
                state = more(self._env_dyn, self._blank(size), params, True)[0]
                jax.block_until_ready(more(self._env_dyn, state, params, False))
                if self.env.ground_fn is not None:
                    jax.block_until_ready(settle(self._env_dyn, state, params))
        return time.perf_counter() - t0
