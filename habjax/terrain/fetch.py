"""Download Copernicus GLO-90 DEM tiles into the user cache (``habjax terrain fetch``).

The source is the Copernicus DEM GLO-90 (3 arc-second, about 90 m) on the AWS Open
Data bucket ``copernicus-dem-90m`` (https://registry.opendata.aws/copernicus-dem/), whose
layout is::

    {base}/tileList.txt                          the names of every tile that exists
    {base}/{name}/{name}.tif                     one Cloud-Optimised GeoTIFF per tile
    name = Copernicus_DSM_COG_30_{N|S}{lat:02d}_00_{E|W}{lon:03d}_00_DEM

with ``base = https://copernicus-dem-90m.s3.amazonaws.com`` and ``(lat, lon)`` the
tile's south-west corner [integer deg]. Each tile is 1 x 1 degree: 1200 rows of 3" and,
by latitude band, 1200 columns (0-50 deg), 800 (50-60), 600 (60-70), 400 (70-80), 240
(80-85) or 120 (85-90); float32 metres above the EGM2008 geoid, EPSG:4326, pixel
centres on the 3" nodes from the north edge down and the west edge across (the
bucket's readme: the original tiles' shared south row and east column removed).
Ocean has no tile: the readme says to take height 0 there.

Every tile is downloaded by :func:`habjax.io.download.download` (the loop ``habjax winds
fetch`` uses too), with this source's own checks:

* **resumable**: bytes go to ``<name>.tif.part`` beside a ``.part.json`` recording the
  URL, size and ETag; an interrupted transfer continues with an HTTP ``Range`` request
  from the bytes already there (a changed remote file restarts it);
* **verified** before it is kept: its size is the server's ``Content-Length``; its MD5
  equals the S3 ETag when the ETag is one (a single-part upload's ETag is the object's
  MD5; a multipart ``...-N`` ETag is not, and is only compared as an identity); it
  opens as a GeoTIFF in EPSG:4326 with the tile's own grid (rows, columns, corner) and
  its whole band decodes, not all voids. A tile that fails is deleted and named;
* **atomic**: renamed into place, then recorded in ``index.json`` (rewritten through
  :func:`habjax.io.files.atomic_write` under a lock), so the index lists complete
  tiles only, even after a killed fetch; tiles absent from ``tileList.txt`` are
  recorded as ``sea`` (height 0 m, flagged as outside the DEM by every output).

Cache: ``<user cache>/terrain/`` (private, 0700), which ``--terrain
cache`` (:func:`habjax.terrain.load.open_dem`) reads. The base URL is a setting:
``base_url=``, else ``$HABJAX_TERRAIN_BASE_URL``, else the public bucket.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from habjax.io.download import DownloadError, Progress, byte_counter, download, get_text, head

__all__ = [
    "DEFAULT_BASE_URL",
    "ENV_BASE_URL",
    "SOURCE",
    "TerrainFetchError",
    "TileFetch",
    "base_url",
    "fetch_tiles",
    "read_index",
    "terrain_cache_dir",
    "tile_name",
    "tile_columns",
    "tile_url",
    "tiles_in_bbox",
]

DEFAULT_BASE_URL = "https://copernicus-dem-90m.s3.amazonaws.com"
ENV_BASE_URL = "HABJAX_TERRAIN_BASE_URL"
SOURCE = "copernicus-glo90"
TILE_LIST = "tileList.txt"
ROWS = 1200  # 3" rows per 1-degree tile
DEFAULT_MAX_TILES = 2000  # about 6 GB: a larger request must say so
_FORMAT = 1
_BANDS = ((50, 1200), (60, 800), (70, 600), (80, 400), (85, 240), (90, 120))
_NAME_RE = re.compile(r"^Copernicus_DSM_COG_30_([NS])(\d{2})_00_([EW])(\d{3})_00_DEM$")


class TerrainFetchError(DownloadError):
    """A tile that cannot be fetched or verified; the message names the URL and why."""


@dataclass
class TileFetch:
    """What :func:`fetch_tiles` did: tiles in the box, each ``tile`` (a path in the cache)
    or ``sea`` (the source has none there), and what was downloaded."""

    bbox: tuple[float, float, float, float]
    directory: Path
    tiles: dict[str, str] = field(default_factory=dict)  # name -> "tile" | "sea"
    downloaded: list[str] = field(default_factory=list)
    bytes_downloaded: int = 0

    @property
    def n_land(self) -> int:
        return sum(v == "tile" for v in self.tiles.values())

    @property
    def n_sea(self) -> int:
        return sum(v == "sea" for v in self.tiles.values())


def tile_name(lat_sw: int, lon_sw: int) -> str:
    """The GLO-90 tile name of the 1 x 1 degree tile with south-west corner (lat, lon)."""
    ns, ew = ("N" if lat_sw >= 0 else "S"), ("E" if lon_sw >= 0 else "W")
    return f"Copernicus_DSM_COG_30_{ns}{abs(lat_sw):02d}_00_{ew}{abs(lon_sw):03d}_00_DEM"


def tile_corner(name: str) -> tuple[int, int]:
    """``(lat_sw, lon_sw)`` [deg] of a tile name; ValueError if it is not one."""
    m = _NAME_RE.match(name)
    if m is None:
        raise ValueError(f"{name!r} is not a Copernicus GLO-90 tile name")
    lat = int(m.group(2)) * (1 if m.group(1) == "N" else -1)
    lon = int(m.group(4)) * (1 if m.group(3) == "E" else -1)
    return lat, lon


def tile_columns(lat_sw: int) -> int:
    """Columns of a GLO-90 tile whose southern edge is ``lat_sw`` [deg] (bucket readme)."""
    band = max(abs(lat_sw), abs(lat_sw + 1))  # the tile's most poleward edge
    for top, cols in _BANDS:
        if band <= top:
            return cols
    raise ValueError(f"latitude {lat_sw} is outside -90..89")


def tile_url(base: str, name: str) -> str:
    return f"{base.rstrip('/')}/{name}/{name}.tif"


def base_url(url: str | None = None) -> str:
    """The source's base URL: ``url``, else ``$HABJAX_TERRAIN_BASE_URL``, else public."""
    return (url or os.environ.get(ENV_BASE_URL, "").strip() or DEFAULT_BASE_URL).rstrip("/")


