"""Shared test setup: float64 everywhere, the path of the shared real data, the reference
physics flight of the engine tests, and a time budget for calls that could hang."""

from __future__ import annotations

import atexit
import os
import shutil
import signal
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import equinox as eqx
import jax
import pytest

jax.config.update("jax_enable_x64", True)

# Tests never write into the user's cache (~/.cache/habjax): one private directory per
# test process (subprocesses inherit it), removed at exit; no persistent compile cache
# unless a test asks for one. Each pytest-xdist worker makes its own (the controller's,
# inherited through the environment, is replaced): workers never share cache files.
_OWNER = "HABJAX_TEST_CACHE_PID"
if "HABJAX_CACHE_DIR" not in os.environ or os.environ.get(_OWNER, str(os.getpid())) != str(
    os.getpid()
):
    _CACHE = tempfile.mkdtemp(prefix="habjax-test-cache-")
    os.environ["HABJAX_CACHE_DIR"] = _CACHE
    os.environ[_OWNER] = str(os.getpid())
    atexit.register(shutil.rmtree, _CACHE, True)
os.environ.setdefault("HABJAX_NO_COMPILE_CACHE", "1")

from benchmarks.flights import LAUNCH_TIME, LAUNCH_TIME_POSIX_S, PHYSICS_VEHICLE  # noqa: E402
from habjax.integrate import simulate  # noqa: E402
from habjax.prediction import Flight  # noqa: E402

#: The engine tests' launch time (UTC) and its POSIX seconds.
T0, T0_S = LAUNCH_TIME, LAUNCH_TIME_POSIX_S
#: The engine tests' physics flight (benchmarks/flights.py: k1500, helium, 1.5 m chute).
PHYS = Flight(**PHYSICS_VEHICLE)
#: A plain Tawhiri ``standard_profile`` query at T0 (the API tests' one request; values as
#: strings, as a query string carries them).
TAWHIRI_QUERY = {
    "launch_latitude": "52.2",
    "launch_longitude": "0.1",
    "launch_datetime": T0,
    "ascent_rate": "5",
    "burst_altitude": "30000",
    "descent_rate": "5",
}
#: The engine's flight, jitted once for the tests that call it with many flights.
sim = eqx.filter_jit(simulate)

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = (REPO_ROOT / ".." / "shared" / "data").resolve()

#: Files that take minutes (mostly XLA compiles of the physics engine), slowest first
#: (pytest --durations, 2026-12-16). pyproject runs pytest-xdist with --dist loadfile:
#: handing these out first keeps one worker from starting a long file at the end while
#: the other idles. Any file not listed follows in collection order.
SLOW_FIRST = (
    "test_engine.py",
    "test_learned_predict.py",
    "test_terrain.py",
    "test_wind_readers.py",
    "test_stages.py",
    "test_server.py",
    "test_server_abuse.py",
    "test_web_page.py",
    "test_properties.py",
    "test_fit.py",
    "test_web_api.py",
    "test_web_cycles.py",
    "test_sweep.py",
    "landing_ellipse_gfs.ipynb",
    "learned_vehicle.ipynb",
    "test_drag.py",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Run the files of :data:`SLOW_FIRST` first, in that order (a stable sort: tests keep
    their order within a file, the other files theirs)."""
    rank = {name: i for i, name in enumerate(SLOW_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


def data_required() -> bool:
    """True under CI (``HABJAX_REQUIRE_DATA=1``): missing data fails instead of skipping."""
    return os.environ.get("HABJAX_REQUIRE_DATA", "") not in ("", "0")


def require_path(path: Path) -> Path:
    """Return ``path`` if it exists; otherwise skip (or fail when data are required)."""
    if path.exists():
        return path
    msg = f"shared data not found: {path} (expected ../shared/data beside the repository)"
    if data_required():
        pytest.fail(msg)
    pytest.skip(msg)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Path of ``../shared/data`` relative to the repository root."""
    return require_path(SHARED_DATA)


@contextmanager
def time_budget(seconds: int) -> Iterator[None]:
    """Fail the block with ``TimeoutError`` after ``seconds`` [s] (SIGALRM; main thread):
    a reader or a request that hangs fails its test instead of stalling the suite."""

    def alarm(signum: int, frame: object) -> None:
        raise TimeoutError(f"still running after {seconds} s (hung?)")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
