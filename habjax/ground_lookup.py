"""The ground only matters near the ground: look it up only where a member can land.

A ground function (a :class:`habjax.terrain.Terrain` DEM chain) costs one bilinear
lookup (four corner gathers) per grid of the chain, member and step, and inside the
step far more than that: XLA:CPU makes each corner gather its own kernel and copies
the arithmetic that computed its point (the step's geodesy) into each of them. A
member can only land in a step that it ends in descent at or below the highest ground
around it, so the engine's early-exit loop (:func:`habjax.integrate.simulate`) flies a
constant-rate flight on a terrain in two passes:

1. No lookup and no landing logic: the flat ground's step. Once per block of 16 steps
   a :class:`HoldBox` is made from the flying members' box (widened by what a member
   can travel in the block at :data:`REACH_SPEED_M_S`) and the chain's block maxima
   (:func:`ground_bound`, once per flight). A member in descent whose next step could
   end at or below the box's highest ground (its altitude minus ``dt`` times its
   descent rate bounded by the rate :data:`HOLD_ABOVE_M` higher up), or that has left
   the box, waits (phase ``HELD``), decided on each step's new state and carried in
   its phase, so the step's freeze mask stays the plain one.
2. The waiting members, all near their ground at once, fly on in 4-step blocks
   (:func:`land_block`; one block lands 99.5 % of ``bench_terrain.py``'s members; 3-step
   blocks in the batch runner's tail): the steps look no ground up either, and after
   each block the ground under every step's end point is looked up at once, on points
   the block's scan has written out (inside the step each corner gather recomputed the
   step's geodesy).

Each member's steps are the same arithmetic as with a lookup at every step (a step that
cannot reach the ground cannot land), so landings are those of the one-pass loop
(bit-identical in the same program; to rounding where the two compile apart). Other vehicles
(physics, float) and the fixed-length loops (trajectories, fits) keep one pass with the
step's lookup in three tiers (:func:`ground_when_near`), each a ``lax.cond`` on one
chunk-level value: far above the chain's highest height nothing runs; near, the bound is
tightened to the descending members' box; the lookup runs for the chunk only while some
member is at or below that bound (a member above it gets the bound as its ground: the
landing test is false either way).

The landing step is then located by :func:`settle_landing` (8 Illinois steps along the
step's line, each a DEM-chain lookup), in a rolled loop with every lookup of the search
inside it: unrolled, each iteration's corner gathers recomputed every earlier
iteration's arithmetic.

Every lookup of a flight reads a void-free chain (a DEM and its forecast-orog fallback)
as one :class:`~habjax.terrain.grid.ChainLookup` (:func:`with_ground_bound`, once per
flight): the covering grid is chosen from the points' arithmetic, then four corner
gathers, not four per grid of the chain; the same heights bitwise.

Measured by ``benchmarks/bench_terrain.py`` (10^4 members in one chunk, dt 60 s, 21
rounds a process, 5 processes in each threading mode, 2026-12-17 11:09-11:14 UTC): the
terrain chunk 1.084x the flat one per member-step with XLA's default threading, 1.066x
with one thread per kernel (medians of the rounds' ratios; 1.042-1.114 and 1.061-1.072
per process). The probes behind each change, and what was tried and dropped, are in
``benchmarks/HISTORY.md`` (issue 10).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax
from jax.custom_batching import custom_vmap

from habjax import stages
from habjax.geodesy import wrap_lon
from habjax.state import LANDED, Config, Env, Events, Params, State
from habjax.vehicle import FloatRates

__all__ = [
    "GroundBound",
    "HoldBox",
    "NoLookup",
    "ground_bound",
    "ground_bound_m",
    "ground_when_near",
    "hold_box",
    "land_block",
    "settle_landing",
    "with_ground_bound",
]

_BLOCKS = 32  # block maxima per axis and grid (at most _BLOCKS^2 values each)


class GroundBound(eqx.Module):
    """Upper bounds [m] of a ground function: everywhere, and per block of its grids.

    ``top_m``: the highest height anywhere (scalar). ``blocks``: per grid of the chain,
    ``(lat_lo, lat_hi, lon_lo, lon_hi, top)``: the latitude and longitude extent [deg]
    of each block (rows and columns of nodes, one node of overlap, half a cell of
    margin; longitudes unwrapped from the grid's west edge) and the block's highest
    node (-inf where all are voids). ``floor_m``: the height outside every grid.
    """

    top_m: Array
    blocks: tuple[tuple[Array, Array, Array, Array, Array], ...]
    floor_m: Array

    def in_box(self, s: Array, n: Array, w: Array, e: Array) -> Array:
        """The highest height [m] the function can return in the box south ``s``, north
        ``n``, west ``w``, east ``e`` [deg] (``w <= e``, within -180..180 or wider)."""
        out = self.floor_m
        for lat_lo, lat_hi, lon_lo, lon_hi, top in self.blocks:
            rows = (lat_hi >= s) & (lat_lo <= n)
            cols = jnp.zeros(lon_lo.shape, bool)
            for k in (-360.0, 0.0, 360.0):
                cols = cols | ((lon_hi >= w + k) & (lon_lo <= e + k))
            hit = rows[:, None] & cols[None, :]
            out = jnp.maximum(out, jnp.max(jnp.where(hit, top, -jnp.inf)))
        return out


def _blocks_of(t: Any) -> tuple[Array, Array, Array, Array, Array]:
    """Block maxima of one :class:`~habjax.terrain.Terrain` grid (traceable)."""
    n, m = t.shape
    h = jnp.asarray(t.heights_m, jnp.float32)
    if t.global_lon:  # the cells from the last column back to the first
        h = jnp.concatenate([h, h[:, :1]], axis=1)
        m += 1
    bi, bj = -(-(n - 1) // _BLOCKS), -(-(m - 1) // _BLOCKS)  # cells per block
    nbi, nbj = -(-(n - 1) // bi), -(-(m - 1) // bj)
    # Block k covers nodes k*b .. (k+1)*b (the cells between them): pad to whole blocks.
    pad = jnp.full((nbi * bi + 1, nbj * bj + 1), -jnp.inf, jnp.float32)
    pad = pad.at[:n, :m].set(jnp.where(jnp.isnan(h), -jnp.inf, h))
    rows = jnp.max(pad[: nbi * bi].reshape(nbi, bi, -1), axis=1)  # nodes k*b .. (k+1)*b-1
    rows = jnp.maximum(rows, pad[bi::bi])  # and node (k+1)*b
    top = jnp.max(rows[:, : nbj * bj].reshape(nbi, nbj, bj), axis=2)
    top = jnp.maximum(top, rows[:, bj::bj])
    dtype = jnp.result_type(t.lat0_deg, float)
    ki, kj = np.arange(nbi), np.arange(nbj)
    lat0, dlat = t.lat0_deg.astype(dtype), t.dlat_deg.astype(dtype)
    lon0, dlon = t.lon0_deg.astype(dtype), t.dlon_deg.astype(dtype)
    lat_lo = lat0 + (ki * bi - 0.5) * dlat
    lat_hi = lat0 + ((ki + 1) * bi + 0.5) * dlat
    lon_lo = lon0 + (kj * bj - 0.5) * dlon
    lon_hi = lon0 + ((kj + 1) * bj + 0.5) * dlon
    return lat_lo, lat_hi, lon_lo, lon_hi, top


def ground_bound(ground_fn: object) -> GroundBound | None:
    """The :class:`GroundBound` of a :class:`~habjax.terrain.Terrain` chain, or None when
    ``ground_fn`` is another function. Traceable; run it once, outside the time loop.

    Bilinear interpolation never exceeds the nodes of its cell, a point outside a grid
    (or at a void) takes the next grid's height, and outside the last grid its constant
    ``outside_m``, so the bounds hold for every point."""
    from habjax.terrain.grid import Terrain

    blocks = []
    t = ground_fn
    floor = None
    while isinstance(t, Terrain):
        blocks.append(_blocks_of(t))
        if t.fallback is None:
            floor = jnp.float32(t.outside_m)
        t = t.fallback
    if t is not None or floor is None:  # a chain ending on another function: no bound
        return None
    top = floor
    for b in blocks:
        top = jnp.maximum(top, jnp.max(b[4]))
    return GroundBound(top, tuple(blocks), floor)


def with_ground_bound(env: Env) -> Env:
    """The engine's env for one flight (once, outside the time loop; unbatched under
    vmap): the ground's :class:`GroundBound`, so the step looks the ground up only near
    it, and a void-free DEM chain as one :class:`~habjax.terrain.grid.ChainLookup` (the
    same heights, four corner gathers a point instead of four per grid). Run it on the
    env as built (its ``ground_fn`` the :class:`~habjax.terrain.Terrain` chain): an env
    whose bound is set is returned as it is, and a ChainLookup has no bound of its own.
    A chain with a void in any grid (an SRTM window with voids, the all-void placeholder
    of a flight off the DEM) is left as it is: a void needs its own grid's corners
    before the fallback answers, so it keeps the per-grid lookup (README, Not yet)."""
    from habjax.terrain.grid import chain_lookup

    if env.ground_fn is not None and env.ground_bound is None:
        bound = ground_bound(env.ground_fn)
        if bound is not None:
            one = chain_lookup(env.ground_fn)
            ground = env.ground_fn if one is None else one
            return dataclasses.replace(env, ground_fn=ground, ground_bound=bound)
    return env


def ground_bound_m(ground_fn: object) -> Array | None:
    """Highest height [m] ``ground_fn`` can return, or None when unknown (see
    :func:`ground_bound`)."""
    bound = ground_bound(ground_fn)
    return None if bound is None else bound.top_m


def _box_bound(bound: GroundBound, desc: Array, lat: Array, lon: Array) -> Array:
    """The bound over the box of the descending members' end points."""
    big = jnp.asarray(jnp.inf, lat.dtype)
    s, n = jnp.min(jnp.where(desc, lat, big)), jnp.max(jnp.where(desc, lat, -big))
    w, e = jnp.min(jnp.where(desc, lon, big)), jnp.max(jnp.where(desc, lon, -big))
    return bound.in_box(s, n, w, e)


