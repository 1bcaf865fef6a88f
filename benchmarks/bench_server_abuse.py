"""``habjax serve`` under overload and abuse, bounded, on loopback (issue 9 item 12).

One ``habjax serve`` process on the GFS winds (``../shared/data/winds/gfs-2026050118z``)
with a small queue (``--max-pending``, default 64 flights here) and a short
``--idle-timeout``; ``wrk`` (Debian ``wrk``) sends ``bench_server.py``'s request mix.
Phases, each ``--duration`` seconds:

1. ``normal``: ``--connections`` (20) connections, the load it is built for.
2. ``overload``: ``--overload-connections`` (400) connections, each with a request
   outstanding: several times the queue bound. The excess must get 503
   ``ServerBusyException`` at once (counted apart from other errors), the rest answered.
3. ``idle_sockets``: ``--idle-sockets`` (500) raw connections opened first (a third
   send nothing, a third half a request head, a third a head whose body never comes),
   then the normal load: throughput must hold, and the server must close every one of
   them within the idle timeout.
4. ``after``: the normal load again: the server recovered (same throughput, no errors).

Reported per phase: requests/s, p50/p99/max latency, 200s, 503s, other errors (non-2xx
other than 503, socket errors, timeouts), RSS of the server before and after; and
whether the process is still alive at the end. Bounded: fixed durations, loopback only,
every process and socket opened here is closed here. Prints a table and writes
``benchmarks/results/bench_server_abuse.json``.

    python benchmarks/bench_server_abuse.py --duration 10
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
from bench_server import (  # noqa: E402
    DAT_DIR,
    _free_port,
    _path,
    _rss_kb,
    _stop,
    _wait,
    request_mix,
)

OUT = HERE / "results" / "bench_server_abuse.json"

# wrk's Lua: the mix's paths at random; 200s, 503s and other statuses counted per thread.
LUA = """
local paths = {}
for line in io.lines("%(paths)s") do paths[#paths + 1] = line end
local threads = {}
setup = function(thread) table.insert(threads, thread) end
init = function(args) n200 = 0; n503 = 0; nother = 0; math.randomseed(%(seed)d) end
request = function() return wrk.format("GET", paths[math.random(#paths)]) end
response = function(status, headers, body)
  if status == 200 then n200 = n200 + 1
  elseif status == 503 then n503 = n503 + 1
  else nother = nother + 1 end
end
done = function(summary, latency, requests)
  local a, b, c = 0, 0, 0
  for _, t in ipairs(threads) do
    a = a + t:get("n200"); b = b + t:get("n503"); c = c + t:get("nother")
  end
  local f = io.open("%(out)s", "w")
  f:write(string.format(
    '{"requests": %%d, "duration_us": %%d, "n200": %%d, "n503": %%d, "nother": %%d, ' ..
    '"connect": %%d, "read": %%d, "write": %%d, "timeout": %%d, "p50_us": %%d, ' ..
    '"p99_us": %%d, "max_us": %%d}',
    summary.requests, summary.duration, a, b, c, summary.errors.connect,
    summary.errors.read, summary.errors.write, summary.errors.timeout,
    latency:percentile(50), latency:percentile(99), latency.max))
  f:close()
end
"""

HEADS = [
    b"",
    b"GET /api/v1/?launch_latitude=38 HTTP/1.1\r\nHost: x\r\n",
    b"POST /api/v1/batch HTTP/1.1\r\nHost: x\r\nContent-Length: 1000\r\n\r\n[",
]


def run_wrk(port: int, tmp: Path, seconds: float, connections: int, tag: str) -> dict:
    out = tmp / f"wrk-{tag}.json"
    script = tmp / f"mix-{tag}.lua"
    script.write_text(LUA % {"paths": tmp / "paths.txt", "seed": 7, "out": out})
    threads = min(2, connections)
    cmd = ["wrk", f"-t{threads}", f"-c{connections}", f"-d{int(seconds)}s", "--timeout", "15s"]
    cmd += ["-s", str(script), f"http://127.0.0.1:{port}"]
    subprocess.run(cmd, check=True, capture_output=True, timeout=seconds + 60)
    r = json.loads(out.read_text())
    dur_s = r["duration_us"] / 1e6
    return {
        "connections": connections,
        "requests": r["requests"],
        "requests_per_s": r["requests"] / dur_s,
        "ok_per_s": r["n200"] / dur_s,
        "p50_ms": r["p50_us"] / 1e3,
        "p99_ms": r["p99_us"] / 1e3,
        "max_ms": r["max_us"] / 1e3,
        "n200": r["n200"],
        "n503": r["n503"],
        "other_errors": r["nother"] + r["connect"] + r["read"] + r["write"] + r["timeout"],
        "error_detail": {k: r[k] for k in ("nother", "connect", "read", "write", "timeout")},
    }


def busy_body(port: int, n: int) -> dict:
    """One POST /api/v1/batch of ``n`` flights (more than the queue holds): its answer."""
    body = json.dumps(request_mix(n, seed=5)).encode()
    req = urllib.request.Request(
        f"http://127.0.0.1:{port}/api/v1/batch", body, {"Content-Type": "application/json"}
    )
    try:
        with urllib.request.urlopen(req, timeout=60) as r:
            return {"status": r.status}
    except urllib.error.HTTPError as err:
        doc = json.loads(err.read())
        return {"status": err.code, "retry_after": err.headers.get("Retry-After"), **doc["error"]}


def idle_sockets(port: int, n: int) -> list[socket.socket]:
    socks = []
    for i in range(n):
        s = socket.create_connection(("127.0.0.1", port), timeout=30)
        s.sendall(HEADS[i % 3])
        socks.append(s)
    return socks


def closed_within(socks: list[socket.socket], limit_s: float) -> tuple[int, float]:
    """How many of ``socks`` the server closed, and when the last one was (s)."""
    t0, n, last = time.monotonic(), 0, 0.0
    for s in socks:
        s.settimeout(max(0.1, limit_s - (time.monotonic() - t0)))
        try:
            if s.recv(64) == b"":
                n += 1
                last = time.monotonic() - t0
        except OSError:
            pass
        s.close()
    return n, last


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=10.0, help="wrk seconds per phase")
    ap.add_argument("--connections", type=int, default=20)
    ap.add_argument("--overload-connections", type=int, default=400)
    ap.add_argument("--idle-sockets", type=int, default=500)
    ap.add_argument("--max-pending", type=int, default=64)
    ap.add_argument("--idle-timeout", type=float, default=3.0)
    ap.add_argument("--start-timeout", type=float, default=300.0)
    args = ap.parse_args(argv)
    if shutil.which("wrk") is None:
        print("bench_server_abuse: needs wrk (apt-get install wrk)", file=sys.stderr)
        return 2
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = args.idle_sockets + args.overload_connections + 256
    if soft < want:
        resource.setrlimit(resource.RLIMIT_NOFILE, (min(want, hard), hard))
    tmp = Path(tempfile.mkdtemp(prefix="habjax-bench-abuse-"))
    mix = request_mix(400)
    (tmp / "paths.txt").write_text("\n".join(_path(q) for q in mix) + "\n")
    port = _free_port()
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    cmd = [sys.executable, "-m", "habjax.cli", "serve", "--winds", str(DAT_DIR)]
    cmd += ["--port", str(port), "--max-pending", str(args.max_pending)]
    cmd += ["--idle-timeout", str(args.idle_timeout)]
    log = open(tmp / "serve.log", "w")
    proc = subprocess.Popen(
        cmd, env=env, cwd=HERE, start_new_session=True, stdout=subprocess.DEVNULL, stderr=log
    )
    res: dict = {
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "max_pending": args.max_pending,
        "idle_timeout_s": args.idle_timeout,
        "phases": {},
    }
    try:
        t0 = time.monotonic()
        _wait(f"http://127.0.0.1:{port}{_path(mix[0])}", proc, args.start_timeout)
        res["start_s"] = time.monotonic() - t0
        res["loadavg_1min_before"] = os.getloadavg()[0]
        phases = res["phases"]
        for name, conns in (("normal", args.connections), ("overload", args.overload_connections)):
            rss0 = _rss_kb(proc.pid) / 1024
            phases[name] = run_wrk(port, tmp, args.duration, conns, name)
            phases[name] |= {"rss_before_mb": rss0, "rss_after_mb": _rss_kb(proc.pid) / 1024}
            print(name, json.dumps(phases[name]), flush=True)
        res["batch_past_the_queue"] = busy_body(port, args.max_pending + 1)
        rss0 = _rss_kb(proc.pid) / 1024
        socks = idle_sockets(port, args.idle_sockets)
        opened = time.monotonic()
        phases["idle_sockets"] = run_wrk(port, tmp, args.duration, args.connections, "idle")
        n_closed, _ = closed_within(socks, args.idle_timeout + 10.0)
        phases["idle_sockets"] |= {
            "sockets": args.idle_sockets,
            "closed_by_server": n_closed,
            "all_closed_after_s": time.monotonic() - opened,
            "rss_before_mb": rss0,
            "rss_after_mb": _rss_kb(proc.pid) / 1024,
        }
        print("idle_sockets", json.dumps(phases["idle_sockets"]), flush=True)
        rss0 = _rss_kb(proc.pid) / 1024
        phases["after"] = run_wrk(port, tmp, args.duration, args.connections, "after")
        phases["after"] |= {"rss_before_mb": rss0, "rss_after_mb": _rss_kb(proc.pid) / 1024}
        res["alive_at_end"] = proc.poll() is None
        res["loadavg_1min_after"] = os.getloadavg()[0]
    finally:
        _stop(proc)
        log.close()
    print(
        f"\nhabjax serve --max-pending {args.max_pending} --idle-timeout {args.idle_timeout:g}"
        f" (start {res.get('start_s', float('nan')):.1f} s, load {res['loadavg_1min_before']:.1f})"
    )
    head = "| phase | conns | req/s | 200/s | p50 [ms] | p99 [ms] | 503s | other errors |"
    print(head + " RSS [MB] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, p in res["phases"].items():
        print(
            f"| {name} | {p['connections']} | {p['requests_per_s']:.0f} | {p['ok_per_s']:.0f} | "
            f"{p['p50_ms']:.1f} | {p['p99_ms']:.1f} | {p['n503']} | {p['other_errors']} | "
            f"{p['rss_before_mb']:.0f} -> {p['rss_after_mb']:.0f} |"
        )
    idle = res["phases"].get("idle_sockets", {})
    print(
        f"idle sockets: {idle.get('closed_by_server')} of {idle.get('sockets')} closed by the "
        f"server; batch past the queue: {res.get('batch_past_the_queue')}; "
        f"alive at the end: {res.get('alive_at_end')}"
    )
    OUT.parent.mkdir(exist_ok=True)
    OUT.write_text(json.dumps(res, indent=1))
    print(f"wrote {OUT}")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0 if res.get("alive_at_end") else 1


if __name__ == "__main__":
    raise SystemExit(main())
