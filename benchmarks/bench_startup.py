"""Startup: whole-process times of ``habjax predict``, cold and with warm caches.

Run from the repository root: ``python benchmarks/bench_startup.py [--quick] [--repeats N]
[--members M] [--skip-members] [--no-bytecode-cache]``. Every number is the wall time of
a fresh Python process (``subprocess``), repeated N times, reported as min and median.
``--quick`` (about a minute on an idle 2-core machine): the goal rows only (the imports,
the warm and one cold ``habjax predict``, deterministic and with members), 3 repeats of
the warm runs, no caches-off runs, no wind-load or compile children.

* ``python``: the bare interpreter (``python -c pass``), the floor under everything;
* ``import_cli``: ``import habjax.cli`` (what ``habjax --help`` / ``habjax winds`` pay);
  ``import_predict``: ``import habjax.prediction`` (jax, equinox and the engine);
* ``wind_load``: in a child process, ``load_winds`` of the shared 9-file GFS ``.dat``
  (``../shared/data/winds/gfs-2026050118z``) for a flight's time window: ``cold`` with
  an empty cache directory (read, resample, store), ``warm`` memory-mapped from it;
* ``compile``: in a child process, the first ``predict`` minus a second one with another
  launch time (tracing + XLA compile, or tracing + a persistent-cache load when warm);
* ``predict_det`` / ``predict_members``: the command a user runs, ``habjax predict`` on
  those winds (deterministic, and ``--members M``, default 10^5): ``cold`` = a fresh
  cache directory each time (no wind grid, no compiled executables), ``warm`` = the
  same directory after one priming run.

Whole-process rows also give the CPU time of the child (user + system, all threads,
``getrusage``): on a loaded machine the wall time grows with the load, the CPU time
much less. Each child gets its own ``HABJAX_CACHE_DIR`` (a temporary directory), so the user's
cache is untouched. Python's bytecode cache is on for the children (as for an installed
package: ``PYTHONDONTWRITEBYTECODE`` dropped, ``PYTHONPYCACHEPREFIX`` a temporary
directory, so nothing is written into the checkout); ``--no-bytecode-cache`` keeps the
environment's setting (this project's shells set ``PYTHONDONTWRITEBYTECODE=1``, which
recompiles habjax's 24k lines in every process: 0.1-0.2 s). The machine's load average
is recorded at start and end: these 2-core machines are shared, and times scale with
the load.
Writes ``benchmarks/results/bench_startup.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, NamedTuple

REPO = Path(__file__).resolve().parents[1]
GFS = (REPO / ".." / "shared" / "data" / "winds" / "gfs-2026050118z").resolve()
RESULTS = REPO / "benchmarks" / "results" / "bench_startup.json"
LAUNCH = [
    "--launch-latitude",
    "38",
    "--launch-longitude",
    "-76",
    "--launch-datetime",
    "2026-05-01T19:00:00Z",
    "--winds",
    str(GFS),
    "--no-progress",
]

#: The physics profile's vehicle (the README's example: a 1500 g latex balloon, hydrogen,
#: 3.4 kg neck lift, 2 kg payload, a 1.5 m hemispherical parachute); the rest CLI defaults.
PHYSICS = [
    "--profile",
    "physics",
    "--balloon",
    "k1500",
    "--gas",
    "hydrogen",
    "--neck-lift",
    "3.4",
    "--payload-mass",
    "2",
    "--parachute",
    "hemispherical",
    "--parachute-diameter",
    "1.5",
]

_WIND_CHILD = """
import json, sys, time
t0 = time.perf_counter()
from habjax.winds.load import load_winds
t1 = time.perf_counter()
w = load_winds(sys.argv[1], cache=True, time_range_posix_s=(1777658400.0, 1777694400.0))
import jax
jax.block_until_ready(w.data)
t2 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "load_s": t2 - t1, "shape": list(w.data.shape)}))
"""

_COMPILE_CHILD = """
import json, sys, time
from habjax.cache import enable_compilation_cache
if sys.argv[2] == "1":
    enable_compilation_cache()
