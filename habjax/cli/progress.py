"""The CLI's one progress bar (rich, on stderr) and its ``--progress`` flag.

Library calls report ``progress(done, total)`` (ensemble members, batch launches,
downloaded bytes: :mod:`habjax.io.download`); the CLI draws it with
:func:`progress_bar`, counting items or, with ``unit="bytes"``, sizes and speed. The
bar appears on the first report, so a fetch that finds everything cached draws
nothing. Jax-free (``habjax terrain`` and ``habjax winds`` use it).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from typing import Any

__all__ = ["add_progress", "progress_bar", "show_progress"]


def add_progress(p: argparse.ArgumentParser) -> None:
    """``--progress`` / ``--no-progress`` (default: when stderr is a terminal)."""
    p.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bar on stderr (default: when stderr is a terminal)",
    )


def show_progress(args: argparse.Namespace) -> bool:
    """Whether to draw: ``--progress``/``--no-progress``, else whether stderr is a tty."""
    return bool(args.progress) if args.progress is not None else sys.stderr.isatty()


@contextmanager
def progress_bar(
    enabled: bool, description: str, unit: str = "items", lazy: bool = False
) -> Iterator[Callable[[int, int], None] | None]:
    """A rich progress bar on stderr; yields its ``progress(done, total)`` callback
    (None when not ``enabled``). ``unit``: ``"items"`` (done/total, elapsed, remaining)
    or ``"bytes"`` (sizes, transfer speed, remaining). ``lazy``: drawn from the first
    report on (a download that finds everything cached draws nothing); else at once."""
    if not enabled:
        yield None
        return
    with ExitStack() as stack:
        bar: dict[str, Any] = {}

        def start() -> None:
            bar["prog"] = stack.enter_context(_rich_progress(unit))
            bar["task"] = bar["prog"].add_task(description, total=None)

        def update(done: int, total: int) -> None:
            if not bar:
                start()
            bar["prog"].update(bar["task"], completed=done, total=total or None)

        if not lazy:
            start()
        yield update


def _rich_progress(unit: str) -> Any:
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        DownloadColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
        TransferSpeedColumn,
    )

    if unit == "bytes":
        columns: tuple[Any, ...] = (DownloadColumn(), TransferSpeedColumn())
    else:
        columns = (MofNCompleteColumn(), TimeElapsedColumn())
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        *columns,
        TimeRemainingColumn(),
        console=Console(stderr=True),
    )
