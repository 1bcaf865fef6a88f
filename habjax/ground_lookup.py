"""The ground only matters near the ground: skip the terrain lookup far above it.

A ground function (a :class:`habjax.terrain.Terrain` DEM chain) costs one bilinear
gather per member and step, as much as a third of a constant-rate step
(``benchmarks/PROFILE.md``). A member can only land in a step whose end point is at or
below the highest height the ground function returns (:func:`ground_bound_m`), and only
in descent, so under ``vmap`` the lookup of a whole chunk runs inside a ``lax.cond`` on
one chunk-level scalar: "is any member of the chunk in descent and at or below that
height?". Otherwise every member gets that height as its ground, which is below all of
them: the landing test (``alt1 <= ground1``) is false either way, so results are
bit-identical. Inside one member's program (no ``vmap``) the cond is the member's own.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array, lax
from jax.custom_batching import custom_vmap

__all__ = ["ground_bound_m", "ground_when_near"]


def ground_bound_m(ground_fn: object) -> Array | None:
    """Highest height [m] ``ground_fn`` can return, or None when unknown.

    A :class:`~habjax.terrain.Terrain` chain: the largest node of every grid of the chain
    and the height outside them (bilinear interpolation never exceeds its nodes).
    Traceable; run it once, outside the time loop.
    """
    from habjax.terrain.grid import Terrain

    top: Array | None = None
    t = ground_fn
    while isinstance(t, Terrain):
        h = jnp.asarray(t.heights_m, jnp.float32)
        # A grid of voids only (a box off the DEM) bounds nothing: -inf, not NaN.
        m = jnp.max(jnp.where(jnp.isnan(h), -jnp.inf, h))
        top = m if top is None else jnp.maximum(top, m)
        if t.fallback is None:
            top = jnp.maximum(top, jnp.float32(t.outside_m))
        t = t.fallback
    if t is not None:  # a chain ending on another function: no bound
        return None
    return top


def ground_when_near(
    ground_fn: object, top_m: Array, need: Array, lat_deg: Array, lon_deg: Array
) -> Array:
    """``ground_fn(lat, lon)`` [m] where ``need`` holds for some member, else ``top_m``.

    ``need``: the member is in descent and its step ends at or below ``top_m``. Under
    ``vmap`` the lookup runs for the whole batch when any member needs it (one
    ``lax.cond`` on ``any(need)``), and is skipped otherwise.
    """
    leaves, treedef = jax.tree.flatten(ground_fn)
    n_leaves = len(leaves)

    def call(lat: Array, lon: Array, *lv: Array) -> Array:
        return jnp.asarray(jax.tree.unflatten(treedef, lv)(lat, lon), lat.dtype)

    @custom_vmap
    def f(top: Array, nd: Array, lat: Array, lon: Array, *lv: Array) -> Array:
        return lax.cond(
            nd, lambda: call(lat, lon, *lv), lambda: jnp.broadcast_to(top, lat.shape)
        ).astype(lat.dtype)

    @f.def_vmap
    def _rule(
        axis_size: int,
        in_batched: list[bool],
        top: Array,
        nd: Array,
        lat: Array,
        lon: Array,
        *lv: Array,
    ) -> tuple[Array, bool]:
        top_b, nd_b, lat_b, lon_b, *lv_b = in_batched
        any_need = jnp.any(nd) if nd_b else nd
        lat = lat if lat_b else jnp.broadcast_to(lat, (axis_size, *lat.shape))
        lon = lon if lon_b else jnp.broadcast_to(lon, (axis_size, *lon.shape))
        axes = (0, 0) + tuple(0 if b else None for b in lv_b)
        top_full = top if top_b else jnp.broadcast_to(top, lat.shape)

        def look() -> Array:
            return jax.vmap(call, in_axes=axes)(lat, lon, *lv).astype(lat.dtype)

        out = lax.cond(any_need, look, lambda: top_full.astype(lat.dtype))
        return out, True

    del n_leaves
    top = jnp.asarray(top_m, lat_deg.dtype)
    return f(top, need, lat_deg, lon_deg, *leaves)
