"""``habjax fit``: the command line of the fit (:mod:`habjax.fit` is the library).

Its own argument parser: :func:`habjax.cli.main` hands ``habjax fit ARGS`` over unparsed.
The parser is built from jax-free data (:mod:`habjax.catalogue`), so ``habjax fit --help``
answers without importing jax; the fit's modules are imported once the flags parsed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from habjax.catalogue import CD_MODELS, CDA_MODELS, GASES

if TYPE_CHECKING:
    from habjax.fit.data import FlightData

__all__ = ["main"]


def main(argv: list[str]) -> int:
    """``habjax fit``: fit the vertical model to flight logs and print the table.

    Arguments: telemetry files of any format habjax reads (SondeHub JSON, auto_rx CSV,
    EOSS CSV, generic CSV) with their launch facts from ``--balloon``/``--balloon-mass``,
    ``--gas``, ``--neck-lift``, ``--payload-mass`` (and optionally ``--parachute`` with
    ``--parachute-diameter``, or ``--parachute-cda``), the same for every log; or
    ``--facts FILE`` (CSV or TOML, one flight a row: :func:`habjax.fit.read_launch_facts`);
    or EOSS CSV files / directories of ``EOSS-*.csv`` with the EOSS ``metadata.csv``
    beside them (no facts flags). ``--separate`` fits every flight on its own (default:
    jointly); ``--cd-model``, ``--cda-model``, ``--dt``, ``--segment``,
    ``--fill-prior``, ``--max-iter``; ``--json PATH`` writes the result, ``--vehicle
    PATH`` the learned vehicle (:mod:`habjax.learned`; joint fits). Returns the exit
    status (0 ok, 2 bad input).
    """
    ap = argparse.ArgumentParser(
        prog="habjax fit",
        description=(
            "Fit balloon ascent Cd, fill correction, parachute CdA and burst diameter to flight "
            "logs (multiple shooting, Huber loss, L-BFGS-B on jax.value_and_grad)."
        ),
    )
    ap.add_argument(
        "flights",
        nargs="*",
        help="telemetry logs (any format habjax reads) or directories of EOSS-*.csv",
    )
    ap.add_argument("--facts", metavar="FILE", help="launch-facts file (CSV or TOML) of many logs")
    ap.add_argument("--balloon", metavar="KEY", help="catalogue balloon, e.g. k1500, h3000")
    ap.add_argument("--balloon-mass", type=float, metavar="KG", help="balloon mass [kg]")
    ap.add_argument("--gas", choices=sorted(GASES), default=None, help="lifting gas")
    ap.add_argument("--neck-lift", type=float, metavar="KG", help="neck lift at launch [kg]")
    ap.add_argument(
        "--payload-mass",
        type=float,
        metavar="KG",
        help="mass below the neck [kg]",
    )
    ap.add_argument("--parachute", metavar="TYPE", help="parachute type (start of the CdA fit)")
    ap.add_argument("--parachute-diameter", type=float, metavar="M", help="parachute diameter [m]")
    ap.add_argument("--parachute-cda", type=float, metavar="M2", help="parachute Cd*A [m^2]")
    ap.add_argument("--name", default=None, help="flight name (one log) or vehicle name")
    ap.add_argument(
        "--metadata", default=None, help="EOSS metadata.csv (default: beside each file)"
    )
    ap.add_argument("--separate", action="store_true", help="fit each flight on its own")
    ap.add_argument("--cd-model", choices=CD_MODELS, default="crisis")
    ap.add_argument("--cda-model", choices=CDA_MODELS, default="altitude")
    # Defaults (None here) are FitSettings' own, applied after parsing (no jax for --help).
    ap.add_argument("--dt", type=float, default=None, help="engine step [s]")
    ap.add_argument("--segment", type=float, default=None, help="shooting segment length [s]")
    ap.add_argument(
        "--fill-prior",
        type=float,
        default=None,
        help="1-sigma prior on the log fill correction [-]",
    )
    ap.add_argument("--no-uncertainty", action="store_true", help="skip the Laplace step")
    ap.add_argument("--max-iter", type=int, default=None, help="L-BFGS-B iteration limit")
    ap.add_argument("--json", default=None, help="write the result as JSON here")
    ap.add_argument("--vehicle", default=None, metavar="PATH", help="write the vehicle file here")
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2, argparse's message)
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    from habjax.startup import import_jax

    import_jax()
    import jax

    from habjax import learned
    from habjax.fit.optimise import fit_flights
    from habjax.fit.report import format_table
    from habjax.fit.segments import FitSettings
    from habjax.io.files import atomic_write

    jax.config.update("jax_enable_x64", True)
    try:
        for key in ("json", "vehicle"):  # before the fit: a bad path must not cost the result
            out = getattr(args, key)
            if out:
                from habjax.io.files import check_output_path

                try:
                    Path(out).parent.mkdir(parents=True, exist_ok=True)
                except OSError as exc:
                    raise ValueError(f"{key}: cannot create {Path(out).parent}: {exc}") from None
                check_output_path(out, key)
        flights = _flights(args)
        given = {
            "dt_s": args.dt,
            "segment_s": args.segment,
            "fill_prior_frac": args.fill_prior,
            "max_iter": args.max_iter,
        }
        settings = FitSettings(
            cd_model=args.cd_model,
            cda_model=args.cda_model,
            **{k: v for k, v in given.items() if v is not None},
        )
        result = fit_flights(
            flights, settings, joint=not args.separate, uncertainty=not args.no_uncertainty
        )
        if args.vehicle and args.separate:
            raise ValueError("--vehicle: needs a joint fit (leave out --separate)")
    except ValueError as exc:
        print(f"habjax fit: error: {_flagged(str(exc))}", file=sys.stderr)
        return 2
    print(format_table(result))
    if args.json:
        try:
            atomic_write(args.json, json.dumps(result.to_dict(), indent=1), field="json")
        except ValueError as exc:  # the table above still holds the result
            print(f"habjax fit: error: {exc}", file=sys.stderr)
            return 2
        print(f"wrote {args.json}")
    if args.vehicle:
        name = args.name or Path(args.vehicle).stem
        veh = learned.vehicle_from_fit(result, flights, name=name)
        try:
            learned.write_vehicle(veh, args.vehicle)
        except ValueError as exc:
            print(f"habjax fit: error: {exc}", file=sys.stderr)
            return 2
        print(f"wrote {args.vehicle} (vehicle {name!r}, {len(flights)} flights)")
    return 0


# Launch-fact fields and their flags (error messages name the flag).
_FLAGS = {
    "neck_lift_kg": "--neck-lift",
    "payload_mass_kg": "--payload-mass",
    "balloon_mass_kg": "--balloon-mass",
    "balloon": "--balloon",
    "parachute_diameter_m": "--parachute-diameter",
    "parachute_cda_m2": "--parachute-cda",
    "parachute": "--parachute",
    "gas": "--gas",
}


def _flagged(message: str) -> str:
    head, sep, rest = message.partition(":")
    return f"{_FLAGS[head]}: {rest.strip()}" if sep and head in _FLAGS else message


def _flights(args: argparse.Namespace) -> list[FlightData]:
    """The flights named on the command line (see :func:`main`)."""
    from habjax.fit.data import LaunchFacts, load_facts_flights, load_flight

    facts_flags = (
        args.balloon,
        args.balloon_mass,
        args.gas,
        args.neck_lift,
        args.payload_mass,
        args.parachute,
        args.parachute_diameter,
        args.parachute_cda,
    )
    given = any(v is not None for v in facts_flags)
    flights: list[FlightData] = []
    if args.facts:
        if given:
            raise ValueError("--facts: give the launch facts in the file or as flags, not both")
        flights.extend(load_facts_flights(args.facts))
    facts = None
    if given:
        for key, flag in (("neck_lift", "--neck-lift"), ("payload_mass", "--payload-mass")):
            if getattr(args, key) is None:
                raise ValueError(f"{flag}: required with the launch-fact flags")
        facts = LaunchFacts(
            neck_lift_kg=args.neck_lift,
            payload_mass_kg=args.payload_mass,
            balloon=args.balloon,
            balloon_mass_kg=args.balloon_mass,
            gas=args.gas or "hydrogen",
            parachute=args.parachute,
            parachute_diameter_m=args.parachute_diameter,
            parachute_cda_m2=args.parachute_cda,
            name=args.name if len(args.flights) == 1 else None,
        )
    for item in args.flights:
        p = Path(item)
        if p.is_dir():
            found = sorted(p.glob("EOSS-*.csv"))
            if not found:
                raise ValueError(f"flights: no EOSS-*.csv in directory {p}")
            flights.extend(load_flight(f, facts, metadata=args.metadata) for f in found)
        elif p.is_file():
            flights.append(load_flight(p, facts, metadata=args.metadata))
        else:
            raise ValueError(f"flights: {p} is neither a file nor a directory")
    if not flights:
        raise ValueError("flights: give telemetry logs or --facts FILE")
    names = [f.name for f in flights]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"flights: the same flight name twice: {dup} (use --name or facts)")
    return flights