def ground_when_near(
    ground_fn: object,
    bound: GroundBound,
    desc: Array,
    alt1_m: Array,
    lat_deg: Array,
    lon_deg: Array,
) -> Array:
    """``ground_fn(lat, lon)`` [m] for the members that can land in this step, a bound
    below the member for the others (see the module docstring).

    ``desc``: the member is active and in descent; ``alt1_m`` [m] its altitude at the
    step's end, ``lat_deg``/``lon_deg`` its end point."""
    leaves, treedef = jax.tree.flatten(ground_fn)
    b_leaves, b_def = jax.tree.flatten(bound)
    nl = len(leaves)

    def call(lat: Array, lon: Array, lv: Any) -> Array:
        return jnp.asarray(jax.tree.unflatten(treedef, lv)(lat, lon), lat.dtype)

    def tiers(bnd: GroundBound, dsc: Array, alt: Array, lat: Array, lon: Array, look: Any):
        dtype = lat.dtype
        top = jnp.asarray(bnd.top_m, dtype)

        def near() -> Array:
            local = _box_bound(bnd, dsc, lat, lon).astype(dtype)
            need = dsc & (alt <= local)
            return lax.cond(
                jnp.any(need),
                lambda: look(need, local),
                lambda: jnp.broadcast_to(local, lat.shape),
            )

        far = jnp.any(dsc & (alt <= top))
        return lax.cond(far, near, lambda: jnp.broadcast_to(top, lat.shape))

    @custom_vmap
    def f(dsc: Array, alt: Array, lat: Array, lon: Array, *rest: Array) -> Array:
        lv, bl = rest[:nl], rest[nl:]
        bnd = jax.tree.unflatten(b_def, bl)
        return tiers(bnd, dsc, alt, lat, lon, lambda need, local: call(lat, lon, lv))

    @f.def_vmap
    def _rule(axis_size: int, in_batched: list[bool], *args: Array) -> tuple[Array, bool]:
        shaped = [
            a if b else jnp.broadcast_to(a, (axis_size, *jnp.shape(a)))
            for a, b in zip(args[:4], in_batched[:4], strict=True)
        ]
        dsc, alt, lat, lon = shaped
        lv, bl = args[4 : 4 + nl], args[4 + nl :]
        lv_b, bl_b = in_batched[4 : 4 + nl], in_batched[4 + nl :]
        axes = (0, 0, list(0 if b else None for b in lv_b))
        every = lambda la, lo: jax.vmap(call, in_axes=axes)(la, lo, list(lv))
        if any(bl_b):  # a bound per member: no shared tiers, look up every member
            return every(lat, lon).astype(lat.dtype), True
        bnd = jax.tree.unflatten(b_def, bl)
        look = lambda need, local: every(lat, lon)
        return tiers(bnd, dsc, alt, lat, lon, look).astype(lat.dtype), True

    return f(desc, alt1_m, lat_deg, lon_deg, *leaves, *b_leaves)


