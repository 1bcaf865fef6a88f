"""Open a DEM (file or directory of tiles) and cut the flight's box out of it.

:func:`open_dem` indexes a file or a directory of tiles (``.hgt``, GeoTIFF, NetCDF,
GRIB; subdirectories included) without reading heights. :func:`load_terrain` mosaics
the tiles that meet a box onto one node grid (the finest tile's, decimated if the box
would exceed ``max_cells``) and returns a :class:`~habjax.terrain.grid.Terrain`: only
that box is ever in memory, so a continent of tiles on disk costs nothing until a
flight needs a piece of it. :func:`from_settings` is the one place the CLI, batch and
server read the ``HABJAX_TERRAIN`` setting.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from habjax.catalogue import TERRAIN_RADIUS_KM as DEFAULT_RADIUS_KM
from habjax.geodesy import bbox_around
from habjax.terrain.errors import TerrainError
from habjax.terrain.sources import DEM_SUFFIXES, DemSource, open_source

if TYPE_CHECKING:  # the jit-able grid (jax) loads only where a Terrain is built
    from habjax.terrain.grid import Terrain

__all__ = [
    "CACHE",
    "Dem",
    "TerrainSetting",
    "setting",
    "open_dem",
    "load_terrain",
    "bbox_around",
    "from_settings",
    "off_dem",
    "DEFAULT_RADIUS_KM",
    "DEFAULT_MAX_CELLS",
    "ENV_TERRAIN",
]

DEFAULT_MAX_CELLS = 16_000_000  # nodes held in memory (64 MB of float32)
ENV_TERRAIN = "HABJAX_TERRAIN"
ENV_FALLBACK = "HABJAX_TERRAIN_FALLBACK"
CACHE = "cache"  # --terrain cache: the tiles of habjax terrain fetch


@dataclass(frozen=True)
class TerrainSetting:
    """A configured ground, not yet read: the DEM ``path`` (a file, a directory of
    tiles or ``"cache"``; empty: the fallback alone) and the ``fallback`` grid outside
    it (a path, or None: 0 m). :func:`habjax.terrain.flight.resolve_terrain` cuts it to
    each flight's box; its ``repr`` is stable, so a batch fingerprints it."""

    path: str
    fallback: str | None = None

    def load(
        self,
        around: tuple[float, float] | None = None,
        radius_km: float = DEFAULT_RADIUS_KM,
        bbox: Sequence[float] | None = None,
    ) -> Terrain:
        """The Terrain over ``bbox``, else ``radius_km`` around ``around``, else the
        DEM's extent (the fallback, read whole: it is coarse)."""
        fb = load_fallback(self.fallback) if self.fallback else None
        if not self.path:
            assert fb is not None
            return fb
        return load_terrain(self.path, bbox, around=around, radius_km=radius_km, fallback=fb)


def setting(path: str | None = None, fallback: str | None = None) -> TerrainSetting | None:
    """The :class:`TerrainSetting` of ``path`` (else ``$HABJAX_TERRAIN``) and ``fallback``
    (else ``$HABJAX_TERRAIN_FALLBACK``); None when neither is configured (flat ground).
    A fallback without a DEM is the ground everywhere."""
    chosen = (path or os.environ.get(ENV_TERRAIN, "")).strip()
    fb = (fallback or os.environ.get(ENV_FALLBACK, "")).strip() or None
    return TerrainSetting(chosen, fb) if chosen or fb else None


def load_fallback(path: str | Path, outside_m: float = 0.0) -> Terrain:
    """The fallback grid at ``path``, whole (a forecast's ``orog``, a coarse DEM); its
    errors name the ``terrain_fallback`` input (``--terrain-fallback``)."""
    try:
        return load_terrain(path, outside_m=outside_m)
    except TerrainError as exc:
        raise TerrainError(exc.problem, field="terrain_fallback") from None


