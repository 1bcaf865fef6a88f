"""Startup timeline: where the wall time of a warm ``habjax predict`` goes.

Run from the repository root: ``python benchmarks/startup_timeline.py [--repeats N]
[--members M]``. A fresh Python process runs the command a user runs (``habjax predict``
on the shared 9-file GFS ``.dat``, CLI defaults, JSON to stdout) with warm caches (one
priming run first, in a temporary ``HABJAX_CACHE_DIR``), and marks ``time.perf_counter``
(``CLOCK_MONOTONIC``, the same clock in the parent and the child) at each phase:

* ``interpreter``: from the parent's ``Popen`` to the child's first line (``python``
  itself, ``site``, the editable-install finder);
* ``import_cli``: ``habjax.cli`` (argparse, the table of inputs);
* ``import_numpy``, ``import_ml_dtypes``, ``import_jax`` (jaxlib included),
  ``import_equinox``, ``import_engine`` (``habjax.prediction``, ``habjax.io.formats``,
  ``habjax.winds.source``): the imports of ``habjax predict``, in its order;
* ``backend``: jax's CPU client (``jax.devices()``);
* ``parse``: the parser, the checks, the launch, flight and config objects;
* ``winds``: ``--winds`` loaded (the memory-mapped grid when warm);
* ``setup``: the engine's inputs (``build``) and the AOT key;
* ``exe_load``: compiled programs read from ``<cache>/aot`` and deserialised;
* ``run``: the flight program(s) running, and results to the host;
* ``render``: the JSON (or PNG) text; ``write``: to stdout;
* ``exit``: from the command's return to the parent seeing the process end;
* ``exe_load_other_threads``: the programs loaded by the ensemble's other threads (one
  per further CPU device, :mod:`habjax.ensemble`), wall and that thread's CPU time;
  they run during the main thread's ``kernel`` phase, so they are not added to it.

The phases are measured in-process (the command's functions wrapped, the collector
paused and the CPU devices asked for as ``habjax.cli.main`` does, nothing else
changed); the child imports the engine before parsing, where the CLI imports it while
parsing, so the order differs, not the work, except that the kept programs' prefetch
(:func:`habjax.aot.prefetch`) starts after the engine's imports here, so it overlaps
less than in ``habjax predict``. Each phase is reported as its minimum and
median over the repeats, wall time and CPU time (every thread: ``time.process_time``
in the child, ``getrusage`` of the whole child for the total; on these shared 2-core
machines the CPU time moves much less with the load than the wall time), with the whole
process's. A second child with
``python -X importtime`` gives the import time by top-level package. Prints a table and
writes ``benchmarks/results/startup_timeline.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from bench_startup import GFS, LAUNCH, PHYSICS, provenance  # noqa: E402

RESULTS = REPO / "benchmarks" / "results" / "startup_timeline.json"

_CHILD = r"""
import os, sys, threading, time
marks = [("interpreter", time.perf_counter(), time.process_time())]
side = {}  # work on the ensemble's other threads: name -> [wall s, thread CPU s]
def mark(name):
    marks.append((name, time.perf_counter(), time.process_time()))
import habjax.startup
if hasattr(habjax.startup, "pause_gc"):  # as habjax.cli.main does
    habjax.startup.pause_gc()
import habjax.cli as cli
mark("import_cli")
import numpy
mark("import_numpy")
import ml_dtypes
mark("import_ml_dtypes")
from habjax.startup import import_jax, use_cpu_cores
import_jax()
if "--members" in sys.argv:  # as habjax.cli._main does, before the backend starts
    use_cpu_cores(int(sys.argv[sys.argv.index("--members") + 1]))
