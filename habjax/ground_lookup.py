"""The ground only matters near the ground: look it up only for members that can land.

A ground function (a :class:`habjax.terrain.Terrain` DEM chain) costs one bilinear
lookup (four corner gathers) per grid of the chain, member and step. A member can only
land in a step that it ends in descent at or below the highest ground around it, so
under ``vmap`` the step's lookup (:func:`ground_when_near`) runs in three tiers, each a
``lax.cond`` on one chunk-level value:

1. Far above: no member in descent ends its step at or below the chain's highest height
   anywhere (:attr:`GroundBound.top_m`): nothing else runs.
2. Near: the bound is tightened to the box the chunk's descending members are in (the
   highest block of each grid of the chain that meets the box, from block maxima
   computed once per flight: :func:`ground_bound`); members above it need no ground.
3. The lookup runs for the chunk only while some member is at or below that bound.

A member above the bound gets the bound as its ground, which is below it whenever it is
in descent: the landing test (``alt1 <= ground1``) is false either way, so landings are
bit-identical to a lookup at every step.

Measured 2026-12-16 (20:18-20:27 UTC, load 5-7; ``bench_terrain.py``'s flight, 10^4
members in one chunk, dt 60 s; CPU-time mins of 7 interleaved rounds against the
flat ground, throwaway probes that patch one part out):

* All of it: 1.25-1.32x CPU (``bench_terrain.py``'s wall-time mins: 1.115x).
* The landing search (:func:`habjax.integrate.settle_landing`, 8 Illinois steps, each
  a DEM-chain lookup of the whole chunk): those loaded probes read 0.17-0.20 of the
  flat chunk; re-measured on the idle machine (21:30 UTC, load 0.5-1.2, 9 interleaved
  rounds, wall/CPU mins) it is 0.05 / 0.04 (terrain 1.255x / 1.287x the flat chunk,
  with no landing search 1.204x / 1.238x, with 0 Illinois steps 1.194x / 1.240x): the
  bulk is inside the loop. 6 steps instead of 8 move landings by up to 12 m (p99 1 m).
* The tiers' conds, with a 2x2 constant ground behind them (lookups only at the
  landing): 1.11x CPU (1.04x wall); in ascent alone, where only the far tier's cond
  runs, 1.07x CPU. Running the blocks in which no member is in descent without the
  conds (a chunk-level cond per block, the block redone on the terrain if a member
  fell below the bound in it) was bitwise and gave nothing measurable (1.25x against
  1.23x; 2 of the chunk's 6 blocks): left out.
* The near tier's lookups of the whole chunk (the steps in which any member is near
  its ground), and the compaction tail of :func:`habjax.integrate.simulate_batch`
  (its blocks run these tiered steps too, on N/8 members): the rest. A lookup at
  every step instead of the tiers: 2.2x.
* :class:`GroundBound`: one pass over the grids' nodes per chunk (150 k here, against
  7x10^5 member-steps); not measured apart.

A DEM-chain lookup is four corner gathers per grid (``habjax.terrain.grid``): 10-16 ns
per point at 10^4 points, against 30-48 ns for the former 2x2-block gather. A gather of
only the members that need the lookup (``jnp.nonzero``) ran 0.7x the whole chunk's
lookup in isolation, too little to keep. Inside one member's program (no ``vmap``) the
conds are the member's own.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax
from jax.custom_batching import custom_vmap

__all__ = ["GroundBound", "ground_bound", "ground_bound_m", "ground_when_near"]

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