# --- the first pass's box ------------------------------------------------------------------

#: Horizontal speed [m/s] that the box of a block of steps allows for (jet-stream winds
#: reach ~100 m/s): a member that goes further is held anyway, so this bounds nothing
#: but the box's size.
REACH_SPEED_M_S = 200.0
_M_PER_DEG = 111_320.0


class HoldBox(eqx.Module):
    """The first pass's ground for one block of constant-rate steps: ``top_m`` [m], the
    highest ground in the box ``lat_lo..lat_hi``, ``lon_lo..lon_hi`` [deg] (longitudes
    unwrapped from ``lon_lo``) around the flying members, widened by the distance a
    member can go in the block and one step more; ``rate_factor`` [-] bounds the descent
    factor ``sqrt(rho0 / rho)`` up to :data:`HOLD_ABOVE_M` above ``top_m``.

    A member in descent is held at a step's start (:func:`habjax.integrate.step`) when
    the step could end at or below ``top_m`` (its start minus ``dt`` times its sea-level
    rate times ``rate_factor``: the rate only slows as it descends), or when it starts
    outside the box; any other step cannot reach the ground. The test reads only the
    step's start: one that read the step's end made XLA copy the descent's arithmetic
    into each of the state's outputs (1.5x the flat step)."""

    top_m: Array
    lat_lo: Array
    lat_hi: Array
    lon_lo: Array
    lon_hi: Array
    rate_factor: Array

    def holds(self, alt_m: Array, drop_m: Array, lat_deg: Array, lon_deg: Array) -> Array:
        """A step from ``alt_m`` [m], ``lat_deg``, ``lon_deg`` [deg] (longitude in
        -360..360, unwrapped) that descends at most ``drop_m`` [m] needs the ground."""
        east = lon_deg - self.lon_lo  # -540..540 (lon_lo in -180..180): selects, not fmod
        east = jnp.where(east < 0.0, east + 360.0, east)
        east = jnp.where(east < 0.0, east + 360.0, jnp.where(east >= 360.0, east - 360.0, east))
        out = (lat_deg < self.lat_lo) | (lat_deg > self.lat_hi) | (east > self.lon_hi - self.lon_lo)
        return (alt_m - drop_m <= self.top_m) | (drop_m > HOLD_ABOVE_M) | out


