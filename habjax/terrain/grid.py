"""The ground model: a regular latitude/longitude grid of heights, bilinear and jit-able.

A :class:`Terrain` is an :class:`equinox.Module` (its heights are a leaf, so one compiled
flight serves any terrain of the same shape) and a function ``terrain(lat_deg, lon_deg)
-> height_m`` that the engine calls as its ground (``Env.ground_fn``). Heights are metres
above mean sea level (the DEM's vertical datum: EGM96/EGM2008 geoid for SRTM, GLO-90,
ETOPO 2022 and GEBCO, which the forecasts' geopotential heights also refer to).

* Samples sit at the grid nodes ``lat0 + i dlat``, ``lon0 + j dlon`` (pixel centres of a
  GeoTIFF or NetCDF grid, the exact integer-degree nodes of SRTM ``.hgt`` tiles); between
  nodes the height is bilinear, so it is continuous and the landing search in the step
  (:func:`habjax.integrate.step`) sees a well-defined surface.
* Outside the grid, or where a corner is a void (NaN), the height is the ``fallback``
  terrain's (a coarser grid, e.g. the forecast's own ``orog``), else ``outside_m``.
  :meth:`Terrain.covers` says, host side, which points the fine grid covered, so every
  output can flag a landing on the fallback.
* The engine reads a chain without voids as one :class:`ChainLookup` (every grid's
  heights in one array: four corner gathers a point, whichever grid answers), which
  gives the chain's heights bitwise.
* Heights are stored as float32 (a DEM is quantised to metres or decimetres); the
  interpolation runs in the query's precision. Only the flight's box is held in memory:
  :func:`habjax.terrain.load_terrain` reads that window from files that stay on disk.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from habjax.terrain.errors import TerrainError

__all__ = ["ChainLookup", "Terrain", "TerrainError", "chain_lookup", "terrain_from_grid"]

_SNAP = 1e-4  # fraction of a cell treated as on the node [-]


def _mod_360(x_deg: Array) -> Array:
    """``jnp.mod(x_deg, 360)`` [deg], bitwise for normal ``|x_deg| < 720`` (and within [0, 360]
    for any finite value), without the remainder that XLA:CPU lowers to one scalar
    ``fmod`` call per point (about 13 ns, a quarter of a lookup). Unlike
    :func:`habjax.geodesy.mod_360` it keeps the 360 that a tiny negative value rounds to,
    as ``jnp.mod`` does (a point just west of a grid stays outside it)."""
    r = x_deg - 360.0 * jnp.floor(x_deg / 360.0)
    return jnp.where(r < 0.0, r + 360.0, r)


class Terrain(eqx.Module):
    """Heights [m above sea level] on a regular lat/lon grid, with a fallback outside.

    Attributes:
        heights_m: (n_lat, n_lon) float32 heights, row ``i`` at latitude
            ``lat0_deg + i * dlat_deg`` (south to north), column ``j`` at longitude
            ``lon0_deg + j * dlon_deg`` (west to east); NaN marks voids.
        lat0_deg, dlat_deg, lon0_deg, dlon_deg: the node grid [deg] (scalar arrays, so a
            new box of the same shape does not recompile). ``dlon_deg * n_lon`` may
            reach 360 for a global grid; longitudes wrap.
        fallback: the terrain used outside this grid or at voids (None: ``outside_m``).
        outside_m: the height [m] outside every grid of the chain.
        name: what this grid is (``"DEM N36W085.hgt"``, ``"GFS orog"``), for outputs.
        global_lon: the grid wraps in longitude (the last column joins the first).
        void_free: the heights have no void (NaN), as :func:`terrain_from_grid` found
            them (False, the default, when unknown): the engine may then read the chain
            as one :class:`ChainLookup`. Static, so a window with voids and one without
            (same shape) compile apart (the two lookups); windows alike share one.
    """

    heights_m: Array
    lat0_deg: Array
    dlat_deg: Array
    lon0_deg: Array
    dlon_deg: Array
    fallback: Terrain | None = None
    outside_m: float = eqx.field(static=True, default=0.0)
    name: str = eqx.field(static=True, default="terrain")
    global_lon: bool = eqx.field(static=True, default=False)
    void_free: bool = eqx.field(static=True, default=False)

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.heights_m.shape[0]), int(self.heights_m.shape[1])

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(south, west, north, east)`` of the node grid [deg]."""
        n, m = self.shape
        s, w = float(self.lat0_deg), float(self.lon0_deg)
        return s, w, s + (n - 1) * float(self.dlat_deg), w + (m - 1) * float(self.dlon_deg)

    @property
    def resolution_m(self) -> float:
        """North-south node spacing [m] (1 arc-second is about 30.9 m)."""
        return float(self.dlat_deg) * 111_320.0

    def _lookup(self, lat_deg: Array, lon_deg: Array) -> tuple[Array, Array]:
        """Bilinear height and whether the grid covered the point (no void)."""
        grid = (self.lat0_deg, self.dlat_deg, self.lon0_deg, self.dlon_deg)
        i, j, j1, fy, fx, inside = _cell(lat_deg, lon_deg, grid, *self.shape, self.global_lon)
        dtype = fy.dtype
        # Four corner gathers: under vmap four scalar gathers, about 3x cheaper on CPU
        # than one gather of the 2x2 block (DEM + orog chain: 10 against 33 ns per point,
        # 10^4 points, load 9, 2026-12-16), and the same values.
        h = self.heights_m
        h00, h01 = h[i, j].astype(dtype), h[i, j1].astype(dtype)
        h10, h11 = h[i + 1, j].astype(dtype), h[i + 1, j1].astype(dtype)
        val = _bilinear(h00, h01, h10, h11, fx, fy)
        return val, inside & ~jnp.isnan(val)

    def __call__(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> Array:
        """Height [m] at the point(s) (any broadcastable shapes; jit- and vmap-able)."""
        return _pointwise(self._height, lat_deg, lon_deg)

    def _height(self, lat: Array, lon: Array) -> Array:
        val, ok = self._lookup(lat, lon)
        if self.fallback is not None:
            other = self.fallback(lat, lon)
        else:
            other = jnp.asarray(self.outside_m, lat.dtype)
        return jnp.where(ok, val, other)

    def covers(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> np.ndarray:
        """Host side: True where this grid itself (not the fallback) gave the height.

        One compiled program per terrain shape and padded point count
        (:func:`_covers_points`), so a server's per-request call does not trace."""
        lat, lon = np.broadcast_arrays(
            np.asarray(lat_deg, np.float64), np.asarray(lon_deg, np.float64)
        )
        ok = _host_call(_covers_points, self, lat, lon)
        return ok.reshape(lat.shape)

    def source_names(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> np.ndarray:
        """Host side: the name of the grid of the chain that gave each height."""
        lat = np.asarray(lat_deg, np.float64)
        lon = np.asarray(lon_deg, np.float64)
        out = np.full(np.broadcast(lat, lon).shape, "constant", dtype=object)
        todo = np.ones(out.shape, bool)
        t: Terrain | None = self
        while t is not None:
            hit = todo & np.broadcast_to(t.covers(lat, lon), out.shape)
            out[hit] = t.name
            todo &= ~hit
            t = t.fallback
        return out

    def height(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> np.ndarray:
        """Host side: height [m] (float64 NumPy) at the point(s); the plain lookup that
        the server offers as Tawhiri's ``/api/ruaumoko/``."""
        lat = np.asarray(lat_deg, np.float64)
        lon = np.asarray(lon_deg, np.float64)
        if not (np.all(np.abs(lat) <= 90.0) and np.all(np.isfinite(lon))):
            raise TerrainError("latitude: must be within -90 to 90 degrees; longitude finite")
        lat, lon = np.broadcast_arrays(lat, lon)
        return _host_call(_height_points, self, lat, lon).astype(np.float64).reshape(lat.shape)

    def describe(self) -> str:
        s, w, n, e = self.bounds
        text = (
            f"{self.name}: {self.shape[0]}x{self.shape[1]} nodes, {s:.4f}..{n:.4f} N,"
            f" {w:.4f}..{e:.4f} E, {self.resolution_m:.0f} m"
        )
        if self.fallback is not None:
            text += f"; outside: {self.fallback.describe()}"
        else:
            text += f"; outside: {self.outside_m:g} m"
        return text


def _pointwise(height: Any, lat_deg: ArrayLike, lon_deg: ArrayLike) -> Array:
    """``height(lat, lon)`` [m] of scalar points in their common float dtype, on points of
    any broadcastable shapes (one point at a time, vmapped)."""
    lat, lon = jnp.asarray(lat_deg), jnp.asarray(lon_deg)
    dtype = jnp.result_type(lat, lon, float)
    lat, lon = lat.astype(dtype), lon.astype(dtype)
    if lat.ndim or lon.ndim:
        lat, lon = jnp.broadcast_arrays(lat, lon)
        return jax.vmap(height)(lat.ravel(), lon.ravel()).reshape(lat.shape)
    return height(lat, lon)


def _cell(
    lat_deg: Array, lon_deg: Array, grid: tuple[Array, ...], n: int, m: int, global_lon: bool
) -> tuple[Array, ...]:
    """The cell around the point of the ``n`` x ``m`` grid ``(lat0, dlat, lon0, dlon)``
    [deg] (a :class:`Terrain`'s nodes): row ``i``, columns ``j``, ``j1`` (the east one,
    wrapped on a global grid), the fractions ``fy``, ``fx`` in [0, 1], and whether the
    point lies on the grid."""
    lat0, dlat, lon0, dlon = grid
    dtype = jnp.result_type(lat_deg, lon_deg, float)
    y = (lat_deg - lat0.astype(dtype)) / dlat.astype(dtype)
    x = _mod_360(lon_deg - lon0.astype(dtype)) / dlon.astype(dtype)
    i = jnp.clip(jnp.floor(y), 0, n - 2).astype(jnp.int32)
    fy = jnp.clip(y - i, 0.0, 1.0)
    if global_lon:
        j = jnp.clip(jnp.floor(x), 0, m - 1).astype(jnp.int32)
        j1, inside_x = jnp.where(j + 1 >= m, 0, j + 1), jnp.ones_like(x, bool)
    else:
        j = jnp.clip(jnp.floor(x), 0, m - 2).astype(jnp.int32)
        j1, inside_x = j + 1, x <= m - 1 + _SNAP
    fx = jnp.clip(x - j, 0.0, 1.0)
    inside = (y >= -_SNAP) & (y <= n - 1 + _SNAP) & inside_x
    return i, j, j1, fy, fx, inside


def _bilinear(h00: Array, h01: Array, h10: Array, h11: Array, fx: Array, fy: Array) -> Array:
    """The bilinear height of a cell's corners (row, column) at the fractions ``fx``,
    ``fy``. A node next to a void (or the grid's edge) keeps its own value: a zero
    weight must not let the NaN through (within _SNAP of a cell, about 1 cm at 3")."""
    blend = lambda a, b, w: jnp.where(
        w < _SNAP, a, jnp.where(w > 1.0 - _SNAP, b, (1.0 - w) * a + w * b)
    )
    return blend(blend(h00, h01, fx), blend(h10, h11, fx), fy)


class ChainLookup(eqx.Module):
    """A void-free :class:`Terrain` chain as one lookup (:func:`chain_lookup`): every
    grid's heights in one flat array, so a point costs four corner gathers whichever
    grid answers, not four per grid of the chain (``Terrain.__call__`` computes each
    grid's height and keeps the first that covers the point). The same values, bitwise
    (tested): the cell of each grid as :class:`Terrain`'s, the first grid that covers
    the point chosen before the gathers. The engine's ground on a terrain
    (:func:`habjax.integrate.simulate`)."""

    heights_m: Array  # (sum of n_lat * n_lon,) float32: each grid's nodes, row-major
    grids: tuple[tuple[Array, Array, Array, Array], ...]  # (lat0, dlat, lon0, dlon) [deg]
    offsets: tuple[int, ...] = eqx.field(static=True)  # where each grid's nodes start
    shapes: tuple[tuple[int, int], ...] = eqx.field(static=True)
    global_lon: tuple[bool, ...] = eqx.field(static=True)
    outside_m: float = eqx.field(static=True, default=0.0)

    def __call__(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> Array:
        """Height [m] at the point(s), as the chain's ``Terrain.__call__``."""
        return _pointwise(self._height, lat_deg, lon_deg)

    def _height(self, lat: Array, lon: Array) -> Array:
        dtype = lat.dtype
        pick: tuple[Array, ...] | None = None  # from the last grid to the first
        every = zip(self.grids, self.offsets, self.shapes, self.global_lon, strict=True)
        for grid, off, (n, m), wraps in list(every)[::-1]:
            i, j, j1, fy, fx, inside = _cell(lat, lon, grid, n, m, wraps)
            cell = (off + i * m + j, off + i * m + j1, jnp.int32(m), fx, fy)
            if pick is None:
                pick = (*cell, inside)
            else:
                new = (jnp.where(inside, a, b) for a, b in zip(cell, pick[:5], strict=True))
                pick = (*new, inside | pick[5])
        assert pick is not None
        k0, k1, row, fx, fy, covered = pick  # row: the answering grid's row length
        h = self.heights_m
        h00, h01 = h[k0].astype(dtype), h[k1].astype(dtype)
        h10, h11 = h[k0 + row].astype(dtype), h[k1 + row].astype(dtype)
        val = _bilinear(h00, h01, h10, h11, fx, fy)
        # A NaN or infinite longitude is "inside" a global grid and gives NaN: the
        # chain falls through every grid to outside_m, so does this.
        return jnp.where(covered & ~jnp.isnan(val), val, jnp.asarray(self.outside_m, dtype))


def chain_lookup(ground_fn: object) -> ChainLookup | None:
    """The :class:`ChainLookup` of a :class:`Terrain` chain whose grids have no voids
    (``Terrain.void_free``, known when it was built), else None (voids need each grid's
    own test, and other functions are left as they are). Traceable: one copy of the
    heights, so run it once per flight, outside the time loop."""
    grids, t = [], ground_fn
    while isinstance(t, Terrain) and t.void_free:
        grids.append(t)
        t = t.fallback
    sizes = [g.shape[0] * g.shape[1] for g in grids]
    if t is not None or not grids or sum(sizes) >= 2**31 - 1:
        return None
    flat = [jnp.ravel(jnp.asarray(g.heights_m, jnp.float32)) for g in grids]
    return ChainLookup(
        heights_m=jnp.concatenate(flat),
        grids=tuple((g.lat0_deg, g.dlat_deg, g.lon0_deg, g.dlon_deg) for g in grids),
        offsets=tuple(int(x) for x in np.cumsum([0, *sizes[:-1]])),
        shapes=tuple(g.shape for g in grids),
        global_lon=tuple(g.global_lon for g in grids),
        outside_m=grids[-1].outside_m,
    )


@eqx.filter_jit
def _covers_points(terrain: Terrain, lat_deg: Array, lon_deg: Array) -> Array:
    """``terrain.covers`` on 1-D points, compiled (traced once per shape)."""
    return jax.vmap(lambda a, b: terrain._lookup(a, b)[1])(lat_deg, lon_deg)


@eqx.filter_jit
def _height_points(terrain: Terrain, lat_deg: Array, lon_deg: Array) -> Array:
    """``terrain(lat, lon)`` on 1-D points [m], compiled (traced once per shape)."""
    return terrain(lat_deg, lon_deg)


def _host_call(fn: Any, terrain: Terrain, lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    """``fn(terrain, lat, lon)`` on the flattened points, padded to a power of two (at
    least 1) so that a few compiled shapes serve every count; a flat NumPy array back."""
    n = int(lat.size)
    size = 1 << max(n - 1, 0).bit_length()
    pad_lat = np.zeros(size, np.float64)
    pad_lon = np.zeros(size, np.float64)
    pad_lat[:n], pad_lon[:n] = lat.ravel(), lon.ravel()
    return np.asarray(fn(terrain, jnp.asarray(pad_lat), jnp.asarray(pad_lon)))[:n]


def terrain_from_grid(
    lat_deg: ArrayLike,
    lon_deg: ArrayLike,
    heights_m: ArrayLike,
    *,
    name: str = "terrain",
    fallback: Terrain | None = None,
    outside_m: float = 0.0,
    nodata: float | None = None,
) -> Terrain:
    """A :class:`Terrain` from node coordinates (1-D, uniformly spaced, either order) and
    heights (n_lat, n_lon) [m]. Longitudes in either convention; a grid spanning the whole
    circle wraps. ``nodata`` values become voids. Raises :class:`TerrainError`."""
    lat = np.asarray(lat_deg, np.float64).ravel()
    lon = np.asarray(lon_deg, np.float64).ravel()
    h = np.asarray(heights_m, np.float32)
    if h.shape != (lat.size, lon.size):
        raise TerrainError(
            f"{name}: heights have shape {h.shape}, coordinates ({lat.size}, {lon.size})"
        )
    if lat.size < 2 or lon.size < 2:
        raise TerrainError(f"{name}: needs at least 2x2 nodes, got {h.shape}")
    if lat[0] > lat[-1]:
        lat, h = lat[::-1], h[::-1]
    if lon[0] > lon[-1] and np.all(np.diff(lon) < 0):
        lon, h = lon[::-1], h[:, ::-1]
    lon = np.unwrap(lon, period=360.0)
    for axis, c in (("latitude", lat), ("longitude", lon)):
        d = np.diff(c)
        if not (np.all(d > 0) and np.allclose(d, d.mean(), rtol=1e-4, atol=1e-9)):
            raise TerrainError(f"{name}: {axis} nodes are not uniformly increasing")
    if not (-90.0 - 1e-9 <= lat[0] and lat[-1] <= 90.0 + 1e-9):
        raise TerrainError(f"{name}: latitudes {lat[0]}..{lat[-1]} outside -90..90")
    h = np.array(h, np.float32)
    if nodata is not None and np.isfinite(nodata):
        h[h == np.float32(nodata)] = np.nan
    dlat = (lat[-1] - lat[0]) / (lat.size - 1)
    dlon = (lon[-1] - lon[0]) / (lon.size - 1)
    if lon[-1] - lon[0] >= 360.0 - 0.5 * dlon:  # the whole circle, maybe repeated nodes
        keep = lon < lon[0] + 360.0 - 0.5 * dlon
        lon, h = lon[keep], h[:, keep]
    global_lon = abs(dlon * lon.size - 360.0) < 1e-6 * 360.0
    lon0 = ((lon[0] + 180.0) % 360.0) - 180.0
    f64: Any = np.float64
    return Terrain(
        heights_m=jnp.asarray(h),
        lat0_deg=jnp.asarray(f64(lat[0])),
        dlat_deg=jnp.asarray(f64(dlat)),
        lon0_deg=jnp.asarray(f64(lon0)),
        dlon_deg=jnp.asarray(f64(dlon)),
        fallback=fallback,
        outside_m=float(outside_m),
        name=name,
        global_lon=bool(global_lon),
        void_free=not bool(np.isnan(h).any()),
    )
