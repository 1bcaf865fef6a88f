"""The ``habjax`` command: predict, batch, serve, fit, bench, winds, terrain.

::

    habjax predict --launch-latitude 52.2 --launch-longitude 0.1            # embedded winds
    habjax predict --launch-latitude 38 --launch-longitude -77 \\
        --launch-datetime 2026-05-01T19:00:00Z --winds ../shared/data/winds/gfs-2026050118z \\
        --members 10000 --format geojson --out landing.geojson
    habjax batch --sites sites.csv --start 2026-05-01T18:00Z --end 2026-05-02T12:00Z \\
        --every 6h --winds gfs/ --out ellipses.csv
    habjax serve --port 8000 --winds gfs/                                   # Tawhiri API

One module per sub-command (:mod:`~habjax.cli.predict`, :mod:`~habjax.cli.batch`,
:mod:`~habjax.cli.serve`, :mod:`~habjax.cli.bench`; with their own parsers, imported only
when named: :mod:`~habjax.cli.fit`, :mod:`~habjax.cli.winds`, :mod:`~habjax.cli.live` for
``predict --from-telemetry``), and :mod:`~habjax.cli.args`, which
builds the flags from the table of inputs (:mod:`habjax.inputs`): parameter names follow
CUSF Tawhiri's API (``launch_latitude`` -> ``--launch-latitude`` ...). Errors are one line
naming the flag and the accepted range, exit status 2, with no traceback unless
``--debug``. Wind files are loaded once per process and reused
(:func:`habjax.winds.source.load_wind_source`), and the compiled flight is reused for
every launch of the same shape, so a batch or a server compiles once.
"""

from __future__ import annotations

import argparse
import sys
import traceback
import warnings
from collections.abc import Callable, Sequence
from typing import Any

from habjax.cli import args as _args
from habjax.cli import batch as _batch
from habjax.cli import bench as _bench
from habjax.cli import predict as _predict
from habjax.cli import serve as _serve
from habjax.cli.args import UsageError
from habjax.cli.bench import BENCH_SCRIPTS, BENCHMARKS, repo_root
from habjax.inputs import InputError

__all__ = ["main", "build_parser", "UsageError", "BENCH_SCRIPTS", "BENCHMARKS", "repo_root"]

EXIT_OK, EXIT_INTERNAL, EXIT_USAGE = 0, 1, 2


def build_parser() -> _args.Parser:
    """The ``habjax`` argument parser (sub-commands predict, batch, serve, fit, bench)."""
    parser = _args.Parser(
        prog="habjax", description="JAX ensemble trajectory predictor for high-altitude balloons."
    )
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_args.Parser)
    sub.required = True
    for command in (_predict, _batch, _serve):
        command.add_parser(sub)
    for name, text in _HANDOFFS.items():  # listed in --help; main() hands them over unparsed
        h = sub.add_parser(name, help=text, add_help=False)
        h.add_argument("args", nargs=argparse.REMAINDER)
        h.set_defaults(func=None)
    _bench.add_parser(sub)
    return parser


#: Sub-commands with their own parser (:mod:`habjax.cli.fit`, :mod:`habjax.cli.winds`).
_HANDOFFS = {
    "winds": "fetch forecasts (GFS, GEFS, ECMWF) into the cache",
    "fit": "fit drag and flight parameters to telemetry",
}


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"habjax {version('habjax')}"
    except PackageNotFoundError:
        return "habjax (not installed)"


def _error(prog: str, message: str) -> None:
    from habjax.io.files import safe_message

    print(f"{prog}: error: {safe_message(' '.join(message.split(chr(10))))}", file=sys.stderr)


