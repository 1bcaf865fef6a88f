"""``habjax serve``: the Tawhiri-compatible HTTP API (and the launch-planning page)."""

from __future__ import annotations

import argparse
import math
from typing import Any

from habjax.cli import args as a
from habjax.inputs import INPUTS

__all__ = ["add_parser", "run"]

#: Server flags (not flight inputs) and their allowed ranges.
_LIMITS = (
    ("--port", "port", 0, 65535),
    ("--max-members", "max_members", 1, INPUTS["members"].hi),
    ("--workers", "workers", 1, 64),
    ("--xla-threads", "xla_threads", 0, 1024),
    ("--max-pending", "max_pending", 1, 10**6),
    ("--request-timeout", "request_timeout", 0.01, 3600.0),
    ("--idle-timeout", "idle_timeout", 0.1, 3600.0),
    ("--batch-window-ms", "batch_window_ms", 0.0, 1000.0),
    ("--refresh-minutes", "refresh_minutes", 0.0, 1440.0),
)


def add_parser(sub: Any) -> None:
    v = sub.add_parser(
        "serve",
        help="Tawhiri-compatible HTTP API (GET /api/v1/)",
        description="Serve Tawhiri's GET /api/v1/ (plus members=N ensembles) "
        "with FastAPI and uvicorn.",
    )
    a.add_common(v)
    v.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    v.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    a.add_winds(v)
    v.add_argument(
        "--refresh-minutes",
        type=float,
        default=30.0,
        metavar="N",
        help="--winds MODEL: look for a newer forecast cycle every N minutes and switch to "
        "it without dropping requests (0: never; default 30)",
    )
    v.add_argument("--max-members", type=int, default=10_000, help="largest members=N")
    v.add_argument("--float64", action="store_true", help="compute in float64")
    a.add_cache(v)
    v.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    v.add_argument(
        "--max-pending", type=int, default=4096, help="flights queued before 503 (default 4096)"
    )
    v.add_argument(
        "--request-timeout", type=float, default=10.0, help="time budget per request [s]"
    )
    v.add_argument(
        "--idle-timeout", type=float, default=10.0, help="close idle connections after [s]"
    )
    v.add_argument("--batch-window-ms", type=float, default=2.0, help="batching window [ms]")
    v.add_argument(
        "--xla-threads",
        type=int,
        default=1,
        metavar="N",
        help="XLA:CPU threads per compiled kernel in the server process (default 1: the "
        "server's batches are small, splitting a kernel over cores costs more than it "
        "saves; 0: jax's default, one per core)",
    )
    v.add_argument("--docs", action="store_true", help="serve /docs and /openapi.json")
    v.add_argument(
        "--terrain",
        metavar="PATH",
        help="DEM to land on (.hgt, GeoTIFF, NetCDF, GRIB orog; default $HABJAX_TERRAIN; "
        "none: flat ground at 0 m, as Tawhiri without elevation data)",
    )
    v.add_argument(
        "--terrain-fallback",
        metavar="PATH",
        help="the ground outside the DEM (the forecast's surface height: GFS GRIB orog, "
        "ERA5 geopotential; default $HABJAX_TERRAIN_FALLBACK; none: 0 m)",
    )
    v.add_argument(
        "--vehicle",
        action="append",
        default=[],
        metavar="NAME=FILE",
        help="offer a learned vehicle file (habjax fit) under NAME: requests pick it with "
        "vehicle=NAME (repeatable; a request never names a file)",
    )
    v.add_argument(
        "--vehicle-dir",
        metavar="DIR",
        help="offer every *.json learned vehicle of DIR under its file name's stem",
    )
    v.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from habjax import server
    from habjax.server_xla import limit_xla_threads

    for flag, dest, lo, hi in _LIMITS:
        value = getattr(args, dest)
        if not (math.isfinite(value) and lo <= value <= hi):
            raise a.UsageError(f"habjax serve: error: {flag}: {value} is outside {lo} to {hi}")
    if args.workers == 1:  # before the winds load: the backend is created here
        limit_xla_threads(args.xla_threads)
    limits = {
        "max_members": args.max_members,
        "max_pending": args.max_pending,
        "request_timeout_s": args.request_timeout,
        "idle_timeout_s": args.idle_timeout,
        "window_s": args.batch_window_ms / 1000.0,
    }
    from habjax.learned_flight import load_registry

    vehicles = load_registry(args.vehicle, args.vehicle_dir)  # bad files: --vehicle, exit 2
    config = a.TAWHIRI_COMPAT_CONFIG if args.tawhiri_compat else None
    settings = {
        "winds": args.winds,
        "winds_kind": args.winds_kind,
        "config": config,
        "limits": limits,
        "docs": args.docs,
        "float64": bool(args.float64),
        "compile_cache": not getattr(args, "no_compile_cache", False),
        "terrain": args.terrain,
        "terrain_fallback": args.terrain_fallback,
        "vehicles": {"pairs": list(args.vehicle), "dir": args.vehicle_dir},
        "xla_threads": args.xla_threads,
    }
    refresh_s = args.refresh_minutes * 60.0 or None
    app = None
    if args.workers == 1:
        winds = a.winds_from_args(args, None, None)
        provider = getattr(args, "winds_provider", None)
        app = server.create_app(
            None if provider is not None else winds,
            config=config,
            limits=server.ServerLimits(**limits),
            docs=args.docs,
            terrain=server.load_server_terrain(args.terrain, winds, args.terrain_fallback),
            winds_provider=provider,
            refresh_s=refresh_s,
            vehicles=vehicles,
        )
    elif a.is_forecast(args.winds):  # each worker resolves (and refreshes) the forecast
        settings["forecast"] = {
            "name": args.winds,
            "bbox": list(a.forecast_box(args)),
            "fetch": not args.no_fetch,
            "base_url": args.winds_base_url,
            "refresh_s": refresh_s,
        }
    server.serve(settings, host=args.host, port=args.port, workers=args.workers, app=app)
    return 0
