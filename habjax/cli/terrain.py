"""``habjax terrain ...``: fetch DEM tiles into the user cache and list what is there.

Its own parser, so that ``habjax terrain fetch`` never imports jax::

    habjax terrain fetch --around 39.74,-104.99 --radius-km 300   # around a launch
    habjax terrain fetch --bbox 36,-85,37,-83                     # south,west,north,east
    habjax terrain list
    habjax predict ... --terrain cache                            # land on the tiles

Tiles: Copernicus GLO-90 from its public bucket (:mod:`habjax.terrain.fetch`); the base
URL is ``--base-url``, else ``$HABJAX_TERRAIN_BASE_URL``, else the public source.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence

from habjax.cli.cache_commands import EXIT_USAGE, add_cache_dir, add_fetch_flags, floats, run
from habjax.cli.progress import progress_bar, show_progress

__all__ = ["EXIT_USAGE", "build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    from habjax.catalogue import TERRAIN_RADIUS_KM as DEFAULT_RADIUS_KM  # no jax for --help
    from habjax.terrain.fetch import DEFAULT_BASE_URL, DEFAULT_MAX_TILES, ENV_BASE_URL

    p = argparse.ArgumentParser(prog="habjax terrain", description="DEM tiles in the cache")
    sub = p.add_subparsers(dest="action", required=True)
    f = sub.add_parser(
        "fetch",
        help="download Copernicus GLO-90 tiles of a region (resumable, verified)",
        description="Download the Copernicus GLO-90 DEM tiles (3 arc-second, 1x1 degree "
        "COG GeoTIFFs) covering a region into the user cache; --terrain cache lands on "
        "them. Ocean has no tile (recorded as sea level, 0 m).",
    )
    g = f.add_mutually_exclusive_group(required=True)
    g.add_argument("--bbox", metavar="S,W,N,E", help="south,west,north,east [deg]")
    g.add_argument("--around", metavar="LAT,LON", help="centre [deg] of a --radius-km box")
    f.add_argument(
        "--radius-km",
        type=float,
        default=DEFAULT_RADIUS_KM,
        help=f"box half-size around --around [km] (default {DEFAULT_RADIUS_KM:g}: the "
        "box a prediction cuts around its launch)",
    )
    f.add_argument(
        "--base-url",
        help=f"tile server root (default ${ENV_BASE_URL}, else {DEFAULT_BASE_URL})",
    )
    add_fetch_flags(f, "tile")
    f.add_argument(
        "--max-tiles",
        type=int,
        default=DEFAULT_MAX_TILES,
        help=f"refuse a region of more tiles (default {DEFAULT_MAX_TILES}, about 3 MB each)",
    )
    ls = sub.add_parser("list", help="list the cached tiles")
    add_cache_dir(ls, detail=False)
    ls.add_argument("--json", action="store_true")
    return p


def _fetch(args: argparse.Namespace) -> int:
    from habjax.geodesy import bbox_around
    from habjax.terrain.fetch import fetch_tiles

    for name, v, lo, hi in (
        ("--retries", args.retries, 0, 100),
        ("--max-tiles", args.max_tiles, 1, 10**6),
    ):
        if not lo <= v <= hi:
            raise ValueError(f"{name}: {v} is outside the allowed range {lo} to {hi}")
    if not 0.1 <= args.timeout <= 3600:
        raise ValueError(f"--timeout: {args.timeout} is outside the allowed range 0.1 to 3600 s")
    if args.bbox:
        bbox = tuple(floats(args.bbox, 4, "--bbox"))
    else:
        lat, lon = floats(args.around, 2, "--around")
        try:
            bbox = bbox_around(lat, lon, args.radius_km)
        except ValueError as exc:
            raise ValueError(f"--around/--radius-km: {exc}") from None
    with progress_bar(show_progress(args), "GLO-90 tiles", "bytes", lazy=True) as bar:
        res = fetch_tiles(
            bbox,
            base=args.base_url,
            retries=args.retries,
            timeout_s=args.timeout,
            max_tiles=args.max_tiles,
            progress=bar,
        )
    summary = {
        "bbox": list(res.bbox),
        "directory": str(res.directory),
        "tiles": res.n_land,
        "sea_tiles": res.n_sea,
        "downloaded": res.downloaded,
        "bytes_downloaded": res.bytes_downloaded,
    }
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        s, w, n, e = res.bbox
        print(
            f"GLO-90 {s:.2f}..{n:.2f} N, {w:.2f}..{e:.2f} E: {res.n_land} tiles "
            f"({len(res.downloaded)} downloaded, {res.bytes_downloaded / 1e6:.1f} MB), "
            f"{res.n_sea} sea (no tile: 0 m) in {res.directory}; use --terrain cache"
        )
    return 0


def _list(args: argparse.Namespace) -> int:
    from habjax.terrain.fetch import read_index, terrain_cache_dir

    root = terrain_cache_dir(create=False)
    tiles = read_index(root)["tiles"] if root.is_dir() else {}
    rows = [{"name": k, **v} for k, v in sorted(tiles.items())]
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    land = [r for r in rows if r["status"] == "tile"]
    size = sum(r.get("size", 0) for r in land)
    print(f"{root}: {len(land)} tiles ({size / 1e6:.1f} MB), {len(rows) - len(land)} sea")
    for r in land:
        s, w, n, e = r["bounds"]
        print(f"  {r['name']}  {s}..{n} N, {w}..{e} E  {r['size'] / 1e6:.2f} MB")
    return 0


def main(argv: Sequence[str]) -> int:
    """Run ``habjax terrain ARGS``; exit status 0, 2 (bad input or a failed fetch), 130."""
    return run("habjax terrain", build_parser(), argv, {"fetch": _fetch, "list": _list})