def _warning_printer(prog: str) -> Callable[..., None]:
    """``warnings.showwarning`` for the CLI: one line, ``habjax CMD: warning: ...``."""
    from habjax.io.files import safe_message

    def show(message: Any, category: Any, filename: Any, lineno: Any, *_: Any) -> None:
        print(f"{prog}: warning: {safe_message(message)}", file=sys.stderr)

    return show


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``habjax`` command with ``argv`` (default ``sys.argv[1:]``); returns the
    exit status (0 success, 2 bad input, 1 internal error).

    Called as the program (``argv`` None: the ``habjax`` script, ``python -m
    habjax.cli``) it ends the process itself once the command is done
    (:func:`habjax.startup.exit_process`: the interpreter's teardown skipped), and keeps
    the garbage collector paused until the command's modules are imported
    (:func:`habjax.startup.pause_gc`)."""
    if argv is None:
        from habjax.startup import exit_process, pause_gc

        pause_gc()  # until the command's modules are imported (habjax.startup)
        status = _main(sys.argv[1:], prefetch=True)
        return exit_process(status)
    return _main(list(argv))


def _main(argv: list[str], prefetch: bool = False) -> int:
    """The command ``argv``; its exit status. ``prefetch``: load the kept programs its
    command line used last time on a background thread while the engine is imported
    (:func:`habjax.aot.prefetch`; ``main``'s process only)."""
    from habjax.startup import resume_gc

    if argv[:1] != ["predict"] or any(a.startswith("--from-telemetry") for a in argv):
        resume_gc()  # predict resumes it once its engine is imported (cli.predict.run)
    if argv[:1] == ["predict"] and any(a.startswith("--from-telemetry") for a in argv):
        from habjax.cli import live  # a flight in the air: its own parser

        return live.main(argv[1:])
    if argv[:1] == ["fit"]:  # its own parser; imports jax only now
        from habjax.cli import fit

        return fit.main(argv[1:])
    if argv[:1] == ["winds"]:  # habjax winds fetch ...: its own parser, no jax
        from habjax.cli import winds

        return winds.main(argv[1:])
    if argv[:1] == ["terrain"]:  # habjax terrain fetch ...: its own parser
        from habjax.cli import terrain

        return terrain.main(argv[1:])
    debug = "--debug" in argv
    parser = build_parser()  # jax-free: --help and usage errors answer without jax
    try:
        args = parser.parse_args(argv)
    except UsageError as exc:
        print(str(exc), file=sys.stderr)
        return EXIT_USAGE
    except SystemExit as exc:  # --help, --version
        return int(exc.code or 0) if not isinstance(exc.code, str) else EXIT_USAGE
    if args.command in ("predict", "batch", "serve"):
        from habjax.startup import import_jax

        import_jax()  # the fast import, before the checks (the flags' choices) load jax
        if args.command == "predict" and getattr(args, "members", 0) > 1:
            from habjax.startup import use_cpu_cores

            use_cpu_cores(args.members)  # one CPU device per core for the chunks (ensemble)
    prog = f"habjax {args.command}"
    args.prog = prog
    try:
        _args.check_args(args)
        if getattr(args, "float64", False):
            import jax

            jax.config.update("jax_enable_x64", True)
        if getattr(args, "no_compile_cache", True) is False:
            from habjax.cache import enable_compilation_cache

            enable_compilation_cache()
        ahead = prefetch and args.command == "predict"
        if ahead:
            from habjax import aot

            aot.prefetch(aot.hint_tag(argv))
        with warnings.catch_warnings():
            warnings.showwarning = _warning_printer(prog)
            status = int(args.func(args))
        if ahead and status == 0:
            aot.save_hint()
        return status
    except UsageError as exc:
        if debug:
            traceback.print_exc()
        from habjax.io.files import safe_message

        print(safe_message(exc), file=sys.stderr)
        return EXIT_USAGE
    except InputError as exc:  # names the input: show its flag
        if debug:
            traceback.print_exc()
        _error(prog, _args.flag_error(exc))
        return EXIT_USAGE
    except ValueError as exc:  # a file's own error (winds, telemetry, sites): names the file
        if debug:
            traceback.print_exc()
        _error(prog, str(exc))
        return EXIT_USAGE
    except OSError as exc:
        if debug:
            traceback.print_exc()
        _error(prog, f"{exc.filename or ''}{': ' if exc.filename else ''}{exc.strerror or exc}")
        return EXIT_USAGE
    except KeyboardInterrupt:
        _error(prog, "interrupted")
        return 130
    except Exception as exc:
        if debug:
            traceback.print_exc()
        _error(
            prog,
            f"internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)",
        )
        return EXIT_INTERNAL
