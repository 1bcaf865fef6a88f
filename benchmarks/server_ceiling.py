"""Where a ``habjax serve`` request's CPU time goes, and the ceiling of each part.

Issue 16's goal is 10x Tawhiri 0.2.0's requests/s on these 2 cores (``bench_server.py``
measures it). This script measures, under the same ``wrk`` load (the same Lua mix of
``bench_server.request_mix``, ``--connections`` connections, ``--duration`` seconds),
the CPU time per request of each thread of each server (from ``/proc``), and of
``wrk`` itself (its rusage):

* ``floor``: the do-nothing uvicorn app of ``bench_server.floor_app`` (HTTP alone);
* ``replay``: the real habjax app, request path and all (uvicorn, the query parse and
  checks, the batcher thread and its hand-off, the response writer), whose engine is
  replaced by a lookup of the flights the real engine flew for the same mix before the
  run (:class:`ReplayEngine`): the server without the engine's compute, its ceiling
  whatever the engine did;
* ``habjax``: ``habjax serve`` itself, with its batches' mean rows (from ``/api/info``).

Then the engine alone, in this process with ``habjax serve``'s thread setting
(:func:`habjax.server_xla.limit_xla_threads`): CPU time per batch and per row of batches
of 1 to 32 rows drawn from the mix (20 connections give batches of about 10). Prints a
table and writes ``benchmarks/results/server_ceiling.json``. Loopback only, bounded,
every process started here stopped here.

    python benchmarks/server_ceiling.py --duration 6
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import random
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))

import bench_server as bs  # noqa: E402

OUT = HERE / "results" / "server_ceiling.json"


class ReplayEngine:
    """A :class:`habjax.server_engine.BatchEngine` stand-in that answers each row with the
    flight the real engine flew for it (``flown``: row -> FlightOut); the batch sizes
    are the real engine's. Only for measuring the server without the engine."""

    def __init__(self, real: Any, flown: dict[Any, Any]):
        self.batch_sizes = real.batch_sizes
        self.compiles = real.compiles
        self.flown = flown

    def run(self, rows: list[Any]) -> list[Any]:
        return [self.flown[r] for r in rows]


def replay_server(port: int, mix_size: int) -> None:
    """Serve the habjax app with a :class:`ReplayEngine` on ``port`` (foreground)."""
    from urllib.parse import parse_qsl, urlencode

    import uvicorn

    from habjax.cache import enable_compilation_cache
    from habjax.server import create_app
    from habjax.server_http import uvicorn_kwargs
    from habjax.server_xla import limit_xla_threads
    from habjax.winds.source import load_wind_source

    limit_xla_threads(1)
    enable_compilation_cache()
    app = create_app(load_wind_source(str(bs.DAT_DIR)), warmup=False)
    srv = app.state.server
    qs = [dict(parse_qsl(urlencode(q))) for q in bs.request_mix(mix_size)]
    rows = [srv.row(srv.parse(q)) for q in qs]
    replay = ReplayEngine(srv.engine, dict(zip(rows, srv.engine.run(rows), strict=True)))
    # Every request parsed from now on flies on the replay engine (row.engine).
    srv.served = dataclasses.replace(srv.served, engine=replay)
    uvicorn.run(app, host="127.0.0.1", port=port, log_level="warning", **uvicorn_kwargs())


def _threads(pid: int) -> dict[int, tuple[str, int]]:
    """tid -> (name, CPU ticks user + system) of every thread of ``pid``."""
    out = {}
    for t in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (t / "comm").read_text().strip()
            fields = (t / "stat").read_text().rsplit(")", 1)[1].split()
            out[int(t.name)] = (name, int(fields[11]) + int(fields[12]))
        except OSError:
            pass
    return out


def load_run(pid: int, port: int, args: Any, tmp: Path) -> dict[str, Any]:
    """One wrk run against ``port``: requests/s, latency, and CPU [us] per request of the
    server's main thread, its XLA pool threads, its other threads, and of wrk."""
    tick_us = 1e6 / os.sysconf("SC_CLK_TCK")
    before = _threads(pid)
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    load = os.getloadavg()[0]
    r = bs.run_wrk(port, tmp / "paths.txt", args.duration, args.connections, tmp)
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    after = _threads(pid)
    n = max(r["requests"], 1)
    parts = {"main": 0.0, "xla_pool": 0.0, "other_threads": 0.0}
    for tid, (name, ticks) in after.items():
        used = (ticks - before.get(tid, (name, 0))[1]) * tick_us / n
        key = "main" if tid == pid else "xla_pool" if name == "tf_XLAEigen" else "other_threads"
        parts[key] += used
    wrk_s = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    cpu = {k: round(v, 1) for k, v in parts.items()}
    cpu["server_total"] = round(sum(parts.values()), 1)
    cpu["wrk"] = round(wrk_s * 1e6 / n, 1)
    keep = ("requests_per_s", "p50_ms", "p99_ms", "max_ms", "errors")
    return {k: r[k] for k in keep} | {"cpu_us_per_request": cpu, "loadavg_1min": load}


