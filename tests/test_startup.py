"""Lean imports, the persistent compile cache and the kept flight programs
(:mod:`habjax.aot`) of the `habjax` command."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from tests.conftest import REPO_ROOT, SHARED_DATA, require_path

HEAVY = ("jax", "xarray", "cfgrib", "pandas", "matplotlib", "fastapi", "scipy", "uvicorn")


def _modules_after(code: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", f"{code}\nimport sys, json; print(json.dumps(sorted(sys.modules)))"],
        capture_output=True,
        text=True,
        check=True,
        cwd=REPO_ROOT,
        timeout=120,
    ).stdout
    return set(json.loads(out.strip().splitlines()[-1]))


def test_cli_and_fetch_modules_import_nothing_heavy() -> None:
    mods = _modules_after("import habjax.cli, habjax.cli.winds, habjax.winds.fetch")
    assert not [m for m in HEAVY if m in mods]


def test_building_the_parser_imports_nothing_heavy() -> None:
    """``habjax --help`` builds every sub-command's flags (choices read lazily,
    ``Uncertainty`` and the wind kinds from jax-free modules)."""
    mods = _modules_after("from habjax.cli import build_parser\nbuild_parser()")
    assert not [m for m in HEAVY if m in mods]


#: Every sub-command's help, with the actions below it (``predict --from-telemetry``
#: is the live-flight parser of habjax.cli.live).
HELPS = (
    "",
    "predict",
    "predict --from-telemetry LOG",
    "batch",
    "serve",
    "fit",
    "bench",
    "winds",
    "winds fetch",
    "winds list",
    "winds cache",
    "terrain",
    "terrain fetch",
    "terrain list",
)


def test_every_subcommands_help_imports_nothing_heavy() -> None:
    """``habjax CMD --help`` answers without jax (nor xarray, scipy, ...): each help is
    run in one process, and the heavy modules are checked after each."""
    code = (
        "import sys, io, json, contextlib\n"
        "from habjax.cli import main\n"
        f"heavy = {HEAVY!r}\n"
        f"for cmd in {HELPS!r}:\n"
        "    with contextlib.redirect_stdout(io.StringIO()) as out:\n"
        "        rc = main([*cmd.split(), '--help'])\n"
        "    assert rc == 0 and 'usage:' in out.getvalue(), (cmd, rc)\n"
        "    found = [m for m in heavy if m in sys.modules]\n"
        "    assert not found, f'habjax {cmd} --help imported {found}'\n"
        "print('ok')"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO_ROOT, timeout=120
    )
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


def test_catalogue_is_the_physics_modules_tables() -> None:
    """The jax-free names the help lists are the ones the engine and the fit use."""
    from habjax import balloon, catalogue, drag, parachute
    from habjax.fit import segments
    from habjax.io import formats
    from habjax.terrain import load

    assert balloon.GASES is catalogue.GASES
    assert list(balloon.BALLOONS) == list(catalogue.BALLOON_CATALOGUE)
    assert parachute.PARACHUTE_TYPES is catalogue.PARACHUTE_TYPES
    assert drag.BALLOON_MODELS is catalogue.BALLOON_MODELS
    assert formats.FORMATS is catalogue.FORMATS
    assert (segments.CD_MODELS, segments.CDA_MODELS) == (
        catalogue.CD_MODELS,
        catalogue.CDA_MODELS,
    )
    assert load.DEFAULT_RADIUS_KM == catalogue.TERRAIN_RADIUS_KM


def test_prediction_path_skips_plotting_server_and_scipy() -> None:
    mods = _modules_after("import habjax.prediction, habjax.io.formats, habjax.winds.cache")
    assert "jax" in mods
    assert not [m for m in ("matplotlib", "fastapi", "uvicorn", "scipy", "xarray") if m in mods]


#: A child that runs ``habjax predict`` (``cli._main`` as ``cli.main`` calls it: the
#: kept programs loaded ahead, :func:`habjax.aot.prefetch`) and reports every program
#: jax lowered to MLIR (a compile, or a persistent-cache look-up: each needs the
#: lowering first), the modules imported by the end and the kept programs' counters.
_WATCHED_PREDICT = (
    "import contextlib, io, json, sys\n"
    "from habjax.startup import import_jax; import_jax()\n"
    "import jax.monitoring\n"
    "lowered = []\n"
    "jax.monitoring.register_event_duration_secs_listener(\n"
    "    lambda e, d, **k: lowered.append(e) if e.endswith('jaxpr_to_mlir_module_duration')"
    " else None)\n"
    "import habjax.cli\n"
    "with contextlib.redirect_stdout(io.StringIO()) as out:\n"
    "    rc = habjax.cli._main(sys.argv[1:], prefetch=True)\n"
    "from habjax import aot, ensemble, prediction\n"
    "print(json.dumps({'rc': rc, 'lowered': len(lowered), 'modules': sorted(sys.modules),"
    " 'out': out.getvalue(), 'devices': len(jax.devices()), 'ahead': sorted(aot._prefetched),"
    " 'kept': [prediction._simulate_jit.stats, ensemble._chunk_kept.stats]}))"
)


def _python(code: str, args: list[str], env: dict[str, str]) -> str:
    """``python -c code *args`` in the repository; its stdout (it must exit 0)."""
    child = subprocess.run(
        [sys.executable, "-c", code, *args],
        env=env,
        capture_output=True,
        text=True,
        cwd=REPO_ROOT,
        timeout=600,
    )
    assert child.returncode == 0, child.stderr[-2000:]
    return child.stdout


def _watched_predict(args: list[str], env: dict[str, str]) -> dict:
    got = json.loads(_python(_WATCHED_PREDICT, ["predict", *args], env).strip().splitlines()[-1])
    assert got["rc"] == 0
    return got


#: Not on the path of a prediction written as JSON (a PNG imports matplotlib).
NOT_ON_PREDICT = ("matplotlib", "PIL", "scipy", "xarray", "pandas", "cfgrib", "fastapi", "uvicorn")


def test_warm_predict_on_gfs_lowers_no_program_and_imports_no_plotting_or_io_stack(
    tmp_path: Path,
) -> None:
    """A warm ``habjax predict --members`` on a ``.dat`` GFS (the wind grid memory-mapped
    from the cache, JSON out; two chunks on two CPU devices, ``HABJAX_CPU_DEVICES=2``,
    as on a 2-core machine) runs the nominal flight's and each device's chunk programs
    loaded from the kept executables and builds its inputs on the host (the second
    device's inputs are the first's memory, :func:`habjax.ensemble._on_device`): jax lowers nothing
    (before the host-built scalars and key, four little conversion and seeding programs
    were lowered and looked up, 0.1-0.3 s), the summary (dispersion, water probability)
    is NumPy, and neither plotting nor scipy, xarray, pandas, cfgrib or the server is
    imported. (The deterministic run on the embedded winds:
    :func:`test_compile_cache_is_on_by_default_and_can_be_turned_off`; the physics
    profile's set-up: checked here too, on the same warm grid.)"""
    args = ["--launch-latitude", "38", "--launch-longitude", "-76", "--no-progress"]
    args += ["--members", "128", "--chunk-size", "64"]
    args += ["--launch-datetime", "2026-05-01T19:00:00Z"]
    args += ["--winds", str(require_path(SHARED_DATA / "winds" / "gfs-2026050118z"))]
    env = {k: v for k, v in os.environ.items() if not k.startswith("HABJAX_NO_")}
    env["HABJAX_CACHE_DIR"] = str(tmp_path)
    env["HABJAX_CPU_DEVICES"] = "2"
    prime = subprocess.run(
        [sys.executable, "-m", "habjax.cli", "predict", *args],
        env=env,
        capture_output=True,
        timeout=600,
    )
    assert prime.returncode == 0, prime.stderr[-2000:]
    got = _watched_predict(args, env)
    assert got["out"].encode() == prime.stdout  # the same bytes
    assert got["devices"] == 2
    assert got["lowered"] == 0
    # the prime run's hint: the nominal flight's and both devices' chunk programs were
    # loaded ahead (a background thread, during the imports) and every one was used
    nominal, chunks = got["kept"]
    assert nominal == {"compiled": 0, "loaded": 1, "stored": 0, "prefetched": 1}
    assert chunks == {"compiled": 0, "loaded": 2, "stored": 0, "prefetched": 2}
    assert got["ahead"] == []
    assert not [m for m in NOT_ON_PREDICT if m in got["modules"]]
    _physics_setup_lowers_nothing_when_warm(args[args.index("--winds") + 1], env)


#: Builds a physics flight's engine inputs (the launch air, the fill, the parachute, the
#: flight-time bound's burst altitude, ascent and descent speeds) and reports how many
#: programs jax lowered doing it.
_PHYSICS_BUILD = (
    "from habjax.startup import import_jax; import_jax()\n"
    "import sys, jax.monitoring\n"
    "from habjax import cache\n"
    "cache.enable_compilation_cache()\n"
    "lowered = []\n"
    "jax.monitoring.register_event_duration_secs_listener(\n"
    "    lambda e, d, **k: lowered.append(e) if e.endswith('jaxpr_to_mlir_module_duration')"
    " else None)\n"
    "import habjax\n"
    "from habjax.build_flight import build\n"
    "from habjax.winds.load import load_winds\n"
    "w = load_winds(sys.argv[1], cache=True, time_range_posix_s=(1777658400.0, 1777694400.0))\n"
    "f = habjax.Flight(profile='physics', balloon='k1500', gas='hydrogen', neck_lift_kg=3.4,\n"
    "    payload_mass_kg=2.0, parachute='hemispherical', parachute_diameter_m=1.5)\n"
    "b = build(habjax.Launch(38.0, -76.0, time='2026-05-01T19:00:00Z'), f, w)\n"
    "print(len(lowered), 'scipy' in sys.modules, b.info['gas_moles'], b.info['parachute_cda_m2'])"
)


def _physics_setup_lowers_nothing_when_warm(gfs: str, env: dict[str, str]) -> None:
    """The physics profile's set-up on the GFS grid, in a second process, lowers no
    program (it lowered ~70 eager ops before: the launch air's wind look-up, Sutherland's
    law, the parachute's area, the time bound's US76 calls; about 1 s of a warm
    ``habjax predict --profile physics``), and gives the same fill and parachute."""
    outs = []
    for _ in range(2):
        outs.append(_python(_PHYSICS_BUILD, [gfs], env).split())
    assert int(outs[0][0]) > 0  # the first process compiled (the check can fail)
    assert outs[1][0] == "0"
    assert outs[1][1] == "False"  # the burst altitude and ascent rates: no scipy
    assert outs[1][1:] == outs[0][1:]


#: Asks for ``argv[1]`` streams' CPU devices, then again once the backend has started.
_CORES = (
    "import json, os, sys\n"
    "from habjax.startup import import_jax, use_cpu_cores\n"
    "import_jax()\n"
    "import jax\n"
    "asked = use_cpu_cores(int(sys.argv[1]))\n"
    "n = len(jax.devices('cpu'))\n"
    "print(json.dumps([asked, n, use_cpu_cores(8), len(os.sched_getaffinity(0))]))"
)


def test_use_cpu_cores_asks_for_a_device_per_core_before_the_backend_starts() -> None:
    """``use_cpu_cores(streams)``: min(streams, usable cores) CPU devices (nothing when
    that is 1); ``$HABJAX_CPU_DEVICES`` instead when set; a count in ``XLA_FLAGS`` is
    the user's and kept; once the backend has started nothing changes."""
    import pytest

    from habjax.inputs import InputError
    from habjax.startup import CPU_DEVICES_ENV, use_cpu_cores

    base = {k: v for k, v in os.environ.items() if k not in (CPU_DEVICES_ENV, "XLA_FLAGS")}
    base.pop("JAX_NUM_CPU_DEVICES", None)

    def run(streams: int, **extra: str) -> list[int]:
        return json.loads(_python(_CORES, [str(streams)], base | extra).strip().splitlines()[-1])

    asked, n, again, cores = run(3)
    want = min(3, cores)
    assert (asked, n, again) == (want if want > 1 else 0, want, 0)
    assert run(3, **{CPU_DEVICES_ENV: "1"})[:2] == [0, 1]
    assert run(1, **{CPU_DEVICES_ENV: "3"})[:2] == [3, 3]
    flags = "--xla_force_host_platform_device_count=1"
    assert run(3, XLA_FLAGS=flags)[:2] == [0, 1]
    os.environ[CPU_DEVICES_ENV] = "none"
    try:
        with pytest.raises(InputError, match=CPU_DEVICES_ENV):
            use_cpu_cores(2)
    finally:
        del os.environ[CPU_DEVICES_ENV]


def test_host_built_inputs_are_bitwise_jax_s() -> None:
    """``startup.device_array`` and ``startup.prng_key`` give what ``jnp.asarray`` and
    ``jax.random.PRNGKey`` give: dtype, weak type, shape and bits (x64 here, as the
    tests run; the CLI's float32 is the same conversion)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from habjax.startup import device_array, prng_key

    for seed in (0, 1, 7, -1, 12345, 2**31 - 1, -(2**31), 2**40, -(2**40), 2**63 - 1):
        a, b = prng_key(seed), jax.random.PRNGKey(seed)
        assert (a.dtype, a.shape) == (b.dtype, b.shape) and np.array_equal(a, b), seed
    for x in (1.5, 0.1, 3, -0.0, float("nan"), float("inf"), np.float64(0.1), True):
        for dtype in (jnp.float32, jnp.float64, jnp.int32, bool):
            if dtype is jnp.int32 and isinstance(x, float) and not np.isfinite(x):
                continue  # jnp and NumPy both refuse
            a, b = device_array(x, dtype), jnp.asarray(x, dtype)
            assert (a.dtype, a.weak_type, a.shape) == (b.dtype, b.weak_type, b.shape)
            assert np.asarray(a).tobytes() == np.asarray(b).tobytes(), (x, dtype)
    traced = jax.jit(lambda v: device_array(v, jnp.float32))(jnp.float64(2.5))
    assert traced.dtype == jnp.float32 and float(traced) == 2.5


def test_collector_is_paused_for_the_start_up_and_frozen_after() -> None:
    code = (
        "import gc\n"
        "from habjax import startup\n"
        "startup.pause_gc(); assert not gc.isenabled()\n"
        "import habjax.prediction\n"
        "startup.resume_gc(); assert gc.isenabled() and gc.get_freeze_count() > 10000\n"
        "gc.disable(); startup.pause_gc(); startup.resume_gc()\n"
        "assert not gc.isenabled()  # switched off by someone else: left off\n"
        "print('ok')"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO_ROOT, timeout=120
    )
    assert out.stdout.strip() == "ok", out.stderr[-2000:]


def test_import_jax_puts_the_metadata_listing_back() -> None:
    code = (
        "import importlib.metadata as md; orig = md.distributions\n"
        "from habjax.startup import import_jax; import_jax()\n"
        "assert md.distributions is orig and len(list(md.distributions())) > 10\n"
        "import jax.numpy as jnp; assert float(jnp.ones(3).sum()) == 3.0"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO_ROOT, timeout=120)


def test_compile_cache_is_on_by_default_and_can_be_turned_off(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "HABJAX_NO_COMPILE_CACHE"}
    env["HABJAX_CACHE_DIR"] = str(tmp_path)
    cmd = [sys.executable, "-m", "habjax.cli", "predict", "--launch-latitude", "52.2"]
    cmd += ["--launch-longitude", "0.1", "--launch-datetime", "2026-05-01T19:00:00Z"]
    first = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr
    entries = sorted(p.name for p in (tmp_path / "jax").iterdir())
    assert entries  # executables stored
    off = subprocess.run(
        [*cmd, "--burst-altitude", "25000", "--no-compile-cache"],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert off.returncode == 0, off.stderr
    assert sorted(p.name for p in (tmp_path / "jax").iterdir()) == entries
    kept = sorted(p.name for p in (tmp_path / "aot").iterdir())
    assert len(kept) >= 2  # the flight program and the US76 table of the time bound
    # Same answer with the cache off (a fresh trace) and warm (the kept programs).
    again = subprocess.run(
        [*cmd, "--no-compile-cache"], env=env, capture_output=True, text=True, timeout=600
    )
    assert json.loads(again.stdout) == json.loads(first.stdout)
    warm = _watched_predict(cmd[4:], env)  # the command's path, jax's lowerings counted
    assert warm["out"] == first.stdout
    assert sorted(p.name for p in (tmp_path / "aot").iterdir()) == kept  # loaded, not new
    # Nothing traced, lowered or looked up: the kept flight program and US76 table, the
    # inputs built on the host (habjax.startup.device_array, prng_key); no plotting,
    # scipy, xarray... for a JSON answer.
    assert warm["lowered"] == 0
    assert not [m for m in NOT_ON_PREDICT if m in warm["modules"]]


def test_public_predict_is_the_function_after_its_module_loads() -> None:
    """`habjax.predict` stays the function once the engine modules are imported.

    A submodule named like a lazily exported function would replace it on the package
    (the import system binds `habjax.<submodule>` after loading it).
    """
    code = (
        "import habjax.prediction, habjax.cli, habjax\n"
        "import inspect\n"
        "assert inspect.isfunction(habjax.predict), type(habjax.predict)\n"
        "assert inspect.isfunction(habjax.predict_ensemble)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO_ROOT, timeout=120)


def _leaves(tree: object) -> list:
    import equinox as eqx
    import jax
    import numpy as np

    return [np.asarray(x) for x in jax.tree_util.tree_leaves(eqx.filter(tree, eqx.is_array))]


def test_kept_program_is_bitwise_a_fresh_trace_and_is_keyed_on_code_and_config(
    tmp_path: Path, monkeypatch: object
) -> None:
    """A flight program loaded from the disk cache gives the same bits as
    ``filter_jit(simulate)`` traced afresh on the same inputs; a change to the static
    config or to habjax's code gives another key (a miss, never the old program)."""
    import dataclasses

    import equinox as eqx
    import numpy as np

    import habjax
    from habjax import aot, cache
    from habjax.build_flight import build
    from habjax.integrate import simulate

    monkeypatch.setattr(cache, "_aot_dir", tmp_path)  # type: ignore[attr-defined]
    monkeypatch.delenv(cache.NO_COMPILE_CACHE_ENV, raising=False)  # type: ignore[attr-defined]
    b = build(habjax.Launch(52.2, 0.1), habjax.Flight(), save_every=20)
    args = (b.params, b.env, b.cfg)
    before = set(tmp_path.glob("*.bin"))  # (build's US76 table may be one)
    first = aot.aot_jit(simulate)
    r1 = first(*args)
    assert first.stats == {"compiled": 1, "loaded": 0, "stored": 1}
    assert len(set(tmp_path.glob("*.bin")) - before) == 1
    second = aot.aot_jit(simulate)  # a new process's view: nothing in memory
    r2 = second(*args)
    assert second.stats == {"compiled": 0, "loaded": 1, "stored": 0}
    fresh = eqx.filter_jit(simulate)(*args)
    for a, b_, c in zip(_leaves(r2), _leaves(fresh), _leaves(r1), strict=True):
        assert a.dtype == b_.dtype and np.array_equal(a, b_, equal_nan=True)
        assert np.array_equal(a, c, equal_nan=True)
    assert r2.trajectory is not None and r2.trajectory.keys() == fresh.trajectory.keys()

    key = second.disk_key(*args)
    assert key is not None and (tmp_path / f"{key}.bin").exists()
    other_cfg = dataclasses.replace(b.cfg, save_every=10)
    assert second.disk_key(b.params, b.env, other_cfg) not in (None, key)
    shorter = build(habjax.Launch(52.2, 0.1), habjax.Flight(), save_every=20, dt_s=30.0)
    assert second.disk_key(shorter.params, shorter.env, shorter.cfg) != key
    monkeypatch.setattr(aot, "code_digest", lambda: "edited")  # type: ignore[attr-defined]
    assert second.disk_key(*args) not in (None, key)
    third = aot.aot_jit(simulate)
    third(*args)
    assert third.stats == {"compiled": 1, "loaded": 0, "stored": 1}


def test_ensemble_chunk_is_kept_and_gives_the_same_members(
    tmp_path: Path, monkeypatch: object
) -> None:
    """The ensemble's chunk program is kept across processes too: a second run (a new
    process's view: nothing in memory) loads it instead of tracing, and every member's
    landing is bitwise that of the first run."""
    import numpy as np

    import habjax
    from habjax import aot, cache, ensemble
    from habjax.build_flight import build

    monkeypatch.setattr(cache, "_aot_dir", tmp_path)  # type: ignore[attr-defined]
    monkeypatch.delenv(cache.NO_COMPILE_CACHE_ENV, raising=False)  # type: ignore[attr-defined]
    b = build(habjax.Launch(52.2, 0.1), habjax.Flight())
    runs = []
    for _ in range(2):
        kept = aot.aot_jit(ensemble._chunk_fn)
        monkeypatch.setattr(ensemble, "_chunk_kept", kept)  # type: ignore[attr-defined]
        res = ensemble.run_ensemble(b.params, b.env, b.cfg, 64, key=3).results
        runs.append((kept.stats, res))
    assert runs[0][0] == {"compiled": 1, "loaded": 0, "stored": 1}
    assert runs[1][0] == {"compiled": 0, "loaded": 1, "stored": 0}
    for name in ("land_lat_deg", "land_lon_deg", "flight_time_s"):
        assert np.array_equal(getattr(runs[0][1], name), getattr(runs[1][1], name))


def test_code_digest_covers_every_source_file(tmp_path: Path) -> None:
    from habjax.aot import code_digest

    (tmp_path / "sub").mkdir()
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "sub" / "b.py").write_text("y = 2\n")
    before = code_digest(str(tmp_path))
    (tmp_path / "sub" / "b.py").write_text("y = 3\n")
    code_digest.cache_clear()
    assert code_digest(str(tmp_path)) != before
    assert code_digest() == code_digest()  # habjax's own: stable in a process


