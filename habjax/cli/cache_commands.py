"""The frame that ``habjax terrain`` and ``habjax winds`` share: the flags of a fetch
into the user cache, comma-separated numbers, and running an action with its errors as
one line and exit status 2. Jax-free, like both commands."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Mapping, Sequence

from habjax.cli.progress import add_progress

__all__ = ["EXIT_USAGE", "add_cache_dir", "add_fetch_flags", "floats", "run"]

EXIT_USAGE = 2
CACHE_HELP = "cache root (default $HABJAX_CACHE_DIR, $XDG_CACHE_HOME/habjax or ~/.cache/habjax)"


def add_cache_dir(p: argparse.ArgumentParser, detail: bool = True) -> None:
    p.add_argument("--cache-dir", help=CACHE_HELP if detail else "cache root")


def add_fetch_flags(f: argparse.ArgumentParser, per: str) -> None:
    """``--cache-dir``, ``--retries`` (resumed attempts per ``per``), ``--timeout``,
    ``--progress``/``--no-progress`` and ``--json`` of a fetch sub-command."""
    add_cache_dir(f)
    f.add_argument("--retries", type=int, default=3, help=f"resumed attempts per {per}")
    f.add_argument("--timeout", type=float, default=60.0, help="network timeout [s]")
    add_progress(f)
    f.add_argument("--json", action="store_true", help="print the result as JSON")


def floats(text: str, n: int, name: str) -> list[float]:
    """``n`` comma-separated numbers of flag ``name``; ValueError naming it otherwise."""
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != n:
        raise ValueError(f"{name}: expected {n} comma-separated numbers, got {text!r}")
    return vals


def run(
    command: str,
    parser: argparse.ArgumentParser,
    argv: Sequence[str],
    actions: Mapping[str, Callable[[argparse.Namespace], int]],
) -> int:
    """Parse ``argv`` (sub-command in ``args.action``), point ``$HABJAX_CACHE_DIR`` at
    ``--cache-dir``, run the action. Exit status: its own, 2 for bad input or a failed
    fetch (a ValueError or OSError, printed as one line), 130 when interrupted."""
    try:
        args = parser.parse_args(list(argv))
    except SystemExit as exc:
        return int(exc.code or 0) if not isinstance(exc.code, str) else EXIT_USAGE
    if getattr(args, "cache_dir", None):
        os.environ["HABJAX_CACHE_DIR"] = args.cache_dir
    prog = f"{command} {args.action}"
    try:
        return actions[args.action](args)
    except (ValueError, OSError) as exc:  # fetch errors, bad flags, disk errors
        from habjax.io.files import safe_message

        print(f"{prog}: error: {safe_message(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{prog}: interrupted (run again to resume)", file=sys.stderr)
        return 130