class Dem:
    """An index of DEM sources (finest first); heights are read only by :meth:`window`."""

    def __init__(self, sources: Sequence[DemSource], name: str, empty_ok: bool = False) -> None:
        if not sources and not empty_ok:
            raise TerrainError(f"{name}: no DEM files ({', '.join(DEM_SUFFIXES)})")
        self.sources = sorted(sources, key=lambda s: s.dlat_deg)
        self.name = name

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        if not self.sources:
            raise TerrainError(f"{self.name}: no DEM tiles, so no extent; give a box")
        b = np.array([s.bounds for s in self.sources])
        return (
            float(b[:, 0].min()),
            float(b[:, 1].min()),
            float(b[:, 2].max()),
            float(b[:, 3].max()),
        )

    def _hits(self, bbox: tuple[float, float, float, float]) -> list[DemSource]:
        return [s for s in self.sources if s.index_window(bbox) is not None]

    def window(
        self,
        bbox: tuple[float, float, float, float],
        max_cells: int = DEFAULT_MAX_CELLS,
        *,
        fallback: Terrain | None = None,
        outside_m: float = 0.0,
    ) -> Terrain:
        """The mosaic over ``bbox = (south, west, north, east)`` [deg] as a Terrain.

        The node grid is the finest intersecting source's (aligned to its nodes),
        decimated by an integer factor when it would exceed ``max_cells``. Each node
        takes the first (finest) source that covers it without a void, bilinear in that
        source (exact at coinciding nodes); nodes no source covers are voids, so the
        lookup uses ``fallback`` there. A box no source meets (a flight over the sea,
        outside every tile) is :func:`off_dem`: the fallback everywhere, flagged.
        """
        from habjax.terrain.grid import terrain_from_grid

        s, w, n, e = _check_bbox(bbox)
        hits = self._hits((s, w, n, e))
        if not hits:
            return off_dem(self.name, (s, w, n, e), fallback=fallback, outside_m=outside_m)
        ref = hits[0]
        d_lat, d_lon = ref.dlat_deg, ref.dlon_deg
        # Clip the box to what the sources cover, so a small DEM gives a small grid.
        cover = np.array([h.bounds for h in hits])
        s_c, n_c = max(s, cover[:, 0].min()), min(n, cover[:, 2].max())
        w_c, e_c = w, e
        if not any(h.global_lon for h in hits):
            w_c = max(w, _near(cover[:, 1], w).min())
            e_c = min(e, _near(cover[:, 3], w).max())
        n_lat = math.floor((n_c - s_c) / d_lat + 1e-9) + 2
        n_lon = math.floor((e_c - w_c) / d_lon + 1e-9) + 2
        stride = max(1, math.ceil(math.sqrt(n_lat * n_lon / max_cells)))
        step_lat, step_lon = d_lat * stride, d_lon * stride
        lat0 = ref.lat0_deg + math.floor((s_c - ref.lat0_deg) / step_lat + 1e-9) * step_lat
        lon0 = _near(np.array([ref.lon0_deg]), w_c)[0]
        lon0 = lon0 + math.floor((w_c - lon0) / step_lon + 1e-9) * step_lon
        lat = lat0 + step_lat * np.arange(math.floor((n_c - lat0) / step_lat + 1e-9) + 2)
        lon = lon0 + step_lon * np.arange(math.floor((e_c - lon0) / step_lon + 1e-9) + 2)
        # Keep the nodes some source covers (the extra node on each side may not be).
        eps_lat, eps_lon = 1e-6 * step_lat, 1e-6 * step_lon
        lat = lat[(lat >= cover[:, 0].min() - eps_lat) & (lat <= cover[:, 2].max() + eps_lat)]
        if not any(h.global_lon for h in hits):
            lon_w, lon_e = _near(cover[:, 1], w), _near(cover[:, 3], w)
            lon = lon[(lon >= lon_w.min() - eps_lon) & (lon <= lon_e.max() + eps_lon)]
        out = np.full((lat.size, lon.size), np.nan, np.float32)
        for src in hits:
            todo = np.isnan(out)
            if not todo.any():
                break
            sub = max(1, int(round(step_lat / src.dlat_deg)))
            win = src.read((lat[0], lon[0], lat[-1], lon[-1]), stride=sub)
            if win is None:
                continue
            vals = _resample(win, lat, lon)
            out[todo] = vals[todo]
        names = ", ".join(sorted({h.name for h in hits})[:3]) + ("..." if len(hits) > 3 else "")
        return terrain_from_grid(lat, lon, out, name=names, fallback=fallback, outside_m=outside_m)


