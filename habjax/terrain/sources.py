"""DEM readers: each file stays on disk and gives up only the window a flight needs.

A source knows its node grid (``bounds``, ``dlat_deg``, ``dlon_deg``) and reads a window
of it, optionally every ``stride``-th node, as ``(lat_nodes, lon_nodes, heights_m)``:

* SRTM ``.hgt`` tiles (1" 3601x3601 or 3" 1201x1201 big-endian int16, voids -32768,
  named ``N36W085.hgt`` for the tile whose south-west node is 36 N 85 W): an
  ``np.memmap``, so a read touches only the window's pages.
* GeoTIFF (Copernicus GLO-30/90, SRTM GeoTIFFs, any geographic-CRS raster) through
  rasterio: windowed reads with its own decimation.
* NetCDF/CF grids (ETOPO 2022 ``z``, GEBCO ``elevation``, GMT/GDAL ``Band1``, ERA5
  surface geopotential ``z`` in m^2/s^2) through xarray, lazily sliced.
* The forecast's own surface: GFS ``orog`` [m] or ERA5 ``z`` [m^2/s^2] in GRIB through
  cfgrib (a coarse, global fallback).
"""

from __future__ import annotations

import abc
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from habjax.io.files import excerpt
from habjax.terrain.errors import TerrainError

__all__ = [
    "DemSource",
    "HgtTile",
    "RasterSource",
    "GridFileSource",
    "open_source",
    "hgt_name",
    "DEM_SUFFIXES",
]

Window = tuple[np.ndarray, np.ndarray, np.ndarray]
DEM_SUFFIXES = (".hgt", ".tif", ".tiff", ".nc", ".nc4", ".grb", ".grib", ".grib2", ".grb2")
_HGT_RE = re.compile(r"^([NS])(\d{2})([EW])(\d{3})", re.IGNORECASE)
_HGT_VOID = -32768


def hgt_name(lat_sw: int, lon_sw: int) -> str:
    """SRTM tile name of the 1x1 degree tile with south-west corner (lat, lon) [deg]."""
    ns = "N" if lat_sw >= 0 else "S"
    ew = "E" if lon_sw >= 0 else "W"
    return f"{ns}{abs(lat_sw):02d}{ew}{abs(lon_sw):03d}.hgt"