mark("import_jax")
import equinox
mark("import_equinox")
import habjax.prediction, habjax.io.formats, habjax.winds.source
mark("import_engine")
import jax
jax.devices()
mark("backend")
import habjax.aot as aot
import habjax.cli.args as args_mod
import habjax.io.formats as formats
def wrap(owner, name, before, after):
    fn = getattr(owner, name)
    def wrapped(*a, **k):
        if threading.current_thread() is not threading.main_thread():
            t, c = time.perf_counter(), time.thread_time()
            try:
                return fn(*a, **k)
            finally:  # not a phase of the main thread: its own total
                w = side.setdefault(after + "_other_threads", [0.0, 0.0])
                w[0] += time.perf_counter() - t
                w[1] += time.thread_time() - c
        mark(before)
        try:
            return fn(*a, **k)
        finally:
            mark(after)
    setattr(owner, name, wrapped)
wrap(args_mod, "winds_from_args", "parse", "winds")
wrap(aot, "_load", "setup", "exe_load")
wrap(formats, "render", "run", "render")
import habjax.prediction as prediction
import habjax.terrain.flight as terrain_flight
# the ensemble's phases (never called by a deterministic run): the nominal flight and
# the members' set-up end where the chunks start; the chunk program's key and load
# land in setup / exe_load as above, the rest of run_ensemble (the chunks, results to
# the host, concatenation) is the kernel
wrap(prediction, "run_ensemble", "nominal", "kernel")
wrap(prediction, "summarise_ensemble", "kernel", "summary")
wrap(prediction, "dispersion", "summary", "dispersion")
wrap(terrain_flight, "water_probability", "summary", "water")
wrap(args_mod, "write_output", "render_gap", "write")
status = cli._main(sys.argv[1:], prefetch=True)  # as habjax.cli.main calls it
mark("command_end")
t0 = float(os.environ["HABJAX_TIMELINE_T0"])
out = {"t0": t0, "marks": [(n, t - t0, c) for n, t, c in marks], "side": side}
with open(os.environ["HABJAX_TIMELINE_OUT"], "w") as f:
    f.write(__import__("json").dumps(out))
from habjax.startup import exit_process
exit_process(status)
"""


def _env(cache: Path) -> dict[str, str]:
    env = {**os.environ, "HABJAX_CACHE_DIR": str(cache), "PYTHONPATH": str(REPO)}
    env.pop("HABJAX_NO_COMPILE_CACHE", None)
    env.pop("HABJAX_NO_WIND_CACHE", None)
    env.setdefault("JAX_PLATFORMS", "cpu")
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # as an installed package: bytecode cached
    env["PYTHONPYCACHEPREFIX"] = str(cache / "pycache")
    return env


def _phases(marks: list[list[Any]], wall: float, cpu: float) -> dict[str, Any]:
    """Wall and CPU durations [s] of each phase: a mark's time minus the one before it
    (the interpreter's CPU: the child's CPU at its first line; exit's: the rest)."""
    out: dict[str, list[float]] = {}
    prev_t = prev_c = 0.0
    for name, t, c in marks:
        w, u = out.get(name, [0.0, 0.0])
        out[name] = [w + t - prev_t, u + c - prev_c]
        prev_t, prev_c = t, c
    out["exit"] = [wall - prev_t, cpu - prev_c]
    for gap, into in (("render_gap", "render"), ("command_end", "write")):
        if gap in out:  # render() returns to the command, which writes: one phase
            w, u = out.pop(gap)
            out[into] = [out.get(into, [0.0, 0.0])[0] + w, out.get(into, [0.0, 0.0])[1] + u]
    return {"wall": [wall, cpu], **out}


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _timeline(cmd_args: list[str], cache: Path) -> dict[str, Any]:
    out_path = cache / "timeline.json"
    env = _env(cache) | {"HABJAX_TIMELINE_OUT": str(out_path)}
    cpu0 = _children_cpu_s()
    t0 = time.perf_counter()
    env["HABJAX_TIMELINE_T0"] = repr(t0)
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, "predict", *cmd_args],
        env=env,
        cwd=REPO,
        capture_output=True,
        timeout=900,
    )
    wall = time.perf_counter() - t0
    cpu = _children_cpu_s() - cpu0
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr.decode()[-2000:])
    got = json.loads(out_path.read_text())
    phases = _phases(got["marks"], wall, cpu)
    for name, (w, c) in got.get("side", {}).items():  # inside the main thread's kernel phase
        phases[name] = [w, c]
    return phases