def off_dem(
    name: str,
    bbox: tuple[float, float, float, float],
    *,
    fallback: Terrain | None = None,
    outside_m: float = 0.0,
) -> Terrain:
    """The ground of a box the DEM ``name`` has no data in: a 2x2 grid of voids over the
    box (at most 180 degrees of it in longitude), so every height is the ``fallback``'s
    (else ``outside_m`` [m]) and :meth:`~habjax.terrain.grid.Terrain.covers` is False
    everywhere: each landing is flagged ``outside_terrain`` as on a DEM's voids."""
    from habjax.terrain.grid import terrain_from_grid

    s, w, n, e = bbox
    void = np.full((2, 2), np.nan, np.float32)
    label = f"{name} (no DEM data in {s:.2f}..{n:.2f} N, {w:.2f}..{e:.2f} E)"
    lat, lon = np.array([s, n]), np.array([w, min(e, w + 180.0)])
    return terrain_from_grid(lat, lon, void, name=label, fallback=fallback, outside_m=outside_m)


def _near(lon: np.ndarray, ref: float) -> np.ndarray:
    """Longitudes shifted by 360 degrees to lie within 180 degrees of ``ref``."""
    return ref + ((np.asarray(lon, np.float64) - ref + 180.0) % 360.0) - 180.0


def _resample(win: tuple[np.ndarray, np.ndarray, np.ndarray], lat: np.ndarray, lon: np.ndarray):
    """Bilinear values of a source window at the target nodes (NaN outside it)."""
    slat, slon, h = win
    slon = _near(slon, float(lon[0]))
    y = (lat - slat[0]) / (slat[1] - slat[0]) if slat.size > 1 else np.zeros_like(lat)
    x = (lon - slon[0]) / (slon[1] - slon[0]) if slon.size > 1 else np.zeros_like(lon)
    # Snap targets within 1e-6 of a node onto it, so aligned grids copy exactly.
    y = np.where(np.abs(y - np.round(y)) < 1e-6, np.round(y), y)
    x = np.where(np.abs(x - np.round(x)) < 1e-6, np.round(x), x)
    oky = (y >= 0) & (y <= slat.size - 1)
    okx = (x >= 0) & (x <= slon.size - 1)
    i = np.clip(np.floor(y).astype(np.int64), 0, max(slat.size - 2, 0))
    j = np.clip(np.floor(x).astype(np.int64), 0, max(slon.size - 2, 0))
    fy = np.clip(y - i, 0.0, 1.0)[:, None].astype(np.float32)
    fx = np.clip(x - j, 0.0, 1.0)[None, :].astype(np.float32)
    i1 = np.minimum(i + 1, slat.size - 1)
    j1 = np.minimum(j + 1, slon.size - 1)
    h00, h01 = h[np.ix_(i, j)], h[np.ix_(i, j1)]
    h10, h11 = h[np.ix_(i1, j)], h[np.ix_(i1, j1)]
    # Weights of exactly 0 must not let a NaN neighbour through.
    top = np.where(fx == 0, h00, np.where(fx == 1, h01, (1 - fx) * h00 + fx * h01))
    bot = np.where(fx == 0, h10, np.where(fx == 1, h11, (1 - fx) * h10 + fx * h11))
    val = np.where(fy == 0, top, np.where(fy == 1, bot, (1 - fy) * top + fy * bot))
    val = np.where(oky[:, None] & okx[None, :], val, np.nan)
    return val.astype(np.float32)


