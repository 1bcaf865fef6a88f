"""Constant-rate mode against CUSF Tawhiri 0.2.0 run on the same real GFS winds."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from conftest import REPO_ROOT, SHARED_DATA, require_path

pytest.importorskip("tawhiri", reason="Tawhiri 0.2.0 not installed (see README install)")
sys.path.insert(0, str(REPO_ROOT / "benchmarks"))

import vs_tawhiri  # noqa: E402


@pytest.fixture(scope="module")
def rows():
    require_path(SHARED_DATA / "winds" / "gfs-2026050118z")
    return vs_tawhiri.compare(vs_tawhiri.tr.EXAMPLE_LAUNCHES[:3])


def test_same_model_reproduces_tawhiri(rows):
    """Tawhiri's sphere and density: only the engine and interpolation differ."""
    for r in rows:
        assert 100.0 < r["range_km"] < 250.0
        assert r["compat"]["distance_m"] < 150.0, r
        assert abs(r["compat"]["flight_time_s"] - r["tawhiri"]["flight_time_s"]) < 30.0


def test_longer_ascent_step_stays_close(rows):
    """``ascent_dt_s`` 120 s (Tawhiri's model otherwise; the climb's two-point Gauss
    rule): the landings stay within 150 m of Tawhiri and 80 m of the dt 60 s climb (the
    midpoint rule at 120 s missed by up to 244 and 268 m)."""
    for r in rows:
        assert r["ascent120"]["distance_m"] < 150.0, r
        assert r["ascent120"]["from_compat_m"] < 80.0, r
        assert abs(r["ascent120"]["flight_time_s"] - r["compat"]["flight_time_s"]) < 1.0


def test_default_model_close_to_tawhiri(rows):
    """WGS84 + US76 (habjax's defaults) differ from Tawhiri's sphere by ~0.3 % of range."""
    for r in rows:
        assert r["default"]["distance_m"] < 0.004 * 1000.0 * r["range_km"], r


def test_reference_module_is_tawhiri(rows):
    assert Path(vs_tawhiri.tr.__file__).name == "tawhiri_reference.py"