def engine_alone(mix_size: int, sizes: list[int], repeats: int) -> dict[str, Any]:
    """CPU [ms] per batch of the server's engine on batches of the mix (this process,
    one XLA thread per kernel as habjax serve)."""
    from urllib.parse import parse_qsl, urlencode

    from habjax.server_core import ServerLimits, ServerState
    from habjax.server_xla import limit_xla_threads
    from habjax.winds.source import load_wind_source

    threads = limit_xla_threads(1)
    srv = ServerState(
        load_wind_source(str(bs.DAT_DIR)), None, ServerLimits(), 60.0, (32, 256), 1000
    )
    srv.engine.warm_up()
    qs = [dict(parse_qsl(urlencode(q))) for q in bs.request_mix(mix_size)]
    rows = [srv.row(srv.parse(q)) for q in qs]
    rng = random.Random(4)
    out: dict[str, Any] = {"one_xla_thread": threads, "loadavg_1min": os.getloadavg()[0]}
    for size in sizes:
        batches = [rng.sample(rows, size) for _ in range(max(8, 200 // size))]
        best_cpu, best_wall = float("inf"), float("inf")
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            for b in batches:
                srv.engine.run(b)
            best_wall = min(best_wall, (time.perf_counter() - t0) / len(batches))
            best_cpu = min(best_cpu, (time.process_time() - c0) / len(batches))
        out[str(size)] = {
            "cpu_ms_per_batch": round(best_cpu * 1e3, 3),
            "wall_ms_per_batch": round(best_wall * 1e3, 3),
            "cpu_us_per_row": round(best_cpu * 1e6 / size, 1),
        }
        print(
            f"engine alone, batches of {size:3d}: CPU {best_cpu * 1e3:6.2f} ms a batch, "
            f"{best_cpu * 1e6 / size:6.0f} us a row (wall {best_wall * 1e3:.2f} ms)",
            flush=True,
        )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=6.0, help="wrk seconds per run")
    ap.add_argument("--connections", type=int, default=20)
    ap.add_argument("--mix-size", type=int, default=400)
    ap.add_argument("--rounds", type=int, default=2, help="interleaved wrk runs per server")
    ap.add_argument("--sizes", default="1,5,10,20,32", help="engine-alone batch sizes")
    ap.add_argument("--serve-replay", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.serve_replay is not None:
        replay_server(args.serve_replay, args.mix_size)
        return 0
    tmp = Path(tempfile.mkdtemp(prefix="habjax-ceiling-"))
    paths = "\n".join(bs._path(q) for q in bs.request_mix(args.mix_size))
    (tmp / "paths.txt").write_text(paths + "\n")
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(HERE), env.get("PYTHONPATH", "")])
    py = sys.executable
    cmds = {
        "floor": [py, "-m", "uvicorn", "bench_server:floor_app", "--port", "{port}"]
        + ["--http", "httptools", "--no-access-log", "--log-level", "warning"],
        "replay": [py, str(Path(__file__).resolve()), "--serve-replay", "{port}"],
        "habjax": [py, "-m", "habjax.cli", "serve", "--winds", str(bs.DAT_DIR)]
        + ["--port", "{port}"],
    }
    results: dict[str, Any] = {"connections": args.connections, "duration_s": args.duration}
    running: dict[str, tuple[subprocess.Popen, int]] = {}
    try:
        for name, cmd in cmds.items():
            port = bs._free_port()
            cmd = [c.replace("{port}", str(port)) for c in cmd]
            proc = subprocess.Popen(
                cmd, env=env, cwd=HERE, start_new_session=True, stdout=subprocess.DEVNULL,
                stderr=open(tmp / f"{name}.log", "w"),
            )  # fmt: skip
            running[name] = (proc, port)
            bs._wait(f"http://127.0.0.1:{port}{bs._path(bs.request_mix(1)[0])}", proc, 300)
            bs.run_wrk(port, tmp / "paths.txt", 2, args.connections, tmp)  # warm
        for k in range(args.rounds):
            for name, (proc, port) in running.items():
                r = load_run(proc.pid, port, args, tmp)
                results.setdefault(name, []).append(r)
                c = r["cpu_us_per_request"]
                print(
                    f"round {k + 1} {name:7s} {r['requests_per_s']:8.0f} req/s  p50 "
                    f"{r['p50_ms']:6.1f} ms  errors {r['errors']}  CPU us/request: main "
                    f"{c['main']:6.1f}  XLA pool {c['xla_pool']:6.1f}  other threads "
                    f"{c['other_threads']:6.1f}  server {c['server_total']:6.1f}  wrk "
                    f"{c['wrk']:5.1f}  (load {r['loadavg_1min']:.1f})",
                    flush=True,
                )
        with bs.urllib.request.urlopen(f"http://127.0.0.1:{running['habjax'][1]}/api/info") as f:
            info = json.loads(f.read())
        results["habjax_rows_per_batch"] = info["rows"] / max(info["batches"], 1)
        results["habjax_xla_threads"] = info.get("xla_threads")
        print(f"habjax serve: {results['habjax_rows_per_batch']:.1f} rows per engine batch")
    finally:
        for proc, _ in running.values():
            bs._stop(proc)
    sizes = [int(x) for x in args.sizes.split(",")]
    results["engine_alone"] = engine_alone(args.mix_size, sizes, repeats=3)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
