"""Terrain and geography: the ground a balloon lands on, land or water, coastlines.

* :class:`Terrain` (``grid.py``): heights on a lat/lon grid, bilinear and jit-able; the
  engine's ground function (``Env.ground_fn``). ``terrain.height(lat, lon)`` is the plain
  host-side lookup (Tawhiri's Ruaumoko).
* :func:`load_terrain` / :func:`open_dem` (``load.py``, ``sources.py``): SRTM ``.hgt``
  (memory-mapped), GeoTIFF (rasterio), NetCDF/CF (ETOPO 2022, GEBCO, ERA5 geopotential)
  and GRIB surface heights (GFS ``orog``), mosaicked and cut to the flight's box;
  :func:`from_settings` reads ``HABJAX_TERRAIN``; ``"cache"`` names the fetched tiles.
* :mod:`habjax.terrain.fetch`: ``habjax terrain fetch``, Copernicus GLO-90 tiles into the
  user cache (resumable, verified, indexed).
"""

from __future__ import annotations

import importlib
from typing import Any

#: Each name's module, imported on first use (PEP 562): ``habjax.terrain.fetch`` and
#: ``habjax terrain --help`` do not import jax; only ``grid.py`` (the jit-able lookup)
#: does, and ``load.py`` imports it only where it builds a Terrain.
_WHERE = {
    "Terrain": "grid",
    "TerrainError": "errors",
    "terrain_from_grid": "grid",
    "DEFAULT_MAX_CELLS": "load",
    "DEFAULT_RADIUS_KM": "load",
    "ENV_TERRAIN": "load",
    "Dem": "load",
    "TerrainSetting": "load",
    "bbox_around": "load",
    "from_settings": "load",
    "load_terrain": "load",
    "open_dem": "load",
    "setting": "load",
    "hgt_name": "sources",
    "open_source": "sources",
}

__all__ = [
    "DEFAULT_MAX_CELLS",
    "DEFAULT_RADIUS_KM",
    "ENV_TERRAIN",
    "Dem",
    "Terrain",
    "TerrainError",
    "TerrainSetting",
    "bbox_around",
    "from_settings",
    "hgt_name",
    "load_terrain",
    "open_dem",
    "open_source",
    "setting",
    "terrain_from_grid",
]


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'habjax.terrain' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"habjax.terrain.{_WHERE[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