import habjax
from habjax.winds.load import load_winds
w = load_winds(sys.argv[1], cache=True, time_range_posix_s=(1777658400.0, 1777712400.0))
out = {}
for name, t in (("first_s", "2026-05-01T19:00:00Z"), ("second_s", "2026-05-01T20:00:00Z")):
    t0 = time.perf_counter()
    habjax.predict(habjax.Launch(38.0, -76.0, 0.0, t), winds=w)
    out[name] = time.perf_counter() - t0
out["compile_s"] = out["first_s"] - out["second_s"]
print(json.dumps(out))
"""


#: ``PYTHONPYCACHEPREFIX`` of the children (set in main), None: the environment's.
_PYCACHE: Path | None = None


def _env(cache: Path) -> dict[str, str]:
    env = {**os.environ, "HABJAX_CACHE_DIR": str(cache), "PYTHONPATH": str(REPO)}
    env.pop("HABJAX_NO_COMPILE_CACHE", None)
    env.pop("HABJAX_NO_WIND_CACHE", None)
    env.setdefault("JAX_PLATFORMS", "cpu")
    if _PYCACHE is not None:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = str(_PYCACHE)
    return env


class Run(NamedTuple):
    """One child process: wall time [s], CPU time (user + system, every thread) [s]."""

    wall: float
    cpu: float
    stdout: str


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _run(cmd: list[str], env: dict[str, str], cwd: Path = REPO) -> Run:
    cpu0 = _children_cpu_s()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=900)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(
            f"{' '.join(cmd[:6])} ...: exit {proc.returncode}\n{proc.stderr[-2000:]}"
        )
    return Run(wall, _children_cpu_s() - cpu0, proc.stdout)


def _stats(values: list[float] | list[Run]) -> dict[str, Any]:
    """min, median and every run of the wall times [s] (and of the CPU times of
    whole-process runs: they move much less with the machine's load)."""
    walls = [v.wall if isinstance(v, Run) else v for v in values]
    out: dict[str, Any] = {
        "min_s": min(walls),
        "median_s": statistics.median(walls),
        "runs_s": [round(v, 3) for v in walls],
    }
    cpus = [v.cpu for v in values if isinstance(v, Run)]
    if cpus:
        out |= {"cpu_min_s": min(cpus), "cpu_median_s": statistics.median(cpus)}
    return out


def _fresh() -> Path:
    return Path(tempfile.mkdtemp(prefix="habjax-bench-cache-"))


def _whole(args_extra: list[str], repeats: int, quick: bool = False) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "habjax.cli", "predict", *LAUNCH, *args_extra]
    cold = []
    for _ in range(1 if quick else repeats):
        d = _fresh()
        try:
            cold.append(_run(cmd, _env(d)))
        finally:
            shutil.rmtree(d, ignore_errors=True)
    d = _fresh()
    try:
        _run(cmd, _env(d))  # prime
        warm = [_run(cmd, _env(d)) for _ in range(repeats)]
        no_cache = [
            _run([*cmd, "--no-wind-cache", "--no-compile-cache"], _env(d))
            for _ in range(0 if quick else max(1, repeats // 2))
        ]
    finally:
        shutil.rmtree(d, ignore_errors=True)
    out = {"cold": _stats(cold), "warm": _stats(warm)}
    if no_cache:
        out["caches_off"] = _stats(no_cache)
    return out


def _child_json(code: str, args: list[str], cache: Path) -> tuple[float, dict]:
    run = _run([sys.executable, "-c", code, *args], _env(cache))
    return run.wall, json.loads(run.stdout.strip().splitlines()[-1])


def provenance(name: str) -> dict[str, str]:
    """The head of a result JSON: the benchmark's name, the UTC date, the git commit."""
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True
    ).stdout.strip()
    return {
        "benchmark": name,
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "commit": commit,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--members", type=int, default=100_000)
    ap.add_argument("--skip-members", action="store_true", help="no ensemble run")
    ap.add_argument("--quick", action="store_true", help="the goal rows only (module doc)")
    ap.add_argument("--no-bytecode-cache", action="store_true", help="keep PYTHONDONTWRITEBYTECODE")
    args = ap.parse_args()
    if not GFS.exists():
        sys.exit(f"bench_startup: {GFS} not found (../shared/data beside the repository)")
    n = args.repeats
    load0 = os.getloadavg()
    res: dict[str, Any] = {}
    tmp = _fresh()
    global _PYCACHE
    if not args.no_bytecode_cache:
        _PYCACHE = tmp / "pycache"
        _run([sys.executable, "-c", "import habjax.cli, habjax.prediction"], _env(tmp))
    env = _env(tmp)
    res["python"] = _stats([_run([sys.executable, "-c", "pass"], env) for _ in range(n)])
    res["import_cli"] = _stats(
        [_run([sys.executable, "-c", "import habjax.cli"], env) for _ in range(n)]
    )
    res["import_predict"] = _stats(
        [_run([sys.executable, "-c", "import habjax.prediction"], env) for _ in range(n)]
    )
    print(
        f"python {res['python']['min_s']:.2f} s, import habjax.cli "
        f"{res['import_cli']['min_s']:.2f} s, import habjax.prediction "
        f"{res['import_predict']['min_s']:.2f} s (min of {n})"
    )

    if not args.quick:
        _children(res, n)
    res["predict_det"] = _whole([], n, args.quick)
    r = res["predict_det"]
    print(
        f"habjax predict (deterministic): cold {r['cold']['min_s']:.2f} s, "
        f"warm {r['warm']['min_s']:.2f} s (median {r['warm']['median_s']:.2f}; "
        f"CPU {r['warm']['cpu_min_s']:.2f} s)"
    )
    if not args.skip_members:
        res["predict_members"] = _whole(["--members", str(args.members)], n, args.quick)
        r = res["predict_members"]
        print(
            f"habjax predict --members {args.members}: cold {r['cold']['min_s']:.2f} s, "
            f"warm {r['warm']['min_s']:.2f} s (median {r['warm']['median_s']:.2f}; "
            f"CPU {r['warm']['cpu_min_s']:.2f} s)"
        )
    shutil.rmtree(tmp, ignore_errors=True)
    out = {
        **provenance("bench_startup"),
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "loadavg_start": load0,
            "loadavg_end": os.getloadavg(),
        },
        "repeats": n,
        "quick": args.quick,
        "bytecode_cache": not args.no_bytecode_cache,
        "members": None if args.skip_members else args.members,
        "winds": "../shared/data/winds/gfs-2026050118z",
        "results": res,
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=1) + "\n")
    print(
        f"wrote {RESULTS} (load average {load0[0]:.1f} at start, {os.getloadavg()[0]:.1f} at end)"
    )


