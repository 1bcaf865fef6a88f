"""``habjax winds ...``: fetch forecasts into the user cache and list what is there.

Its own argument parser (:func:`habjax.cli.main` hands ``habjax winds ARGS`` over
unparsed), kept apart from the prediction CLI so that ``habjax winds fetch`` never
imports jax::

    habjax winds fetch --model gfs-0p25 --cycle latest --hours 0-24
    habjax winds fetch --model gefs --members 0-30 --hours 0-12/3 --cycle 2026-12-16T00
    habjax winds fetch --model ecmwf-ifs --hours 0-12 --around 52.2,0.1 --radius-km 400
    habjax winds list
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from typing import Any

from habjax.cli.cache_commands import EXIT_USAGE, add_cache_dir, add_fetch_flags, floats, run
from habjax.cli.progress import progress_bar, show_progress
from habjax.geodesy import box_around
from habjax.winds.sources import MODELS

__all__ = ["ALIASES", "EXIT_USAGE", "build_parser", "main", "parse_hours"]

ALIASES = {"gfs": "gfs-0p25", "ecmwf": "ecmwf-ifs", "aifs": "ecmwf-aifs"}


def parse_hours(text: str, step_h: int = 3) -> list[int]:
    """``"0-24"`` (every ``step_h``), ``"0-24/6"``, ``"0,3,6"`` or mixes -> sorted hours."""
    out: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        step = step_h
        if "/" in part:
            part, s = part.split("/", 1)
            step = int(s)
        if "-" in part:
            a, b = (int(x) for x in part.split("-", 1))
            if b < a or step <= 0:
                raise ValueError(f"hours: bad range {part!r}")
            out.update(range(a, b + 1, step))
        else:
            out.add(int(part))
    if not out:
        raise ValueError(f"hours: no forecast hour in {text!r}")
    return sorted(out)


def _model(name: str) -> str:
    name = ALIASES.get(name, name)
    if name not in MODELS:
        raise argparse.ArgumentTypeError(
            f"unknown model {name!r}; allowed: {', '.join([*MODELS, *ALIASES])}"
        )
    return name


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="habjax winds", description="forecast winds in the cache")
    sub = p.add_subparsers(dest="action", required=True)
    f = sub.add_parser(
        "fetch",
        help="download a forecast cycle (only the fields the predictor needs)",
        description="Download gh, t, u, v on pressure levels and the surface height of a "
        "forecast cycle by byte ranges of the provider's index, into the user cache.",
    )
    f.add_argument(
        "--model",
        type=_model,
        default="gfs-0p25",
        help=f"one of {', '.join(MODELS)} (aliases: gfs, ecmwf, aifs); default gfs-0p25",
    )
    f.add_argument("--cycle", default="latest", help="latest (default) or YYYY-MM-DDTHH (UTC)")
    f.add_argument(
        "--hours", default="0-24", help="forecast hours: 0-24, 0-48/6 or 0,3,6 (default 0-24)"
    )
    f.add_argument("--members", help="GEFS members: 0 (control) to 30, e.g. 0-30 or 0,1,2")
    f.add_argument("--min-pressure-hpa", type=float, default=1.0, help="top level [hPa]")
    g = f.add_argument_group(
        "region (only the box is stored, cropped at download; its wind grid is prepared)"
    )
    g.add_argument("--bbox", help="LAT_MIN,LAT_MAX,LON_WEST,LON_EAST [deg]")
    g.add_argument("--around", metavar="LAT,LON", help="centre [deg] of a --radius-km box")
    g.add_argument("--radius-km", type=float, default=500.0, help="box half-size (default 500)")
    f.add_argument(
        "--base-url",
        help="server root (default: the public source; env "
        "HABJAX_GFS_BASE_URL / HABJAX_GEFS_BASE_URL / HABJAX_ECMWF_BASE_URL)",
    )
    f.add_argument("--max-back-cycles", type=int, default=8, help="latest: cycles to go back")
    add_fetch_flags(f, "file")
    ls = sub.add_parser("list", help="list the cached forecast cycles")
    add_cache_dir(ls, detail=False)
    ls.add_argument("--json", action="store_true")
    c = sub.add_parser(
        "cache",
        help="list or prune the cached forecasts and wind grids",
        description="The forecast files and wind grids of the user cache, oldest-used "
        "first; --prune removes items past --max-age-days, then the oldest-used until the "
        "total is under --max-gb, never one a running habjax is using. Automatic bound "
        "after each fetch and new grid: $HABJAX_CACHE_MAX_GB (default 20, 0: off), "
        "$HABJAX_CACHE_MAX_AGE_DAYS.",
    )
    c.add_argument("--list", action="store_true", help="list the items (the default)")
    c.add_argument("--prune", action="store_true", help="remove items past the bounds")
    c.add_argument("--max-gb", type=float, help="--prune: total size bound [GB]")
    c.add_argument("--max-age-days", type=float, help="--prune: unused for longer [days]")
    c.add_argument("--dry-run", action="store_true", help="--prune: only say what would go")
    add_cache_dir(c, detail=False)
    c.add_argument("--json", action="store_true")
    return p


def _cache(args: argparse.Namespace) -> int:
    import time

    from habjax.winds.evict import cache_items, prune

    for flag, value in (("--max-gb", args.max_gb), ("--max-age-days", args.max_age_days)):
        if value is not None and not (value >= 0 and value < float("inf")):
            raise ValueError(f"{flag}: {value} is outside 0 to inf")
    if args.prune:
        if args.max_gb is None and args.max_age_days is None:
            raise ValueError("--prune: give --max-gb and/or --max-age-days")
        removed, busy = prune(
            max_bytes=None if args.max_gb is None else args.max_gb * 1e9,
            max_age_s=None if args.max_age_days is None else args.max_age_days * 86400.0,
            dry_run=args.dry_run,
        )
        doc = {
            "removed": [str(it.path) for it in removed],
            "bytes_removed": sum(it.bytes for it in removed),
            "kept_in_use": [str(it.path) for it in busy],
            "dry_run": args.dry_run,
        }
        if args.json:
            print(json.dumps(doc, indent=1))
        else:
            verb = "would remove" if args.dry_run else "removed"
            for it in removed:
                print(f"{verb} {it.kind} {it.describe} ({it.bytes / 1e6:.1f} MB)")
            for it in busy:
                print(f"kept (in use) {it.kind} {it.describe}")
            print(f"{verb} {len(removed)} items, {doc['bytes_removed'] / 1e6:.1f} MB")
        return 0
    items = cache_items()
    now = time.time()
    if args.json:
        rows = [
            {
                "kind": it.kind,
                "path": str(it.path),
                "bytes": it.bytes,
                "last_used_days": (now - it.last_used_posix_s) / 86400.0,
                "describe": it.describe,
            }
            for it in items
        ]
        print(json.dumps(rows, indent=1))
        return 0
    for it in items:
        age = (now - it.last_used_posix_s) / 86400.0
        print(f"{it.kind:<8} {it.bytes / 1e6:9.1f} MB  used {age:6.1f} d ago  {it.describe}")
    print(f"total {sum(it.bytes for it in items) / 1e6:.1f} MB in {len(items)} items")
    return 0


def _fetch(args: argparse.Namespace) -> int:
    from habjax.winds.fetch import fetch_forecast

    model = MODELS[args.model]
    hours = parse_hours(args.hours, model.step_h)
    members = parse_hours(args.members, 1) if args.members else None
    box = None
    if args.bbox:
        box = tuple(floats(args.bbox, 4, "--bbox"))
    elif args.around:
        lat, lon = floats(args.around, 2, "--around")
        box = box_around(lat, lon, args.radius_km)
    with progress_bar(show_progress(args), f"{model.name} fetch", "bytes", lazy=True) as bar:
        res = fetch_forecast(
            model.name,
            args.cycle,
            hours,
            members=members,
            base_url=args.base_url,
            min_pressure_hpa=args.min_pressure_hpa,
            max_back_cycles=args.max_back_cycles,
            retries=args.retries,
            timeout_s=args.timeout,
            progress=bar,
            bbox=box,
        )
    if box is not None:
        from habjax.winds.forecast import load_fetched

        load_fetched(res.model, res.cycle, res.files, bbox=box)  # stores the grid cache
    summary = {
        "model": res.model,
        "cycle": f"{res.cycle:%Y-%m-%dT%H}Z",
        "hours": res.hours,
        "members": res.members,
        "files": [str(p) for p in res.files],
        "downloaded": len(res.downloaded),
        "bytes_downloaded": res.bytes_downloaded,
        "bbox": box,
    }
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        print(
            f"{res.model} cycle {summary['cycle']}: {len(res.files)} files "
            f"({len(res.downloaded)} downloaded, {res.bytes_downloaded / 1e6:.1f} MB) in "
            f"{res.files[0].parent}"
        )
    return 0


def _list(args: argparse.Namespace) -> int:
    from habjax.winds.fetch import read_index

    files = read_index()["files"]
    cycles: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for rec in files.values():
        cycles.setdefault((rec["model"], rec["cycle"]), []).append(rec)
    rows = [
        {
            "model": m,
            "cycle": c,
            "hours": sorted({r["hour"] for r in recs}),
            "members": sorted({r["member"] for r in recs if r["member"] is not None}),
            "bytes": sum(r["size"] for r in recs),
        }
        for (m, c), recs in sorted(cycles.items())
    ]
    if args.json:
        print(json.dumps(rows, indent=1))
    for r in rows if not args.json else []:
        mem = f", members {r['members'][0]}-{r['members'][-1]}" if r["members"] else ""
        print(
            f"{r['model']:<11} {r['cycle']}  hours {r['hours'][0]}-{r['hours'][-1]}"
            f" ({len(r['hours'])}){mem}  {r['bytes'] / 1e6:.1f} MB"
        )
    return 0


def main(argv: Sequence[str]) -> int:
    """Run ``habjax winds ARGS``; exit status 0, 2 (bad input, not published), 130."""
    actions = {"fetch": _fetch, "list": _list, "cache": _cache}
    return run("habjax winds", build_parser(), argv, actions)
