"""The cache bound: forecasts and wind grids pruned oldest-used first, never one in use.

Real fetches of the real GRIB2 files from the loopback bucket (tests.forecast_server),
real grid-cache entries; "in use" is a live memory-mapped grid of this process."""

from __future__ import annotations

import gc
import json
import os
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from habjax.winds.evict import cache_items, prune
from habjax.winds.fetch import read_index
from habjax.winds.forecast import resolve_forecast
from tests.forecast_server import gfs_bucket

BOX = (30.0, 50.0, -115.0, -95.0)
A = (datetime(2011, 1, 10, 12, tzinfo=UTC), datetime(2011, 1, 15, 12, tzinfo=UTC))  # cycle, valid
B = (datetime(2011, 10, 8, 0, tzinfo=UTC), datetime(2011, 10, 11, 0, tzinfo=UTC))


@pytest.fixture()
def served(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    with gfs_bucket(tmp_path / "www", monkeypatch) as srv:
        yield srv


def _resolve(which: tuple[datetime, datetime], fetch: bool = True):
    t = which[1].timestamp()
    return resolve_forecast("gfs", t, t, now=which[1], bbox=BOX, fetch=fetch, max_back_cycles=24)


def _age(items, days: float) -> None:
    """Make ``items`` (files, grid entries) last used ``days`` ago."""
    t = time.time() - days * 86400.0
    for it in items:
        for f in [it.path, *(it.path.iterdir() if it.path.is_dir() else [])]:
            os.utime(f, (t, t))


def test_prune_by_age_and_size_keeps_what_is_in_use(served) -> None:
    _resolve(A)
    held = _resolve(A, fetch=False).wind  # memory-mapped from the grid cache: in use
    items_a = cache_items()
    _resolve(B)
    gc.collect()
    items = cache_items()
    assert sorted(it.kind for it in items) == ["forecast", "forecast", "grid", "grid"]
    _age(items_a, 10.0)

    removed, busy = prune(max_age_s=5 * 86400.0)
    assert [it.kind for it in removed] == ["forecast"] and "20110110" in str(removed[0].path)
    assert [it.kind for it in busy] == ["grid"]  # A's grid: mapped by `held`
    assert not removed[0].path.exists()
    assert not any(r["cycle"] == "2011-01-10T12Z" for r in read_index()["files"].values())
    assert np.isfinite(np.asarray(held.data)[..., :4].sum())  # still readable
    with pytest.raises(ValueError, match="not in the cache"):
        _resolve(A, fetch=False)

    del held
    gc.collect()
    removed, busy = prune(max_age_s=5 * 86400.0)
    assert [it.kind for it in removed] == ["grid"] and not busy
    # The size bound: the rest goes, oldest-used first, down to the bound.
    left = cache_items()
    assert len(left) == 2
    removed, _ = prune(max_bytes=max(it.bytes for it in left))
    assert [it.path for it in removed] == [left[0].path]
    removed, _ = prune(max_bytes=0)
    assert cache_items() == []


def test_automatic_bound_after_a_fetch_keeps_the_new_cycle(served, monkeypatch) -> None:
    _resolve(A)
    _age(cache_items(), 1.0)
    monkeypatch.setenv("HABJAX_CACHE_MAX_GB", "1e-9")  # a byte: everything older goes
    fw = _resolve(B)
    left = cache_items()
    assert sorted(it.kind for it in left) == ["forecast", "grid"]  # B's: just made
    assert all("20110110" not in str(it.path) for it in left)
    assert list(read_index()["files"]) and all("20111008" in k for k in read_index()["files"])
    assert fw.files[0].exists()


def test_cli_lists_and_prunes(served, tmp_path: Path) -> None:
    _resolve(B)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}

    def cli(*argv: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "habjax.cli", "winds", "cache", *argv],
            capture_output=True,
            text=True,
            timeout=120,
            env=env,
        )

    rows = json.loads(cli("--list", "--json").stdout)
    assert sorted(r["kind"] for r in rows) == ["forecast", "grid"]
    assert all(r["bytes"] > 0 and r["last_used_days"] < 1 for r in rows)
    bad = cli("--prune", "--max-gb", "-1")
    assert bad.returncode == 2 and "--max-gb: -1.0 is outside" in bad.stderr
    dry = json.loads(cli("--prune", "--max-gb", "0", "--dry-run", "--json").stdout)
    assert len(dry["removed"]) == 2 and len(cache_items()) == 2
    done = json.loads(cli("--prune", "--max-age-days", "0", "--json").stdout)
    assert len(done["removed"]) == 2 and cache_items() == []