def _importtime(cmd_args: list[str], cache: Path) -> dict[str, float]:
    """Self time [s] of each top-level package's imports in ``habjax predict``."""
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "habjax.cli", "predict", *cmd_args],
        env=_env(cache),
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=900,
    )
    total: dict[str, float] = {}
    for line in proc.stderr.splitlines():
        m = re.match(r"import time:\s+(\d+) \|\s+\d+ \|\s*(\S+)", line)
        if m:
            top = m[2].split(".")[0]
            total[top] = total.get(top, 0.0) + int(m[1]) * 1e-6
    return dict(sorted(total.items(), key=lambda kv: -kv[1]))


def _results_path(members: int, profile: str) -> Path:
    """``startup_timeline.json`` for the deterministic default run, else named after
    the arguments (``startup_timeline_members100000.json``, ``..._physics_members10000``)."""
    tag = "_physics" if profile == "physics" else ""
    tag += f"_members{members}" if members else ""
    return RESULTS.with_name(f"startup_timeline{tag}.json")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--members", type=int, default=0, help="0: deterministic")
    ap.add_argument(
        "--profile",
        choices=("standard", "physics"),
        default="standard",
        help="standard: CLI defaults; physics: bench_startup.PHYSICS's vehicle",
    )
    args = ap.parse_args()
    if not GFS.exists():
        sys.exit(f"startup_timeline: {GFS} not found (../shared/data beside the repository)")
    extra = ["--members", str(args.members)] if args.members else []
    extra += PHYSICS if args.profile == "physics" else []
    cmd_args = [*LAUNCH, *extra]
    results = _results_path(args.members, args.profile)
    load0 = os.getloadavg()
    cache = Path(tempfile.mkdtemp(prefix="habjax-timeline-"))
    try:
        _timeline(cmd_args, cache)  # prime: wind grid, compiled programs, bytecode
        runs = [_timeline(cmd_args, cache) for _ in range(args.repeats)]
        imports = _importtime(cmd_args, cache)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    names = list(dict.fromkeys(n for r in runs for n in r))
    table = {}
    for n in names:
        wall = [r.get(n, [0.0, 0.0])[0] for r in runs]
        cpu = [r.get(n, [0.0, 0.0])[1] for r in runs]
        table[n] = {
            "min_s": min(wall),
            "median_s": statistics.median(wall),
            "cpu_min_s": min(cpu),
            "cpu_median_s": statistics.median(cpu),
        }
    load1 = os.getloadavg()
    print(f"habjax predict {' '.join(extra)}, warm")
    print(f"{'phase':<18}{'wall min':>9}{'median':>8}{'cpu min':>9}{'median':>8}  [s]")
    for n in names:
        t = table[n]
        print(
            f"{n:<18}{t['min_s']:9.3f}{t['median_s']:8.3f}{t['cpu_min_s']:9.3f}"
            f"{t['cpu_median_s']:8.3f}"
        )
    top = ", ".join(f"{k} {v:.3f}" for k, v in list(imports.items())[:8])
    print(f"imports by package (self time, s; one -X importtime run): {top}")
    results.parent.mkdir(parents=True, exist_ok=True)
    results.write_text(
        json.dumps(
            {
                **provenance("startup_timeline"),
                "members": args.members,
                "profile": args.profile,
                "repeats": args.repeats,
                "loadavg_start": load0,
                "loadavg_end": load1,
                "phases": table,
                "runs": runs,
                "imports_by_package_s": imports,
            },
            indent=1,
        )
        + "\n"
    )
    print(f"wrote {results} (load average {load0[0]:.1f} at start, {load1[0]:.1f} at end)")


if __name__ == "__main__":
    main()