class NoLookup(eqx.Module):
    """``Env.hold_bound`` of the second pass's steps: no lookup and nobody held; the
    ground is looked up after each block (:func:`land_block`)."""


#: How far above the box's highest ground [m] :attr:`HoldBox.rate_factor` holds.
HOLD_ABOVE_M = 3000.0


def hold_box(
    bound: GroundBound,
    flying: Array,
    lat_deg: Array,
    lon_deg: Array,
    reach_m: float,
    factor: Callable[[Array], Array],
) -> HoldBox:
    """The :class:`HoldBox` of a block of steps: the box of the ``flying`` members'
    points ``lat_deg``, ``lon_deg`` [deg] (arrays over the members); a start outside it
    widened by ``reach_m`` [m] (the block at :data:`REACH_SPEED_M_S`) is held, and its
    ``top_m`` covers one ``reach_m`` more. A box wider than 180 deg of longitude (a
    chunk across the antimeridian, too) or reaching a pole spans every longitude.
    ``factor(alt_m)``: the descent factor at an altitude. Once per block, not per step."""
    dtype = lat_deg.dtype
    big = jnp.asarray(jnp.inf, dtype)
    dlat = reach_m / _M_PER_DEG
    s = jnp.min(jnp.where(flying, lat_deg, big)) - dlat
    n = jnp.max(jnp.where(flying, lat_deg, -big)) + dlat
    cos_max = jnp.cos(jnp.deg2rad(jnp.clip(jnp.maximum(jnp.abs(s), jnp.abs(n)) + dlat, 0.0, 90.0)))
    dlon = dlat / jnp.maximum(cos_max, 1e-3)
    w = jnp.min(jnp.where(flying, lon_deg, big)) - dlon
    e = jnp.max(jnp.where(flying, lon_deg, -big)) + dlon
    globe = (e - w + 2.0 * dlon >= 180.0) | (s - dlat <= -90.0) | (n + dlat >= 90.0)
    globe = globe | ~jnp.any(flying)
    w0 = jnp.mod(w + 180.0, 360.0) - 180.0  # the west edge in -180..180, the east after it
    e, w = jnp.where(globe, 540.0, w0 + (e - w)), jnp.where(globe, -180.0, w0)
    top = bound.in_box(s - dlat, n + dlat, w - dlon, e + dlon).astype(dtype) + 1.0  # rounding
    rate = jnp.asarray(factor(top + HOLD_ABOVE_M), dtype)
    return HoldBox(top, s, n, w, e, rate)


