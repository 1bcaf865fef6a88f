"""``habjax serve`` against the real Tawhiri 0.2.0 API, side by side, on loopback.

Both serve the same GFS winds (``../shared/data/winds/gfs-2026050118z``; Tawhiri through
the dataset :mod:`tawhiri_reference` converts, with flat ground at 0 m in place of its
elevation dataset). Tawhiri's own Flask app runs under gunicorn (sync workers, one per
core, as it is deployed); habjax runs ``habjax serve`` (one process: the batcher's
vmapped calls use the second core). The same request mix goes to both (``--mix-size``
distinct requests, drawn at random by ``wrk``'s Lua script): 45 % ground launches, 25 %
ascending in flight (2-25 km), 25 % descent-only at 1-30 km (SondeHub's
``burst_altitude = launch_altitude + 0.05``), 5 % floats each with its own stop time.
``wrk`` (Debian package ``wrk``) drives ``--connections`` connections for
``--duration`` seconds per server; reported: requests/s, p50/p99/max latency, errors
(non-2xx, socket errors, timeouts), the server's CPU time per request (all its processes
and threads, from ``/proc``: steadier than requests/s under another load), RSS of the
server processes before and after.
Every server is started and warmed (``--warmup`` seconds of the same load) first, then
measured in ``--rounds`` interleaved rounds (the shared machine's load drifts; each
server meets it in every round); a server's row is its best round, the ratio to Tawhiri
is also given per round. The servers: the HTTP floor, a do-nothing ASGI app under
uvicorn (:func:`floor_app`, a fixed body of a typical answer's size), the most any
uvicorn server can answer here under the same load; Tawhiri; ``habjax serve`` (one per
``--habjax-workers`` value; ``--ref-root`` adds another checkout's, for an A/B). Then
the batch endpoint: ``POST /api/v1/batch`` with ``--batch`` live flights (mixed
ascending and descent-only), the wall time of each of ``--batch-repeats`` calls.

Bounded: loopback only, fixed durations, every process started here is stopped here.
Prints a table and writes ``benchmarks/results/bench_server.json``.

    python benchmarks/bench_server.py --duration 15
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
DAT_DIR = ROOT.parent / "shared" / "data" / "winds" / "gfs-2026050118z"
OUT = HERE / "results" / "bench_server.json"
T0_POSIX = 1777658400  # 2026-05-01T18:00:00Z, the first GFS time

LUA = """
local paths = {}
for line in io.lines("%(paths)s") do paths[#paths + 1] = line end
math.randomseed(%(seed)d)
request = function()
  return wrk.format("GET", paths[math.random(#paths)])
end
done = function(summary, latency, requests)
  local f = io.open("%(out)s", "w")
  f:write(string.format(
    '{"requests": %%d, "duration_us": %%d, "non_2xx": %%d, "connect": %%d, "read": %%d, ' ..
    '"write": %%d, "timeout": %%d, "status": %%d, "p50_us": %%d, "p99_us": %%d, ' ..
    '"max_us": %%d, "mean_us": %%f}',
    summary.requests, summary.duration, summary.errors.status, summary.errors.connect,
    summary.errors.read, summary.errors.write, summary.errors.timeout, summary.errors.status,
    latency:percentile(50), latency:percentile(99), latency.max, latency.mean))
  f:close()
end
"""


def _iso(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))


def request_mix(n: int, seed: int = 1) -> list[dict[str, str]]:
    """``n`` Tawhiri queries of the mix (see the module docstring), inside the winds."""
    rng = random.Random(seed)
    out = []
    for i in range(n):
        lat = rng.uniform(31.0, 45.0)
        lon = rng.uniform(277.0, 289.0)
        t = T0_POSIX + 60 * rng.randrange(0, 12 * 60)
        q = {
            "launch_latitude": f"{lat:.4f}",
            "launch_longitude": f"{lon:.4f}",
            "launch_datetime": _iso(t),
            "ascent_rate": f"{rng.uniform(4.0, 6.0):.2f}",
        }
        kind = i % 20
        if kind < 9:  # ground launch
            q |= {"launch_altitude": "0", "burst_altitude": f"{rng.uniform(25e3, 33e3):.0f}"}
            q["descent_rate"] = f"{rng.uniform(4.0, 7.0):.2f}"
        elif kind < 14:  # ascending in flight
            alt = rng.uniform(2e3, 25e3)
            q |= {"launch_altitude": f"{alt:.0f}", "burst_altitude": f"{alt + 8e3:.0f}"}
            q["descent_rate"] = f"{rng.uniform(4.0, 7.0):.2f}"
        elif kind < 19:  # descent-only (SondeHub's convention)
            alt = round(rng.uniform(1e3, 30e3), 1)
            q |= {"launch_altitude": f"{alt:.1f}", "burst_altitude": f"{alt + 0.05:.2f}"}
            q["descent_rate"] = f"{rng.uniform(4.0, 7.0):.2f}"
        else:  # float with its own stop time
            q |= {"launch_altitude": "0", "profile": "float_profile"}
            q["float_altitude"] = f"{rng.uniform(12e3, 20e3):.0f}"
            q["stop_datetime"] = _iso(t + 60 * rng.randrange(150, 300))
        out.append(q)
    return out


def _path(q: dict[str, str]) -> str:
    return "/api/v1/?" + urllib.parse.urlencode(q)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _tree(pid: int) -> set[int]:
    """A process and all its descendants (from /proc)."""
    kids = {pid}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) in kids:
            kids.add(int(stat.parent.name))
    return kids


def _cpu_s(pids: set[int]) -> float:
    """CPU time [s] (user + system, all threads) used so far by the processes ``pids``."""
    ticks = 0
    for p in pids:
        try:
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        ticks += int(fields[11]) + int(fields[12])
    return ticks / os.sysconf("SC_CLK_TCK")


def _rss_kb(pid: int) -> int:
    """Resident memory [KiB] of a process and all its descendants (from /proc)."""
    total = 0
    for p in _tree(pid):
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1])
        except OSError:
            pass
    return total


def _wait(url: str, proc: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode} before answering {url}")
        try:
            with urllib.request.urlopen(url, timeout=5) as r:
                if r.status == 200:
                    return
        except OSError:
            time.sleep(0.5)
    raise RuntimeError(f"no answer from {url} within {timeout_s} s")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def tawhiri_wsgi() -> Any:
    """Tawhiri 0.2.0's Flask app on the converted GFS dataset with flat ground at 0 m
    (gunicorn factory: ``bench_server:tawhiri_wsgi()``; dataset dir in
    ``$HABJAX_TAWHIRI_DS``)."""
    import tawhiri.api as api
    import tawhiri_reference as tr

    flat = tr._FlatGround(0.0)
    api.ruaumoko_ds = lambda: flat
    api.app.config["WIND_DATASET_DIR"] = os.environ["HABJAX_TAWHIRI_DS"]
    return api.app


#: The size [bytes] of a typical habjax answer to the mix (the floor's fixed body).
FLOOR_BODY = b"{" + b" " * 12700 + b"}"


async def floor_app(scope: dict, receive: Any, send: Any) -> None:
    """The HTTP floor: a do-nothing ASGI app under the same uvicorn settings as ``habjax
    serve`` (httptools, uvloop, no access log) that answers every request with a fixed
    body of a typical answer's size. No predictor served through uvicorn can answer the
    mix faster than this on the same machine, under the same load."""
    if scope["type"] != "http":
        return
    head = [(b"content-type", b"application/json")]
    head.append((b"content-length", str(len(FLOOR_BODY)).encode()))
    await send({"type": "http.response.start", "status": 200, "headers": head})
    await send({"type": "http.response.body", "body": FLOOR_BODY})


def run_wrk(port: int, paths: Path, seconds: float, connections: int, tmp: Path) -> dict:
    out = tmp / f"wrk-{port}.json"
    script = tmp / f"mix-{port}.lua"
    script.write_text(LUA % {"paths": paths, "seed": 7, "out": out})
    cmd = ["wrk", "-t2", f"-c{connections}", f"-d{int(seconds)}s", "--timeout", "10s"]
    cmd += ["-s", str(script), f"http://127.0.0.1:{port}"]
    subprocess.run(cmd, check=True, capture_output=True, timeout=seconds + 60)
    r = json.loads(out.read_text())
    errors = r["non_2xx"] + r["connect"] + r["read"] + r["write"] + r["timeout"]
    return {
        "requests": r["requests"],
        "requests_per_s": r["requests"] / (r["duration_us"] / 1e6),
        "p50_ms": r["p50_us"] / 1e3,
        "p99_ms": r["p99_us"] / 1e3,
        "max_ms": r["max_us"] / 1e3,
        "errors": errors,
        "error_detail": {k: r[k] for k in ("non_2xx", "connect", "read", "write", "timeout")},
    }


def _wait_workers(port: int, workers: int, proc: subprocess.Popen, deadline: float) -> None:
    """Wait until ``workers`` distinct processes have answered ``/api/info`` (a uvicorn
    worker accepts connections only once its start-up, the warm-up, is done)."""
    pids: set[int] = set()
    while len(pids) < workers:
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"{len(pids)} of {workers} workers answered before the deadline")
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/info", timeout=5) as r:
                pids.add(int(json.loads(r.read())["pid"]))
        except OSError:
            pass
        time.sleep(0.05)


def start_server(
    name: str, cmd: list[str], env: dict, port: int, args: Any, tmp: Path, workers: int = 1
) -> dict:
    """Start one server, wait for its first answer (from each of its ``workers``
    processes), warm it with ``--warmup`` seconds of
    the same load (Tawhiri's workers map the dataset, habjax's programs are compiled at
    start-up) and return its handle."""
    probe = _path(request_mix(1)[0])
    proc = subprocess.Popen(
        cmd,
        env=env,
        cwd=HERE,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=open(tmp / f"{name}.log", "w"),
    )
    try:
        t0 = time.monotonic()
        _wait(f"http://127.0.0.1:{port}{probe}", proc, args.start_timeout)
        if workers > 1:  # every worker process warm (each compiles or loads its programs)
            _wait_workers(port, workers, proc, t0 + args.start_timeout)
        start_s = time.monotonic() - t0
        rss0 = _rss_kb(proc.pid)
        if args.warmup > 0:
            run_wrk(port, tmp / "paths.txt", args.warmup, args.connections, tmp)
    except BaseException:
        _stop(proc)
        raise
    return {"proc": proc, "port": port, "start_s": start_s, "rss_before_mb": rss0 / 1024}


def measure(srv: dict, args: Any, tmp: Path) -> dict:
    """One ``wrk`` run of ``--duration`` seconds against a started server."""
    load = os.getloadavg()[0]
    pids = _tree(srv["proc"].pid)
    cpu0 = _cpu_s(pids)
    res = run_wrk(srv["port"], tmp / "paths.txt", args.duration, args.connections, tmp)
    # The server's CPU per request (all its processes and threads): steadier than the
    # requests/s on a shared machine, where another load takes cores at random.
    cpu_us = (_cpu_s(pids) - cpu0) * 1e6 / max(res["requests"], 1)
    return res | {"loadavg_1min_before": load, "server_cpu_us_per_request": cpu_us}


def bench_batch(port: int, args: Any) -> dict:
    """Wall time of ``POST /api/v1/batch`` with ``args.batch`` live flights."""
    mix = [q for q in request_mix(4 * args.batch, seed=3) if q.get("profile") != "float_profile"]
    body = json.dumps(mix[: args.batch]).encode()
    times, n_ok = [], 0
    for _ in range(args.batch_repeats):
        req = urllib.request.Request(
            f"http://127.0.0.1:{port}/api/v1/batch", body, {"Content-Type": "application/json"}
        )
        t0 = time.perf_counter()
        with urllib.request.urlopen(req, timeout=120) as r:
            data = r.read()
        times.append(time.perf_counter() - t0)
        docs = json.loads(data)
        n_ok = sum("prediction" in d for d in docs)
    return {"flights": args.batch, "answered": n_ok, "wall_s": times, "best_s": min(times)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=15.0, help="wrk seconds per server")
    ap.add_argument("--connections", type=int, default=20)
    ap.add_argument("--mix-size", type=int, default=400, help="distinct requests in the mix")
    ap.add_argument("--tawhiri-workers", type=int, default=2, help="gunicorn sync workers")
    ap.add_argument(
        "--habjax-workers",
        default="1,2",
        help="habjax serve --workers: one server per comma-separated value (default 1,2)",
    )
    ap.add_argument(
        "--ref-root",
        default=None,
        help="another checkout's root: its habjax serve runs too, as habjax_ref (A/B)",
    )
    ap.add_argument("--rounds", type=int, default=2, help="wrk runs per server, interleaved")
    ap.add_argument("--warmup", type=float, default=3.0, help="wrk seconds before measuring")
    ap.add_argument("--batch", type=int, default=1000, help="flights per batch call")
    ap.add_argument("--batch-repeats", type=int, default=5)
    ap.add_argument("--start-timeout", type=float, default=300.0)
    ap.add_argument("--only", default=None, help="comma-separated: floor, tawhiri, habjax")
    args = ap.parse_args(argv)
    if shutil.which("wrk") is None:
        print("bench_server: needs wrk (apt-get install wrk)", file=sys.stderr)
        return 2
    import tawhiri_reference as tr

    ds = tr.convert_dat_to_tawhiri(DAT_DIR)
    tmp = Path(tempfile.mkdtemp(prefix="habjax-bench-server-"))
    (tmp / "paths.txt").write_text("\n".join(_path(q) for q in request_mix(args.mix_size)) + "\n")
    env = dict(os.environ, HABJAX_TAWHIRI_DS=str(ds), JAX_PLATFORMS="cpu")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(HERE), env.get("PYTHONPATH", "")])
    results: dict[str, Any] = {
        "mix": {
            "size": args.mix_size,
            "ground": 0.45,
            "ascending": 0.25,
            "descent": 0.25,
            "float": 0.05,
        },
        "connections": args.connections,
        "duration_s": args.duration,
        "cpus": os.cpu_count(),
    }
    servers = {
        "floor": [
            sys.executable,
            "-m",
            "uvicorn",
            "bench_server:floor_app",
            "--port",
            "{port}",
            "--http",
            "httptools",
            "--no-access-log",
            "--log-level",
            "warning",
        ],
        "tawhiri": [
            sys.executable,
            "-m",
            "gunicorn",
            "-w",
            str(args.tawhiri_workers),
            "-b",
            "127.0.0.1:{port}",
            "--log-level",
            "warning",
            "bench_server:tawhiri_wsgi()",
        ],
    }
    for w in (int(x) for x in str(args.habjax_workers).split(",")):
        servers["habjax" if w == 1 else f"habjax_w{w}"] = [
            sys.executable,
            "-m",
            "habjax.cli",
            "serve",
            "--winds",
            str(DAT_DIR),
            "--port",
            "{port}",
            "--workers",
            str(w),
        ]
    envs = {name: env for name in servers}
    if args.ref_root:
        servers["habjax_ref"] = list(servers["habjax"])
        ref = Path(args.ref_root).resolve()
        envs["habjax_ref"] = env | {"PYTHONPATH": os.pathsep.join([str(ref), str(HERE)])}
    only = set(args.only.split(",")) if args.only else None
    running: dict[str, dict] = {}
    try:
        for name, cmd in servers.items():
            if only and name.split("_")[0] not in only:
                continue
            port = _free_port()
            cmd = [c.replace("{port}", str(port)) for c in cmd]
            print(f"== {name}: {' '.join(cmd[1:4])} ... (start, warm-up)", flush=True)
            workers = int(cmd[cmd.index("--workers") + 1]) if "--workers" in cmd else 1
            running[name] = start_server(name, cmd, envs[name], port, args, tmp, workers)
        # Rounds interleave the servers (the machine's load drifts; every server meets
        # it in each round); each server's row is its best round.
        for k in range(args.rounds):
            for name, srv in running.items():
                r = measure(srv, args, tmp)
                results.setdefault(name, {"rounds": []})["rounds"].append(r)
                print(
                    f"round {k + 1} {name:10s} {r['requests_per_s']:8.1f} req/s  p50 "
                    f"{r['p50_ms']:7.1f} ms  p99 {r['p99_ms']:7.1f} ms  max {r['max_ms']:7.1f} ms"
                    f"  errors {r['errors']}  CPU {r['server_cpu_us_per_request']:6.0f} us/request"
                    f"  (load {r['loadavg_1min_before']:.1f})",
                    flush=True,
                )
        for name, srv in running.items():
            res = results[name]
            best = max(res["rounds"], key=lambda r: r["requests_per_s"])
            res |= best | {
                "start_s": srv["start_s"],
                "rss_before_mb": srv["rss_before_mb"],
                "rss_after_mb": _rss_kb(srv["proc"].pid) / 1024,
                "errors_all_rounds": sum(r["errors"] for r in res["rounds"]),
                "max_ms_all_rounds": max(r["max_ms"] for r in res["rounds"]),
                "server_cpu_us_per_request_min": min(
                    r["server_cpu_us_per_request"] for r in res["rounds"]
                ),
            }
            if name == "habjax":
                res["batch"] = bench_batch(srv["port"], args)
    finally:
        for srv in running.values():
            _stop(srv["proc"])
    for name in running:
        r = results[name]
        print(
            f"{name:10s} {r['requests_per_s']:8.1f} req/s (best of {args.rounds})  p50 "
            f"{r['p50_ms']:7.1f} ms  p99 {r['p99_ms']:7.1f} ms  max (all rounds) "
            f"{r['max_ms_all_rounds']:7.1f} ms  errors (all rounds) {r['errors_all_rounds']}  "
            f"CPU (min) {r['server_cpu_us_per_request_min']:.0f} us/request  "
            f"RSS {r['rss_before_mb']:.0f} -> {r['rss_after_mb']:.0f} MB  "
            f"(start {r['start_s']:.1f} s)",
            flush=True,
        )
    if "habjax" in results:
        b = results["habjax"]["batch"]
        print(
            f"batch: {b['answered']}/{b['flights']} flights, best {b['best_s']:.3f} s, "
            f"all {[round(x, 3) for x in b['wall_s']]}"
        )
    if "habjax" in results and "tawhiri" in results:
        ratio = results["habjax"]["requests_per_s"] / results["tawhiri"]["requests_per_s"]
        results["speedup"] = ratio
        per_round = [
            h["requests_per_s"] / t["requests_per_s"]
            for h, t in zip(results["habjax"]["rounds"], results["tawhiri"]["rounds"], strict=True)
        ]
        results["speedup_per_round"] = per_round
        print(
            f"habjax / tawhiri requests/s: {ratio:.1f}x (best rounds); per round "
            f"{', '.join(f'{x:.1f}x' for x in per_round)}"
        )
        for name in running:
            if name.startswith("habjax_w"):
                x = results[name]["requests_per_s"] / results["tawhiri"]["requests_per_s"]
                results[f"speedup_{name}"] = x
                print(f"{name} / tawhiri requests/s: {x:.1f}x (best rounds)")
    if "floor" in results and "tawhiri" in results:
        bound = results["floor"]["requests_per_s"] / results["tawhiri"]["requests_per_s"]
        results["floor_over_tawhiri"] = bound
        print(f"HTTP floor (do-nothing uvicorn app) / tawhiri requests/s: {bound:.1f}x")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(results, indent=2) + "\n")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