def tiles_in_bbox(bbox: Sequence[float]) -> list[tuple[int, int]]:
    """South-west corners [deg] of the 1-degree tiles meeting ``(south, west, north,
    east)`` [deg] (``east`` may pass 180; longitudes wrap), south to north, west to east."""
    from habjax.terrain.load import _check_bbox

    s, w, n, e = _check_bbox(bbox)
    lats = range(math.floor(s), min(math.ceil(n), 90))
    i0, i1 = math.floor(w), math.ceil(e)
    lons = list(dict.fromkeys(((j + 180) % 360) - 180 for j in range(i0, max(i1, i0 + 1))))
    return [(la, lo) for la in lats for lo in lons]


def terrain_cache_dir(create: bool = True) -> Path:
    """``<user cache>/terrain``, private to the user (0700, not a symlink, not writable
    by others: the tiles and the index are trusted when read)."""
    from habjax.cache import user_cache_dir
    from habjax.io.files import private_cache_dir

    if not create:
        return user_cache_dir("terrain", create=False)
    path = private_cache_dir("terrain")
    if path is None:
        raise TerrainFetchError(
            f"{user_cache_dir(create=False) / 'terrain'}: cannot be made private to this "
            "user (a symlink, another owner, or writable by others); set HABJAX_CACHE_DIR"
        )
    return path


# --- the index ---------------------------------------------------------------------------