def land_block(
    step: Callable[..., tuple[State, tuple[Array, ...]]],
    s: State,
    params: Params,
    env: Env,
    cfg: Config,
    n: int,
) -> State:
    """The engine's second pass on a terrain, one block of one member: ``n`` steps
    that look no ground up (``env.hold_bound`` a :class:`NoLookup`; ``step`` is
    :func:`habjax.integrate._step`, which also returns the point where it would look
    the ground up), then the ground under every step's end point at once. A member
    whose step ended at or below it ends as a step with a lookup leaves it: at that
    step's end (the step taken whole), its start kept in ``events`` for
    :func:`settle_landing`; the result's fields are those of a lookup at every step
    (the same arithmetic up to the landing step). Inside the step each corner gather
    recomputed the step's geodesy; here the points are the scan's outputs."""

    def one(x: State, _: None) -> tuple[State, tuple[Array, ...]]:
        y, probe = step(x, params, env, cfg)
        return y, (*probe, y.t_s, y.dlat_deg, y.dlon_deg, y.alt_m, y.left_domain)

    last, rec = lax.scan(one, s, None, length=n)

    # The first landing in a loop over the steps (its carry is materialised): a mask
    # made of the lookups was copied into each of the state's selects.
    def look(c: tuple[Any, ...], r: tuple[Array, ...]) -> tuple[tuple[Any, ...], None]:
        found, land, start = c
        ground, alt1, can, *end = r
        hit = ~found & can & (alt1 <= ground)
        land = tuple(jnp.where(hit, a, b) for a, b in zip((*end, *start), land, strict=True))
        return (found | hit, land, tuple(end[:4])), None

    start = (s.t_s, s.dlat_deg, s.dlon_deg, s.alt_m)
    c0 = (jnp.zeros((), bool), (*start, s.left_domain, *start), start)
    ground = env.ground(params, rec[0], rec[1])
    found, (t, dlat, dlon, alt, left, *at), _ = lax.scan(look, c0, (ground, *rec[2:]))[0]
    pick = lambda a, b: jnp.where(found, a, b)
    prev = dataclasses.replace(s, dlat_deg=at[1], dlon_deg=at[2])  # the landing step's start
    ev = last.events
    ev = dataclasses.replace(
        ev,
        land_t_s=pick(at[0], ev.land_t_s),
        land_lat_deg=pick(prev.lat_deg, ev.land_lat_deg),
        land_lon_deg=pick(prev.lon_deg, ev.land_lon_deg),
        land_alt_m=pick(at[3], ev.land_alt_m),
    )
    return dataclasses.replace(
        last,
        t_s=pick(t, last.t_s),
        dlat_deg=pick(dlat, last.dlat_deg),
        dlon_deg=pick(dlon, last.dlon_deg),
        alt_m=pick(alt, last.alt_m),
        left_domain=pick(left, last.left_domain),
        phase=pick(jnp.full_like(last.phase, LANDED), last.phase),
        events=ev,
    )


# --- the landing on a ground function ------------------------------------------------------

LAND_ITERATIONS = 8  # Illinois steps that locate a landing on a ground function


