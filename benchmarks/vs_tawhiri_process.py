"""Whole processes against Tawhiri 0.2.0 in the same run (issue 12's whole-process goals).

Run from the repository root: ``python benchmarks/vs_tawhiri_process.py [--rounds N]
[--members M] [--physics-members P] [--no-physics]``. Interleaved rounds of

* Tawhiri 0.2.0's solve (``tawhiri_reference.run_tawhiri``: its own model chain and
  RK4 solver on the shared GFS ``.dat`` converted to its dataset, the launches of
  ``tawhiri_reference.EXAMPLE_LAUNCHES``; per solve: the median over the launches of
  each one's best of ``--tawhiri-repeats``), times 10^5: what 10^5 Tawhiri solves cost
  (its process start-up and dataset opening not counted, in its favour);
* ``habjax predict --members M`` (default 10^5; constant rates, CLI defaults, JSON to
  stdout) as a user runs it: a whole fresh process with warm caches (one priming run
  first, in a temporary ``HABJAX_CACHE_DIR``), wall and CPU time (user + system, every
  thread);
* ``habjax predict --members P`` (default 10^4) with ``--profile physics`` and the
  vehicle of ``bench_startup.PHYSICS`` (CLI defaults otherwise), against ASTRA's
  0.52 s per Monte Carlo trajectory (issue 12's figure).

``--ref-root DIR`` (another checkout, e.g. ``git worktree add --detach /tmp/base
COMMIT``) also runs every habjax command from that tree in each round, right after this
tree's, with its own warm cache directory: the A/B of a change, as the ratio of the
two trees' minima (``summary.ref``).

Goals (issue 12): the 10^5-member process in at most 1/20 of 10^5 Tawhiri solves, the
10^4 physics process in at most 5 s (>= 1000x ASTRA). Prints the ratios (min of the
rounds; the load average with each) and writes ``benchmarks/results/vs_tawhiri_process.json``.
Needs Tawhiri (see ``tawhiri_reference.py``) and ``../shared/data``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

import bench_startup  # noqa: E402
import tawhiri_reference as tr  # noqa: E402
from bench_startup import GFS, LAUNCH, PHYSICS, _env, _fresh, _run, provenance  # noqa: E402

OUT = REPO / "benchmarks" / "results" / "vs_tawhiri_process.json"
ASTRA_S_PER_TRAJECTORY = 0.52  # issue 12: ASTRA's Monte Carlo trajectory on these cores
TAWHIRI_SOLVES = 100_000


def _tawhiri_solve_s(dat: Path, repeats: int) -> float:
    runs = tr.run_tawhiri(tr.EXAMPLE_LAUNCHES, dat, repeats=repeats)
    return float(statistics.median(min(r.wall_times_s) for r in runs))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--members", type=int, default=100_000)
    ap.add_argument("--physics-members", type=int, default=10_000)
    ap.add_argument("--no-physics", action="store_true", help="skip the physics process")
    ap.add_argument("--tawhiri-repeats", type=int, default=5)
    ap.add_argument(
        "--ref-root",
        type=Path,
        default=None,
        help="another checkout whose habjax runs beside this one's in every round (A/B)",
    )
    args = ap.parse_args()
    if not GFS.exists():
        print(f"vs_tawhiri_process: {GFS} not found", file=sys.stderr)
        return 2
    dat = tr.convert_dat_to_tawhiri(GFS)
    commands = {"members": [*LAUNCH, "--members", str(args.members)]}
    if not args.no_physics:
        commands["physics"] = [*LAUNCH, "--members", str(args.physics_members), *PHYSICS]
    load0 = os.getloadavg()
    cache = _fresh()
    rounds: list[dict[str, Any]] = []
    trees = {"": REPO} | ({"ref_": args.ref_root.resolve()} if args.ref_root else {})
    try:
        bench_startup._PYCACHE = cache / "pycache"  # bytecode cached, as an installed package
        envs = {t: _env(cache / f"{t}cache") | {"PYTHONPATH": str(r)} for t, r in trees.items()}
        for t, root in trees.items():
            os.makedirs(cache / f"{t}cache", mode=0o700)
            for extra in commands.values():  # prime: wind grid, kept programs, bytecode
                _run([sys.executable, "-m", "habjax.cli", "predict", *extra], envs[t], root)
        for i in range(args.rounds):
            row: dict[str, Any] = {"tawhiri_solve_s": _tawhiri_solve_s(dat, args.tawhiri_repeats)}
            for name, extra in commands.items():
                for t, root in trees.items():  # this tree, then the reference, alternately
                    cmd = [sys.executable, "-m", "habjax.cli", "predict", *extra]
                    r = _run(cmd, envs[t], root)
                    row[t + name] = {"wall_s": r.wall, "cpu_s": r.cpu}
            row["loadavg"] = os.getloadavg()[0]
            rounds.append(row)
            print(
                f"round {i + 1}: Tawhiri {row['tawhiri_solve_s'] * 1e3:.3f} ms/solve, "
                + ", ".join(
                    f"{t}{n} {row[t + n]['wall_s']:.2f} s (CPU {row[t + n]['cpu_s']:.2f})"
                    for n in commands
                    for t in trees
                )
                + f", load {row['loadavg']:.1f}",
                flush=True,
            )
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    load1 = os.getloadavg()
    tw = min(r["tawhiri_solve_s"] for r in rounds)
    tw_total = tw * TAWHIRI_SOLVES
    summary: dict[str, Any] = {"tawhiri_solve_s": tw, "tawhiri_1e5_solves_s": tw_total}
    for name in commands:
        walls = [r[name]["wall_s"] for r in rounds]
        cpus = [r[name]["cpu_s"] for r in rounds]
        summary[name] = {
            "min_s": min(walls),
            "median_s": statistics.median(walls),
            "cpu_min_s": min(cpus),
            "cpu_median_s": statistics.median(cpus),
        }
    if args.ref_root:
        summary["ref"] = {"root": str(args.ref_root)}
        for name in commands:
            walls = [r["ref_" + name]["wall_s"] for r in rounds]
            ratio = summary[name]["min_s"] / min(walls)
            summary["ref"][name] = {"min_s": min(walls), "median_s": statistics.median(walls)}
            summary["ref"][name]["this_over_ref"] = ratio
            print(
                f"{name}: this tree {summary[name]['min_s']:.2f} s, {args.ref_root} "
                f"{min(walls):.2f} s (min of {len(walls)}): ratio {ratio:.3f}"
            )
    m = summary["members"]
    # Tawhiri's 10^5 solves against habjax's 10^5-member process, scaled to 10^5 members
    m["speedup_vs_tawhiri"] = tw_total * (args.members / TAWHIRI_SOLVES) / m["min_s"]
    m["goal"] = ">= 20x (issue 12)"
    print(f"Tawhiri 0.2.0: {tw * 1e3:.3f} ms per solve (best round): 10^5 solves {tw_total:.1f} s")
    print(
        f"habjax predict --members {args.members}: {m['min_s']:.2f} s whole process (median "
        f"{m['median_s']:.2f}, CPU {m['cpu_min_s']:.2f}): {m['speedup_vs_tawhiri']:.1f}x "
        "Tawhiri (goal >= 20x)"
    )
    if "physics" in summary:
        p = summary["physics"]
        p["speedup_vs_astra"] = ASTRA_S_PER_TRAJECTORY * args.physics_members / p["min_s"]
        p["goal"] = "<= 5 s, >= 1000x ASTRA (issue 12)"
        print(
            f"habjax predict --members {args.physics_members} --profile physics: "
            f"{p['min_s']:.2f} s whole process (median {p['median_s']:.2f}, CPU "
            f"{p['cpu_min_s']:.2f}; goal <= 5 s): {p['speedup_vs_astra']:.0f}x ASTRA's "
            f"{ASTRA_S_PER_TRAJECTORY} s per trajectory"
        )
    result = {
        **provenance("vs_tawhiri_process"),
        "members": args.members,
        "physics_members": None if args.no_physics else args.physics_members,
        "commands": {n: ["habjax", "predict", *c] for n, c in commands.items()},
        "loadavg_start": load0,
        "loadavg_end": load1,
        "rounds": rounds,
        "summary": summary,
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    tmp = OUT.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    tmp.replace(OUT)
    print(f"wrote {OUT} (load average {load0[0]:.1f} at start, {load1[0]:.1f} at end)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