def read_index(root: Path | None = None) -> dict[str, Any]:
    """``{"format": 1, "source": ..., "tiles": {name: record}}``; a ``tile`` record
    whose file is gone is left out (``sea`` records have no file)."""
    root = terrain_cache_dir() if root is None else root
    try:
        data = json.loads((root / "index.json").read_text())
    except FileNotFoundError:
        return {"format": _FORMAT, "source": SOURCE, "tiles": {}}
    except (OSError, ValueError) as exc:
        raise TerrainFetchError(f"{root / 'index.json'}: unreadable index ({exc})") from None
    tiles = {
        k: v
        for k, v in data.get("tiles", {}).items()
        if v.get("status") == "sea" or (root / v.get("file", "")).is_file()
    }
    return {"format": _FORMAT, "source": SOURCE, "tiles": tiles}


def _record(root: Path, records: dict[str, dict[str, Any]]) -> None:
    from habjax.io.files import atomic_write, index_lock

    with index_lock(root):
        index = read_index(root)
        index["tiles"].update(records)
        text = json.dumps(index, indent=1, sort_keys=True)
        atomic_write(root / "index.json", text, field="index")


# --- one tile ----------------------------------------------------------------------------


def _md5(path: Path) -> str:
    h = hashlib.md5(usedforsecurity=False)
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def verify_tile(path: Path, name: str, size: int | None = None, etag: str | None = None) -> str:
    """Check a downloaded tile (see the module docstring); returns its MD5 hex digest.
    Raises :class:`TerrainFetchError` saying what is wrong."""
    import numpy as np

    got = path.stat().st_size
    if size is not None and got != size:
        raise TerrainFetchError(f"size {got} bytes, the server said {size}")
    md5 = _md5(path)
    if etag and re.fullmatch(r"[0-9a-fA-F]{32}", etag) and md5 != etag.lower():
        raise TerrainFetchError(f"MD5 {md5} differs from the server's ETag {etag}")
    lat, lon = tile_corner(name)
    cols = tile_columns(lat)
    import rasterio

    try:
        with rasterio.open(path) as ds:
            crs, shape, t = ds.crs, (ds.height, ds.width), ds.transform
            band = ds.read(1, masked=True)
    except Exception as exc:  # rasterio's own error family, or a truncated block
        raise TerrainFetchError(f"does not decode as a GeoTIFF ({exc})") from None
    if crs is None or crs.to_epsg() != 4326:
        raise TerrainFetchError(f"CRS {crs}, expected EPSG:4326")
    if shape != (ROWS, cols):
        raise TerrainFetchError(f"{shape[0]} x {shape[1]} pixels, expected {ROWS} x {cols}")
    dlon, dlat = 1.0 / cols, 1.0 / ROWS
    want = (lon - 0.5 * dlon, lat + 1 + 0.5 * dlat)
    if not (
        math.isclose(t.a, dlon, rel_tol=1e-6)
        and math.isclose(-t.e, dlat, rel_tol=1e-6)
        and abs(t.c - want[0]) < 1e-6
        and abs(t.f - want[1]) < 1e-6
    ):
        raise TerrainFetchError(f"its grid {tuple(t)[:6]} is not tile {name}'s")
    filled = np.ma.filled(band.astype(np.float32), np.nan)
    if not np.isfinite(filled).any():
        raise TerrainFetchError("every pixel is a void")
    return md5


def _fetch_tile(
    name: str,
    url: str,
    dest: Path,
    remote: tuple[int, str | None],
    timeout_s: float,
    retries: int,
    advance: Callable[[int], None],
) -> tuple[int, dict[str, Any]]:
    """Download (:func:`habjax.io.download.download`: resumed, renamed into place) and
    verify (:func:`verify_tile`) one tile of ``remote = (size, etag)``; returns the bytes
    read and its index record."""
    size, etag = remote
    got, md5 = download(
        url,
        dest,
        [[0, size - 1]],
        lambda part: verify_tile(part, name, size, etag),
        identity={"size": size, "etag": etag},
        timeout_s=timeout_s,
        retries=retries,
        advance=advance,
        error=TerrainFetchError,
    )
    lat, lon = tile_corner(name)
    return got, {
        "status": "tile",
        "file": dest.name,
        "url": url,
        "size": size,
        "md5": md5,
        "etag": etag,
        "bounds": [lat, lon, lat + 1, lon + 1],
        "fetched": f"{datetime.now(UTC):%Y-%m-%dT%H:%M:%S}Z",
    }


