"""``habjax predict``: one launch, deterministic or an ensemble."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

from habjax.cli import args as a
from habjax.inputs import InputError

__all__ = ["add_parser", "run"]


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "predict",
        help="one launch, deterministic or ensemble",
        description="Predict one launch (deterministic, or --members N). A flight in the "
        "air from its live log: habjax predict --from-telemetry LOG (--help for its options).",
    )
    a.add_common(p)
    a.add_launch(p, required=True)
    a.add_flight(p)
    a.add_engine(p)
    a.add_ensemble(p, default_members=0)
    o = p.add_argument_group("output")
    for name in ("format", "out", "width", "height", "dpi"):
        a.add_input(o, name)
    a.add_progress(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from habjax.io.formats import SUFFIX_FORMATS, render
    from habjax.prediction import predict, predict_ensemble
    from habjax.startup import resume_gc
    from habjax.winds.source import check_domain

    resume_gc()  # the engine is imported: the collector back on (habjax.startup)

    fmt = args.format
    if fmt is None:
        fmt = SUFFIX_FORMATS.get(Path(args.out).suffix.lower(), "json") if args.out else "json"
    if fmt == "png" and args.out is None and sys.stdout.isatty():
        raise InputError(
            "out", None, "a file", "png output needs --out FILE (or a redirected stdout)"
        )
    if args.out is not None and args.out != "-":
        from habjax.io.files import check_output_path

        check_output_path(args.out)  # before the run: an unwritable --out fails at once
    uncertainty = a.uncertainty_from_args(args)
    launch = a.launch_from_args(args)
    flight = a.flight_from_args(args)
    vehicle = a.vehicle_from_args(args)
    config = a.config_from_args(args)
    if args.launch_datetime is None and a.is_forecast(args.winds):
        args.launch_datetime = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        launch = dataclasses.replace(launch, time=args.launch_datetime)
    t0 = a.launch_time(args)
    args.forecast_points = [(launch.latitude_deg, launch.longitude_deg)]
    winds = a.winds_from_args(args, t0, None if t0 is None else t0 + a.flight_span_s(args, t0))
    check_domain(winds, launch.latitude_deg, launch.longitude_deg)
    start = time.time()
    common = dict(dt_s=args.dt, max_flight_time_s=args.max_flight_time, vehicle=vehicle, **config)
    terrain = a.terrain_from_args(args)
    if terrain is not None:  # read once: the flight lands on it, the PNG shades it
        from habjax.terrain.flight import resolve_terrain

        terrain = resolve_terrain(terrain, launch.latitude_deg, launch.longitude_deg)
        common["terrain"] = terrain
    if args.members > 0:
        with a.progress_bar(a.show_progress(args), "ensemble") as bar:
            pred: Any = predict_ensemble(
                launch,
                flight,
                winds,
                members=args.members,
                seed=args.seed,
                uncertainty=uncertainty,
                chunk_size=args.chunk_size,
                progress=bar,
                **common,
            )
    else:
        pred = predict(launch, flight, winds, **common)
    forecast = getattr(args, "forecast", None)
    if forecast is not None and t0 is not None:  # every output names the cycle and its age
        getattr(pred, "deterministic", pred).info["wind_cycle_age_h"] = forecast.age_h(t0)
    tr = winds.time_range_posix_s if winds is not None else None
    data = render(
        pred,
        fmt,
        width_px=args.width,
        height_px=args.height,
        dpi=args.dpi,
        tawhiri_times=(start, time.time()),
        dataset_posix_s=tr[0] if tr is not None else None,
        terrain=terrain,
    )
    a.write_output(args.out, data)
    for note in pred.warnings:  # ended in the air, left the winds: said, not hidden
        print(f"{args.prog}: warning: {note}", file=sys.stderr)
    return 0
