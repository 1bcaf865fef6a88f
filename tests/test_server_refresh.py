"""`habjax serve --winds gfs`: a newer cycle appears in the mirror, the server switches
to it while requests keep arriving, and every request is answered whole on one cycle.

Over loopback HTTP: the fetch side is the loopback bucket of :mod:`tests.forecast_server`
(the real GRIB2 files as the cycles they are), the predictions a real uvicorn server."""

from __future__ import annotations

import shutil
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

import httpx
import pytest

from habjax.server import ServerLimits, ServerThread, create_app
from habjax.winds.forecast import WindsProvider
from tests.forecast_server import CYCLES, gfs_bucket

CYCLE_A = datetime(2011, 1, 10, 12, tzinfo=UTC)  # +120 h valid 2011-01-15 12Z
CYCLE_B = datetime(2011, 10, 8, 0, tzinfo=UTC)  # +72 h valid 2011-10-11 00Z
STEM_B = next(k for k in CYCLES if k.startswith("gfs.20111008"))
QUERY = {
    "launch_latitude": 40.0,
    "launch_longitude": 255.0,
    "launch_datetime": "2011-01-15T12:00:00Z",
    "ascent_rate": 5.0,
    "burst_altitude": 20000.0,
    "descent_rate": 6.0,
}


@pytest.fixture()
def mirror(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """The bucket with cycle A only; ``publish()`` adds cycle B's file and .idx."""
    www, held = tmp_path / "www", tmp_path / "unpublished"

    def publish() -> None:
        for ext in ("", ".idx"):  # the .idx last, as the buckets do
            shutil.move(held / Path(STEM_B + ext).name, www / (STEM_B + ext))

    with gfs_bucket(www, monkeypatch, bound=True) as srv:
        held.mkdir()
        for ext in ("", ".idx"):  # not yet published: held back before any request
            shutil.move(www / (STEM_B + ext), held / Path(STEM_B + ext).name)
        srv.publish = publish  # type: ignore[attr-defined]
        yield srv


def _landing(doc: dict) -> tuple[float, float]:
    p = doc["prediction"][-1]["trajectory"][-1]
    return p["latitude"], p["longitude"]


def test_serve_switches_to_a_new_cycle_without_dropping_requests(mirror) -> None:
    clock = {"now": datetime(2011, 1, 15, 12, tzinfo=UTC)}
    provider = WindsProvider(
        "gfs",
        horizon_h=0.0,
        bbox=(30.0, 50.0, -115.0, -95.0),
        now=lambda: clock["now"],
        max_back_cycles=24,
    )
    # rows wait in the batcher (0.2 s, however quiet) while the swap lands
    limits = ServerLimits(window_s=0.2, gap_s=0.2)
    app = create_app(winds_provider=provider, batch_sizes=(8,), limits=limits)
    state = app.state.server
    with ServerThread(app, timeout_s=300.0) as srv, httpx.Client(base_url=srv.url) as c:
        check = c.get("/api/datasetcheck").json()
        assert check["request"]["dataset"] == "2011-01-10T12:00:00Z"
        assert check["metadata"]["cycle_datetime"] == "2011-01-10T12:00:00Z"
        assert check["metadata"]["cycle_age_h"] > 24 * 365  # this cycle is years old
        first = c.get("/api/v1/", params=QUERY).json()
        assert first["metadata"]["forecast_lead_h"] == 120.0
        assert first["metadata"]["forecast"].startswith("GFS 0.25 deg cycle 2011-01-10 12Z")
        landing_a = _landing(first)

        # The clock moves on; no cycle covers it until B is published: A stays served.
        clock["now"] = datetime(2011, 10, 11, 0, tzinfo=UTC)
        assert state.refresh_winds() is False and provider.last_error
        assert (
            c.get("/api/datasetcheck").json()["request"]["dataset"] == check["request"]["dataset"]
        )
        mirror.publish()

        results: list[tuple[float, float, int, dict]] = []
        stop = threading.Event()

        def hammer(batch: bool) -> None:
            with httpx.Client(base_url=srv.url, timeout=60.0) as cl:
                while not stop.is_set():
                    t0 = time.monotonic()
                    if batch:
                        r = cl.post("/api/v1/batch", json=[QUERY, QUERY])
                        docs = r.json() if r.status_code == 200 else [{}]
                    else:
                        r = cl.get("/api/v1/", params=QUERY)
                        docs = [r.json()]
                    for d in docs:
                        results.append((t0, time.monotonic(), r.status_code, d))

        threads = [threading.Thread(target=hammer, args=(i == 0,)) for i in range(4)]
        for th in threads:
            th.start()
        try:
            while len(results) < 8:
                time.sleep(0.05)
            assert state.refresh_winds() is True  # fetches B, compiles, swaps
            swapped = time.monotonic()
            n = len(results)
            while len(results) < n + 8:
                time.sleep(0.05)
        finally:
            stop.set()
            for th in threads:
                th.join(timeout=120)

        assert all(status == 200 for _, _, status, _ in results), [
            (s, d) for _, _, s, d in results if s != 200
        ]
        by_cycle: dict[str, set] = {}
        for _, _, _, d in results:
            meta = d["metadata"]
            # Whole on one cycle: its dataset, its metadata and its flight agree.
            assert d["request"]["dataset"] == meta["cycle_datetime"]
            by_cycle.setdefault(meta["cycle_datetime"], set()).add(_landing(d))
        assert set(by_cycle) == {"2011-01-10T12:00:00Z", "2011-10-08T00:00:00Z"}
        assert by_cycle["2011-01-10T12:00:00Z"] == {landing_a}
        (landing_b,) = by_cycle["2011-10-08T00:00:00Z"]
        assert abs(landing_b[0] - landing_a[0]) + abs(landing_b[1] - landing_a[1]) > 0.01
        # Requests sent after the swap fly on B; some sent before it were answered after
        # it, on A (in flight during the switch, not dropped, not moved to B).
        after = [d for t0, _, _, d in results if t0 > swapped]
        assert after and all(d["metadata"]["cycle_datetime"].startswith("2011-10") for d in after)
        assert any(
            t1 > swapped and d["metadata"]["cycle_datetime"].startswith("2011-01")
            for _, t1, _, d in results
        )
        info = c.get("/api/info").json()
        assert info["winds_swaps"] == 1 and info["cycle_datetime"] == "2011-10-08T00:00:00Z"
        check_b = c.get("/api/datasetcheck").json()
        assert check_b["request"]["dataset"] == "2011-10-08T00:00:00Z"
        # The old dataset is gone: asking for it by name is Tawhiri's 404.
        r = c.get("/api/v1/", params=QUERY | {"dataset": "2011-01-10T12:00:00Z"})
        assert r.status_code == 404 and r.json()["error"]["type"] == "InvalidDatasetException"