class DemSource(abc.ABC):
    """A lazily read node grid. Subclasses set the grid and implement ``_read``."""

    name: str
    lat0_deg: float  # southern-most node
    lon0_deg: float  # western-most node
    dlat_deg: float
    dlon_deg: float
    n_lat: int
    n_lon: int
    global_lon: bool = False

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(south, west, north, east)`` of the nodes [deg]."""
        return (
            self.lat0_deg,
            self.lon0_deg,
            self.lat0_deg + (self.n_lat - 1) * self.dlat_deg,
            self.lon0_deg + (self.n_lon - 1) * self.dlon_deg,
        )

    def index_window(self, bbox: tuple[float, float, float, float]) -> tuple[slice, slice] | None:
        """Row/column node ranges (south-to-north, west-to-east) covering ``bbox`` with
        one node to spare, or None if it misses the grid."""
        s, w, n, e = bbox
        i0 = math.floor((s - self.lat0_deg) / self.dlat_deg + 1e-9) - 1
        i1 = math.ceil((n - self.lat0_deg) / self.dlat_deg - 1e-9) + 2
        i0, i1 = max(i0, 0), min(i1, self.n_lat)
        if self.global_lon:
            j0 = math.floor(((w - self.lon0_deg) % 360.0) / self.dlon_deg) - 1
            width = math.ceil((e - w) / self.dlon_deg) + 3
            j0, j1 = j0, j0 + min(width, self.n_lon + 1)
        else:
            lon = w if w >= self.lon0_deg - 180.0 else w + 360.0
            j0 = math.floor((lon - self.lon0_deg) / self.dlon_deg + 1e-9) - 1
            j1 = math.ceil((lon + (e - w) - self.lon0_deg) / self.dlon_deg - 1e-9) + 2
            j0, j1 = max(j0, 0), min(j1, self.n_lon)
        if i1 - i0 < 2 or j1 - j0 < 2:
            return None
        return slice(i0, i1), slice(j0, j1)

    def read(self, bbox: tuple[float, float, float, float], stride: int = 1) -> Window | None:
        """Nodes (ascending lat, ascending lon, may pass 180 E) and heights [m] (NaN for
        voids) covering ``bbox``, every ``stride``-th node; None if it misses."""
        win = self.index_window(bbox)
        if win is None:
            return None
        rows, cols = win
        try:
            h = np.asarray(self._read(rows, cols, stride), np.float32)
        except (OSError, ValueError, RuntimeError) as err:  # a damaged file's data
            if isinstance(err, TerrainError):
                raise
            raise TerrainError(
                f"{getattr(self, 'path', self.name)}: cannot read its heights "
                f"({excerpt(err, 120)}); is the file truncated or corrupt?"
            ) from err
        lat = self.lat0_deg + self.dlat_deg * np.arange(rows.start, rows.stop, stride)
        lon = self.lon0_deg + self.dlon_deg * np.arange(cols.start, cols.stop, stride)
        return lat, lon, h

    @abc.abstractmethod
    def _read(self, rows: slice, cols: slice, stride: int) -> np.ndarray:
        """Heights [m] of the node window ``rows`` x ``cols``, every ``stride``-th node."""


class HgtTile(DemSource):
    """An SRTM ``.hgt`` tile, memory-mapped (never read whole)."""

    def __init__(self, path: str | Path) -> None:
        p = Path(path)
        m = _HGT_RE.match(p.name)
        if m is None:
            raise TerrainError(f"{p}: an .hgt tile must be named like N36W085.hgt")
        lat = int(m.group(2)) * (1 if m.group(1).upper() == "N" else -1)
        lon = int(m.group(4)) * (1 if m.group(3).upper() == "E" else -1)
        size = p.stat().st_size
        side = int(round(math.sqrt(size / 2)))
        if side * side * 2 != size or side not in (1201, 3601):
            raise TerrainError(
                f'{p}: {size} bytes is neither a 3" (1201x1201) nor a 1" (3601x3601) tile'
            )
        self.path = p
        self.name = f"SRTM {p.name}"
        self.n_lat = self.n_lon = side
        self.dlat_deg = self.dlon_deg = 1.0 / (side - 1)
        self.lat0_deg, self.lon0_deg = float(lat), float(lon)
        self._mm = np.memmap(p, dtype=">i2", mode="r", shape=(side, side))

    def _read(self, rows: slice, cols: slice, stride: int) -> np.ndarray:
        n = self.n_lat
        # The file's rows run north to south: row r holds latitude index n - 1 - r.
        block = self._mm[n - rows.stop : n - rows.start, cols.start : cols.stop]
        block = np.asarray(block[::-1][::stride, ::stride], np.float32)
        block[block == _HGT_VOID] = np.nan
        return block


class RasterSource(DemSource):
    """A GeoTIFF (or any raster rasterio opens) in a geographic CRS, read by window."""

    def __init__(self, path: str | Path) -> None:
        import rasterio

        p = Path(path)
        try:
            ds = rasterio.open(p)
        except Exception as err:  # rasterio raises its own RasterioIOError family
            raise TerrainError(f"{p}: cannot open as a raster ({err})") from err
        if ds.crs is not None and not ds.crs.is_geographic:
            ds.close()
            raise TerrainError(
                f"{p}: CRS {ds.crs} is projected; reproject it to EPSG:4326"
                " (e.g. gdalwarp -t_srs EPSG:4326)"
            )
        t = ds.transform
        if abs(t.b) > 1e-12 or abs(t.d) > 1e-12:
            ds.close()
            raise TerrainError(f"{p}: rotated rasters are not supported")
        self.path, self._ds = p, ds
        self.name = f"DEM {p.name}"
        self.n_lat, self.n_lon = ds.height, ds.width
        self.dlon_deg, self.dlat_deg = float(t.a), abs(float(t.e))
        self._north_up = t.e < 0
        # Pixel centres (GDAL's default is area; AREA_OR_POINT=Point shifts nothing here
        # because GDAL already reports the transform of the pixel corner).
        top = float(t.f) + 0.5 * float(t.e)
        self.lon0_deg = float(t.c) + 0.5 * float(t.a)
        self.lat0_deg = top + (self.n_lat - 1) * float(t.e) if self._north_up else top
        self._nodata = ds.nodata

    def _read(self, rows: slice, cols: slice, stride: int) -> np.ndarray:
        from rasterio.windows import Window as RWindow

        n = self.n_lat
        r0 = n - rows.stop if self._north_up else rows.start
        height, width = rows.stop - rows.start, cols.stop - cols.start
        # Every stride-th node exactly (rasterio's own decimation resamples): read strips
        # of whole rows, at most about 4 M pixels each, and keep the wanted rows.
        keep = np.arange(0, height, stride)
        if self._north_up:
            keep = height - 1 - keep[::-1]  # file rows of the ascending nodes, north first
        per = max(1, 4_000_000 // max(width, 1))
        parts = []
        for k0 in range(0, keep.size, max(1, per // stride)):
            ks = keep[k0 : k0 + max(1, per // stride)]
            w = RWindow(cols.start, r0 + int(ks[0]), width, int(ks[-1] - ks[0]) + 1)
            a = self._ds.read(1, window=w, masked=True)
            parts.append(np.ma.filled(a.astype(np.float32), np.nan)[ks - ks[0], ::stride])
        block = np.concatenate(parts, axis=0)
        return block[::-1] if self._north_up else block


_ELEV_NAMES = ("z", "elevation", "height", "topo", "orog", "band1", "hgt", "altitude", "dem")
_LAT_NAMES = ("lat", "latitude", "y", "nav_lat")
_LON_NAMES = ("lon", "longitude", "x", "nav_lon")


def _pick(names: Any, wanted: tuple[str, ...]) -> str | None:
    lower = {str(k).lower(): str(k) for k in names}
    for w in wanted:
        if w in lower:
            return lower[w]
    return None


class GridFileSource(DemSource):
    """A NetCDF/CF grid (ETOPO 2022, GEBCO, ERA5 geopotential) or a GRIB surface height
    (GFS ``orog``, ERA5 ``z``), opened lazily with xarray."""

    def __init__(self, path: str | Path, variable: str | None = None) -> None:
        import xarray as xr

        p = Path(path)
        is_grib = p.suffix.lower() in (".grb", ".grib", ".grib2", ".grb2")
        if not is_grib and p.exists():
            with open(p, "rb") as fh:
                is_grib = fh.read(4) == b"GRIB"
        try:
            if is_grib:
                from habjax.winds.gridded import _grib_index_path, check_grib_file

                check_grib_file(p)
                keys = {"typeOfLevel": "surface"}
                ds = xr.open_dataset(
                    p,
                    engine="cfgrib",
                    backend_kwargs={"filter_by_keys": keys, "indexpath": _grib_index_path(p)},
                )
            else:
                ds = xr.open_dataset(p)
        except Exception as err:  # the backends raise anything from OSError to KeyError
            raise TerrainError(f"{p}: cannot open as a NetCDF or GRIB grid ({err})") from err
        var = variable or _pick(ds.data_vars, _ELEV_NAMES)
        if var is None or var not in ds:
            raise TerrainError(
                f"{p}: no height variable (looked for {', '.join(_ELEV_NAMES)});"
                f" variables: {', '.join(map(str, ds.data_vars))}"
            )
        da = ds[var].squeeze(drop=True)
        lat_name = _pick(da.dims, _LAT_NAMES)
        lon_name = _pick(da.dims, _LON_NAMES)
        if da.ndim != 2 or lat_name is None or lon_name is None:
            raise TerrainError(f"{p}: {var} must be a 2-D lat/lon grid, has dims {da.dims}")
        da = da.transpose(lat_name, lon_name)
        lat = np.asarray(da[lat_name].values, np.float64)
        lon = np.asarray(da[lon_name].values, np.float64)
        units = str(da.attrs.get("units", "")).replace(" ", "").lower()
        geopotential = "s**-2" in units or "s-2" in units or "s^-2" in units
        from habjax.atmosphere import G0_M_S2

        self.scale = 1.0 / G0_M_S2 if geopotential else 1.0
        self._flip_lat = lat[0] > lat[-1]
        self._flip_lon = lon[0] > lon[-1]
        lat = lat[::-1] if self._flip_lat else lat
        lon = lon[::-1] if self._flip_lon else lon
        if lat.size < 2 or lon.size < 2:
            raise TerrainError(f"{p}: {var} needs at least 2x2 nodes")
        self.path, self._da, self._ds = p, da, ds
        kind = {"orog": "orog", "z": "surface geopotential" if geopotential else "z"}
        self.name = f"{'forecast' if is_grib else 'DEM'} {kind.get(var, var)} {p.name}"
        self.n_lat, self.n_lon = lat.size, lon.size
        self.dlat_deg = float((lat[-1] - lat[0]) / (lat.size - 1))
        self.dlon_deg = float((lon[-1] - lon[0]) / (lon.size - 1))
        for axis, c, d in (("latitude", lat, self.dlat_deg), ("longitude", lon, self.dlon_deg)):
            if not np.allclose(np.diff(c), d, rtol=1e-3, atol=1e-9):
                raise TerrainError(f"{p}: {axis} is not uniformly spaced")
        self.lat0_deg = float(lat[0])
        self.lon0_deg = float(((lon[0] + 180.0) % 360.0) - 180.0)
        self.global_lon = abs(self.dlon_deg * self.n_lon - 360.0) < 1e-3
        self._fill = da.attrs.get("_FillValue", da.encoding.get("_FillValue"))

    def _read(self, rows: slice, cols: slice, stride: int) -> np.ndarray:
        n, m = self.n_lat, self.n_lon
        f0, f1 = (n - rows.stop, n - rows.start) if self._flip_lat else (rows.start, rows.stop)
        c = np.arange(cols.start, cols.stop) % m  # ascending-longitude nodes (may wrap)
        fc = m - 1 - c if self._flip_lon else c
        c0, c1 = int(fc.min()), int(fc.max()) + 1
        if c1 - c0 > c.size:  # wraps past the grid's end: read the whole rows
            c0, c1 = 0, m
        dims = self._da.dims
        block = np.asarray(self._da.isel({dims[0]: slice(f0, f1), dims[1]: slice(c0, c1)}))
        block = block[:, fc - c0]
        if self._flip_lat:
            block = block[::-1]
        block = block[::stride, ::stride].astype(np.float32)
        if self._fill is not None and np.isfinite(float(self._fill)):
            block[block == np.float32(self._fill)] = np.nan
        return block * np.float32(self.scale)


def open_source(path: str | Path, variable: str | None = None) -> DemSource:
    """The reader for one DEM file, by its suffix (or its first bytes)."""
    p = Path(path)
    if not p.is_file():
        raise TerrainError(f"{p}: no such file")
    suffix = p.suffix.lower()
    if suffix == ".hgt":
        return HgtTile(p)
    if suffix in (".tif", ".tiff"):
        return RasterSource(p)
    return GridFileSource(p, variable)