def _check_bbox(bbox: Sequence[float]) -> tuple[float, float, float, float]:
    if len(bbox) != 4 or not all(math.isfinite(float(v)) for v in bbox):
        raise TerrainError("bbox: give four finite numbers south, west, north, east [deg]")
    s, w, n, e = (float(v) for v in bbox)
    if not (-90.0 <= s < n <= 90.0):
        raise TerrainError(f"bbox: south {s} and north {n} must satisfy -90 <= south < north <= 90")
    if not (-360.0 <= w <= 360.0 and -360.0 <= e <= 360.0):
        raise TerrainError(f"bbox: west {w} and east {e} must be within -360..360 degrees")
    if e <= w:
        e += 360.0
    if e - w > 360.0:
        raise TerrainError(f"bbox: spans {e - w} degrees of longitude (at most 360)")
    return s, w, n, e


def open_dem(path: str | Path, variable: str | None = None) -> Dem:
    """Index a DEM file or a directory of tiles (recursively), or ``"cache"``: the tiles
    of ``habjax terrain fetch`` (:mod:`habjax.terrain.fetch`). Reads no heights."""
    if str(path) == CACHE:
        from habjax.terrain.fetch import read_index, terrain_cache_dir

        p = terrain_cache_dir(create=False)
        if not any(p.glob("*.tif")):
            if p.is_dir() and read_index(p)["tiles"]:  # fetched, but all sea: 0 m, flagged
                return Dem([], f"{p} (sea tiles only)", empty_ok=True)
            raise TerrainError(
                f"cache: no terrain tiles in {p} yet; fetch them first with "
                "habjax terrain fetch --around LAT,LON (or --bbox S,W,N,E)"
            )
    else:
        p = Path(path).expanduser()
    if p.is_dir():
        files = sorted(
            f
            for f in p.rglob("*")
            if f.is_file() and f.suffix.lower() in DEM_SUFFIXES and not f.name.startswith(".")
        )
        return Dem([open_source(f, variable) for f in files], str(p))
    if not p.exists():
        raise TerrainError(f"{p}: no such file or directory")
    return Dem([open_source(p, variable)], str(p))


def load_terrain(
    path: str | Path | Dem,
    bbox: Sequence[float] | None = None,
    *,
    around: tuple[float, float] | None = None,
    radius_km: float = DEFAULT_RADIUS_KM,
    fallback: Terrain | str | Path | None = None,
    outside_m: float = 0.0,
    max_cells: int = DEFAULT_MAX_CELLS,
    variable: str | None = None,
) -> Terrain:
    """A :class:`Terrain` of the DEM at ``path`` over ``bbox`` (south, west, north, east
    [deg]), or over ``radius_km`` around ``around = (lat, lon)``, or, with neither, the
    DEM's whole extent (decimated to ``max_cells``).

    ``fallback``: the terrain outside the DEM and at its voids: a Terrain or a path (for
    example the forecast GRIB with GFS ``orog``, read whole: it is coarse); else the
    constant ``outside_m`` [m]. Raises :class:`TerrainError` naming the problem.
    """
    dem = path if isinstance(path, Dem) else open_dem(path, variable)
    if bbox is None and around is not None:
        bbox = bbox_around(around[0], around[1], radius_km)
    if bbox is None:  # the DEM's extent; a cache of sea tiles only has none: the globe
        bbox = dem.bounds if dem.sources else (-90.0, -180.0, 90.0, 180.0)
    if isinstance(fallback, str | Path):
        fallback = load_fallback(fallback, outside_m)
    return dem.window(tuple(bbox), max_cells, fallback=fallback, outside_m=outside_m)  # type: ignore[arg-type]


def from_settings(
    around: tuple[float, float] | None = None,
    radius_km: float = DEFAULT_RADIUS_KM,
    *,
    path: str | Path | None = None,
    fallback: str | Path | None = None,
) -> Terrain | None:
    """The terrain configured for this process: ``path`` if given, else the
    ``HABJAX_TERRAIN`` environment variable (a DEM file, directory or ``"cache"``), cut
    to the box around ``around`` if given. None when nothing is configured (flat
    ground). ``fallback``, else ``HABJAX_TERRAIN_FALLBACK``, may name a coarse grid (the
    forecast's ``orog``) to use outside the DEM."""
    chosen = setting(
        None if path is None else str(path), None if fallback is None else str(fallback)
    )
    return None if chosen is None else chosen.load(around, radius_km)