def test_static_parts_outside_habjax_are_never_keyed(tmp_path: Path, monkeypatch: object) -> None:
    """A closure or a user's function as a static argument is compiled in-process only:
    the key could not see its code change."""
    import jax.numpy as jnp

    from habjax import aot, cache

    monkeypatch.setattr(cache, "_aot_dir", tmp_path)  # type: ignore[attr-defined]
    monkeypatch.delenv(cache.NO_COMPILE_CACHE_ENV, raising=False)  # type: ignore[attr-defined]
    scale = 3.0

    def apply(f: object, x: object) -> object:
        return f(x)  # type: ignore[operator]

    kept = aot.aot_jit(apply)
    assert kept.disk_key(lambda x: x * scale, jnp.ones(3)) is None
    from habjax.atmosphere import standard_atmosphere

    assert kept.disk_key(standard_atmosphere, jnp.ones(3)) is not None  # habjax's: keyed
    assert float(kept(lambda x: x * scale, jnp.ones(3)).sum()) == 9.0
    assert kept.stats == {"compiled": 1, "loaded": 0, "stored": 0}
    assert not list(tmp_path.glob("*.bin"))


def test_kept_function_composes_with_transformations() -> None:
    """Under jit / vmap / grad (tracer arguments) the wrapper is plain ``filter_jit``."""
    import jax
    import jax.numpy as jnp

    from habjax import aot
    from habjax.atmosphere import standard_atmosphere

    kept = aot.aot_jit(lambda z: standard_atmosphere(z).density)
    z = jnp.array([0.0, 5000.0, 11000.0])
    direct = kept(z)
    assert jnp.array_equal(jax.vmap(kept)(z), direct)
    assert jnp.array_equal(jax.jit(kept)(z), direct)
    assert float(jax.grad(lambda h: kept(h))(1000.0)) < 0.0  # density falls with height


def test_burst_altitude_without_scipy_is_a_root_finders() -> None:
    """:func:`habjax.balloon.burst_altitude` (a 10 m US76 table, then 1 cm steps; no
    scipy, the flight-time bound's and the burst calculator's one home) agrees with
    scipy's brentq on the same US76 volume (xtol 1 um) to a millimetre, and keeps its
    errors and its inf."""
    import math

    import pytest
    from scipy import optimize

    from habjax import balloon as bmod

    for moles, d_burst in ((181.8, 9.44), (60.0, 6.0), (400.0, 12.0), (181.8, 3.0)):
        v_burst = math.pi / 6.0 * d_burst**3
        f = lambda z: bmod.gas_volume(moles, *bmod.us76_air(z)[:2]) - v_burst  # noqa: B023
        want = optimize.brentq(f, -4999.0, 119000.0, xtol=1e-6)
        assert abs(bmod.burst_altitude(moles, d_burst) - want) < 1e-3, (moles, d_burst)
    assert bmod.burst_altitude(0.001, 40.0) == math.inf
    with pytest.raises(ValueError, match="burst diameter"):
        bmod.burst_altitude(181.8, 1.0)