def _tile_list(base: str, root: Path, timeout_s: float) -> set[str]:
    """The names in the source's ``tileList.txt`` (kept beside the index)."""
    from habjax.io.files import atomic_write

    url = f"{base}/{TILE_LIST}"
    text = get_text(url, timeout_s, error=TerrainFetchError)
    if text is None:
        raise TerrainFetchError(f"{url}: not found (is the base URL a GLO-90 mirror?)")
    names = {ln.strip().removesuffix(".tif") for ln in text.splitlines() if ln.strip()}
    names = {n.rsplit("/", 1)[-1] for n in names}
    if not any(_NAME_RE.match(n) for n in names):
        raise TerrainFetchError(f"{url}: lists no Copernicus GLO-90 tile names")
    atomic_write(root / TILE_LIST, text, field="index")
    return names


def fetch_tiles(
    bbox: Sequence[float],
    *,
    base: str | None = None,
    root: Path | None = None,
    retries: int = 3,
    timeout_s: float = 60.0,
    max_tiles: int = DEFAULT_MAX_TILES,
    progress: Progress | None = None,
) -> TileFetch:
    """Fetch every GLO-90 tile meeting ``bbox = (south, west, north, east)`` [deg] into
    the cache (``root``, default :func:`terrain_cache_dir`). Tiles already in the index
    are not fetched again; tiles the source lists as absent are recorded as ``sea``.
    Raises :class:`TerrainFetchError` for network and verification failures (after
    ``retries`` resumed attempts), ValueError for a bad box. ``progress(done, total)``
    [bytes] is called as the tiles' bytes arrive."""
    corners = tiles_in_bbox(bbox)
    if len(corners) > max_tiles:
        raise ValueError(
            f"bbox: {len(corners)} tiles, more than the allowed {max_tiles} "
            "(raise --max-tiles to fetch them)"
        )
    root = terrain_cache_dir() if root is None else root
    src = base_url(base)
    from habjax.terrain.load import _check_bbox

    result = TileFetch(tuple(_check_bbox(bbox)), root)  # type: ignore[arg-type]
    index = read_index(root)["tiles"]
    names = [tile_name(la, lo) for la, lo in corners]
    for n in names:
        if n in index:
            result.tiles[n] = index[n]["status"]
        elif (root / f"{n}.tif").is_file():
            # Placed (verified) by a run killed before it updated the index.
            try:
                md5 = verify_tile(root / f"{n}.tif", n)
            except TerrainFetchError:
                (root / f"{n}.tif").unlink()
                continue
            la, lo = tile_corner(n)
            rec: dict[str, Any] = {"status": "tile", "file": f"{n}.tif", "md5": md5}
            rec["url"] = tile_url(src, n)
            rec |= {"size": (root / f"{n}.tif").stat().st_size, "bounds": [la, lo, la + 1, lo + 1]}
            _record(root, {n: rec})
            result.tiles[n] = "tile"
    todo = [n for n in names if n not in result.tiles]
    if not todo:
        return result
    listed = _tile_list(src, root, timeout_s)
    sea = {n: {"status": "sea", "height_m": 0.0} for n in todo if n not in listed}
    if sea:
        _record(root, sea)
        result.tiles |= {n: "sea" for n in sea}
    todo = [n for n in todo if n in listed]
    heads = {}
    for n in todo:
        info = head(tile_url(src, n), timeout_s, error=TerrainFetchError, missing_ok=True)
        if info is None:
            raise TerrainFetchError(
                f"{tile_url(src, n)}: listed in {TILE_LIST} but not on the server"
            )
        heads[n] = info
    advance = byte_counter(progress, sum(size for size, _ in heads.values()))
    for n in todo:
        got, rec = _fetch_tile(
            n, tile_url(src, n), root / f"{n}.tif", heads[n], timeout_s, retries, advance
        )
        _record(root, {n: rec})
        result.tiles[n] = "tile"
        result.downloaded.append(n)
        result.bytes_downloaded += got
    return result