def _children(res: dict[str, Any], n: int) -> None:
    """The wind-load and compile rows (child processes timing themselves)."""
    cold_load, warm_load = [], []
    for _ in range(n):
        d = _fresh()
        try:
            cold_load.append(_child_json(_WIND_CHILD, [str(GFS)], d)[1]["load_s"])
            warm_load.append(_child_json(_WIND_CHILD, [str(GFS)], d)[1]["load_s"])
        finally:
            shutil.rmtree(d, ignore_errors=True)
    res["wind_load"] = {"cold": _stats(cold_load), "warm": _stats(warm_load)}
    print(f"wind load: cold {min(cold_load):.3f} s, warm (memory-mapped) {min(warm_load):.3f} s")

    comp_cold, comp_warm, comp_off = [], [], []
    d = _fresh()
    try:
        for _ in range(n):
            comp_off.append(_child_json(_COMPILE_CHILD, [str(GFS), "0"], d)[1]["compile_s"])
        shutil.rmtree(d / "jax", ignore_errors=True)
        comp_cold.append(_child_json(_COMPILE_CHILD, [str(GFS), "1"], d)[1]["compile_s"])
        for _ in range(n):
            comp_warm.append(_child_json(_COMPILE_CHILD, [str(GFS), "1"], d)[1]["compile_s"])
    finally:
        shutil.rmtree(d, ignore_errors=True)
    res["compile"] = {
        "no_persistent_cache": _stats(comp_off),
        "persistent_cache_cold": _stats(comp_cold),
        "persistent_cache_warm": _stats(comp_warm),
    }
    print(
        f"compile (deterministic): {min(comp_off):.2f} s without the persistent cache, "
        f"{min(comp_warm):.2f} s with it warm"
    )


if __name__ == "__main__":
    main()