def settle_landing(state: State, params: Params, env: Env, cfg: Config) -> State:
    """Locate the landing of a member that stopped below a ground function.

    The landing step moved along a straight line from the event point ``p0`` (the step's
    start, kept in ``events``) to the state ``p1`` (below the ground); the landing is the
    root of ``h(f) = alt(f) - ground(lat(f), lon(f))`` on [0, 1]. A linear crossing
    would assume the ground varies linearly along the step, which in hills misses by
    tens of metres on a 60 s step (600 m of drift); :data:`LAND_ITERATIONS` Illinois
    (regula falsi) steps bracket the root to well under a metre, and the landing altitude
    is the ground at the final point itself, so the landing lies on the terrain. Runs
    once per member, after the loop. Without a ground function it returns ``state``.
    """
    if env.ground_fn is None or isinstance(params.vehicle, FloatRates):
        return state
    ev = state.events
    landed = (state.phase == LANDED) & ~jnp.isnan(ev.land_t_s)
    lat0 = jnp.where(landed, ev.land_lat_deg, state.lat_deg)
    lon0 = jnp.where(landed, ev.land_lon_deg, state.lon_deg)
    alt0 = jnp.where(landed, ev.land_alt_m, state.alt_m)
    t0 = jnp.where(landed, ev.land_t_s, state.t_s)
    dlat = state.lat_deg - lat0
    dlon = wrap_lon(state.lon_deg - lon0)
    dz = state.alt_m - alt0
    ground = lambda f: env.ground(
        params, jnp.clip(lat0 + f * dlat, -90.0, 90.0), wrap_lon(lon0 + f * dlon)
    )
    last = LAND_ITERATIONS + 2

    def search(k: Array, c: tuple[Array, ...]) -> tuple[Array, ...]:
        """Step k of the search: the ends' heights (0, 1), the Illinois steps, then the
        ground at the landing point (``last``); one lookup each."""
        fa, ha, fb, hb, f, _ = c
        at = jnp.where(k == 0, 0.0, jnp.where(k == 1, 1.0, f)).astype(f.dtype)
        g = ground(at)
        hf = alt0 + f * dz - g
        above = hf > 0.0  # the root lies in [f, fb], else in [fa, f]
        # Illinois: halve the value kept at the end point that stays, so it cannot stall.
        ia, iha, ib, ihb = (
            jnp.where(above, f, fa),
            jnp.where(above, hf, 0.5 * ha),
            jnp.where(above, fb, f),
            jnp.where(above, 0.5 * hb, hf),
        )
        ill = (k >= 2) & (k < last)
        ha = jnp.where(k == 0, alt0 - g, jnp.where(ill, iha, ha))
        hb = jnp.where(k == 1, alt0 + dz - g, jnp.where(ill, ihb, hb))
        fa, fb = jnp.where(ill, ia, fa), jnp.where(ill, ib, fb)
        f = jnp.where(k == 1, stages.fraction(ha, ha - hb), f)
        f = jnp.where(ill, ia + (ib - ia) * stages.fraction(iha, iha - ihb), f)
        return fa, ha, fb, hb, f, g

    # One rolled loop for every lookup: unrolled, each lookup's corner gathers (own
    # kernels on XLA:CPU) recomputed every earlier lookup's arithmetic (3.6 us a member,
    # 0.35 of the flat chunk), and even the three outside the loop cost 2.5x bare ones;
    # in the loop they read its carry, materialised once per step.
    zero = jnp.zeros_like(alt0)
    c0 = (zero, zero, jnp.ones_like(alt0), zero, zero, zero)
    *_, f, ground_m = lax.fori_loop(0, last + 1, search, c0)
    lat = jnp.clip(lat0 + f * dlat, -90.0, 90.0)
    lon = wrap_lon(lon0 + f * dlon)
    dtype = state.alt_m.dtype
    point = (t0 + f * (state.t_s - t0), lat, lon, ground_m)
    old = (ev.land_t_s, ev.land_lat_deg, ev.land_lon_deg, ev.land_alt_m)
    t, la, lo, al = (jnp.where(landed, p, o).astype(dtype) for p, o in zip(point, old, strict=True))
    ev = Events(ev.burst_t_s, ev.burst_lat_deg, ev.burst_lon_deg, ev.burst_alt_m, t, la, lo, al)
    return dataclasses.replace(
        state,
        t_s=jnp.where(landed, t, state.t_s),
        dlat_deg=jnp.where(landed, la - state.lat0_deg, state.dlat_deg).astype(dtype),
        dlon_deg=jnp.where(landed, wrap_lon(lo - state.lon0_deg), state.dlon_deg).astype(dtype),
        alt_m=jnp.where(landed, al, state.alt_m),
        events=ev,
    )
