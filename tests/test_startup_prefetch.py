"""The kept programs loaded ahead (:func:`habjax.aot.prefetch`; the whole path, a
warm ``habjax predict --members`` taking its programs from the prefetch:
``test_startup.test_warm_predict_on_gfs_lowers_no_program_and_imports_no_plotting_or_io_stack``)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from habjax import aot, cache


def test_tag_leaves_out_the_launch_place_and_time() -> None:
    a = aot.hint_tag(["predict", "--launch-latitude", "52", "--launch-datetime=2026-05-01T18Z"])
    b = aot.hint_tag(["predict", "--launch-latitude", "10", "--launch-datetime=2026-06-01T00Z"])
    assert a == b
    assert a != aot.hint_tag(["predict", "--launch-latitude", "52", "--members", "100"])
    assert aot.hint_tag(["predict", "--members", "100"]) != aot.hint_tag(
        ["predict", "--members", "1000"]
    )


def test_a_stale_or_broken_hint_loads_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A hint naming a program that is not kept (any more) gives an empty load, which
    the call then does itself; an unreadable hint starts nothing; a successful command
    rewrites its hint with what it used."""
    monkeypatch.setattr(cache, "_aot_dir", tmp_path)
    monkeypatch.delenv(cache.NO_COMPILE_CACHE_ENV, raising=False)
    monkeypatch.setattr(aot, "_prefetched", {})
    monkeypatch.setattr(aot, "_used", [])
    hints = tmp_path / "hints"
    hints.mkdir()
    (hints / "broken.json").write_text("[[1, 2")
    assert aot.prefetch("broken") == 0 and aot._prefetched == {}
    (hints / "stale.json").write_text(json.dumps([["0" * 40 + ".bin", 3, None]]))
    assert aot.prefetch("stale") == 1
    assert aot._prefetched["0" * 40 + ".bin"].result(timeout=60) is None
    aot._used.append(["1" * 40 + ".bin", 2, [1]])
    aot.save_hint()
    assert json.loads((hints / "stale.json").read_text()) == [["1" * 40 + ".bin", 2, [1]]]
