"""Honest outcomes (issue 9, items 6-7): a flight that did not burst or land is reported
as such in every format, never as a landing; members that leave the wind data are left
out of the dispersion, counted and warned about, and too many of them is an error."""

from __future__ import annotations

import csv
import io
import json
import xml.etree.ElementTree as ET
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from test_formats import EMBEDDED_TIME, GFS_DIR, GFS_TIME, MEMBERS, gfs_winds

from habjax import batch, cli
from habjax.dispersion import dispersion
from habjax.io import formats
from habjax.io.kml import KML_NS
from habjax.outcome import MAX_LEFT_DOMAIN_FRACTION
from habjax.plot import plot_prediction
from habjax.prediction import Flight, Launch, parse_time, predict, predict_ensemble

LAUNCH = Launch(52.2, 0.1, 0.0, EMBEDDED_TIME)


@cache
def stopped(kind: str):
    """A flight stopped by the time bound: before its burst, or during its descent."""
    if kind == "no_burst":  # 0.5 m/s for 20 min: 600 m up, far below the burst
        return predict(LAUNCH, Flight(ascent_rate_m_s=0.5), max_flight_time_s=1200.0)
    return predict(LAUNCH, Flight(), max_flight_time_s=7200.0)  # burst near 100 min


@pytest.mark.parametrize("kind", ["no_burst", "not_landed"])
def test_a_flight_stopped_in_the_air_is_never_a_landing(kind: str):
    det = stopped(kind)
    end = det.end
    assert det.outcome == kind and det.landing is None and end is not None
    assert end["altitude"] > 500.0  # in the air, far above the ground at 0 m
    assert (det.burst is None) == (kind == "no_burst")
    assert det.warnings and det.warnings[0].startswith(f"{kind}:")
    doc = json.loads(formats.render(det, "json"))
    assert doc["outcome"] == kind and doc["landing"] is None and doc["end"]["altitude"] > 500
    assert doc["warnings"] == det.warnings
    taw = json.loads(formats.render(det, "tawhiri-json"))
    stages = [s["stage"] for s in taw["prediction"]]
    assert stages == (["ascent"] if kind == "no_burst" else ["ascent", "descent"])
    assert taw["prediction"][-1]["trajectory"][-1]["altitude"] == pytest.approx(end["altitude"])
    assert kind in taw["warnings"]
    gj = json.loads(formats.render(det, "geojson"))
    kinds = {f["properties"]["kind"]: f for f in gj["features"]}
    assert "landing" not in kinds and kinds["flight_end"]["properties"]["outcome"] == kind
    assert kinds["trajectory"]["properties"]["outcome"] == kind
    doc_kml = ET.fromstring(formats.render(det, "kml"))
    ns = {"k": KML_NS}
    names = [n.text for n in doc_kml.iterfind(".//k:Placemark/k:name", ns)]
    assert "Landing" not in names and "End in the air (not landed)" in names
    assert kind in (doc_kml.find("k:Document/k:description", ns).text or "")
    (row,) = csv.DictReader(io.StringIO(formats.render(det, "csv")))
    assert row["outcome"] == kind and row["land_latitude"] == "" and row["ended"] == "0"
    assert float(row["end_altitude_m"]) == pytest.approx(end["altitude"], abs=0.1)
    fig = plot_prediction(det)
    labels = [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().texts]
    assert "end (in air)" in labels and "landing" not in labels
    assert f"warning: {kind}" in fig._suptitle.get_text()


def test_a_landed_flight_keeps_its_landing():
    det = predict(LAUNCH)
    assert det.outcome == "landed" and det.warnings == []
    assert det.landing == det.end and abs(det.landing["altitude"]) < 1.0
    assert "warnings" not in json.loads(formats.render(det, "tawhiri-json"))


def test_cli_warns_about_a_flight_that_did_not_land(tmp_path: Path, capsys):
    out = tmp_path / "p.json"
    argv = ["predict", "--launch-latitude", "52.2", "--launch-longitude", "0.1"]
    argv += ["--launch-datetime", EMBEDDED_TIME, "--ascent-rate", "0.5"]
    assert cli.main([*argv, "--max-flight-time", "1200", "--out", str(out)]) == 0
    assert "habjax predict: warning: no_burst:" in capsys.readouterr().err
    assert json.loads(out.read_text())["landing"] is None


def test_a_batch_row_says_the_flight_did_not_land(tmp_path: Path):
    t = parse_time(EMBEDDED_TIME)
    items = batch.plan_site("C", 52.2, 0.1, 0.0, [t], Flight(ascent_rate_m_s=0.5))
    out = tmp_path / "b.csv"
    # A 16.7 h ascent against a flight-time bound of 8 h given explicitly (by default the
    # bound follows from the flight and it would land).
    bound = {"max_flight_time_s": 8 * 3600.0}
    rep = batch.run_batch(items, out, members=MEMBERS, chunk_size=1000, dt_s=None, config=bound)
    (row,) = batch.read_rows(out)
    assert rep.failed == 1 and row["status"] == "error"  # no member ended: no dispersion
    assert "none of the 300 members ended" in row["message"]


def near_edge(lon_deg: float):
    return predict_ensemble(
        Launch(38.0, lon_deg, 0.0, GFS_TIME), winds=gfs_winds(), members=MEMBERS, seed=1
    )


def test_members_that_leave_the_winds_are_left_out_of_the_dispersion():
    """GFS data end at 66 W; launched at 68 W into a westerly wind, about a third of the
    members drift out of it. The dispersion is over the others only."""
    ens = near_edge(-68.0)
    r = ens.run.results
    left = np.asarray(r.left_domain, bool)
    assert 0.1 < left.mean() < MAX_LEFT_DOMAIN_FRACTION
    inside = np.asarray(r.ended, bool) & ~left
    d = ens.dispersion
    assert d.n_landed == inside.sum() and d.n_members == MEMBERS
    # The statistics are those of the members inside, recomputed independently.
    ref = dispersion(np.asarray(r.land_lat_deg)[inside], np.asarray(r.land_lon_deg)[inside])
    assert d.mean_lat_deg == pytest.approx(ref.mean_lat_deg, abs=1e-9)
    assert d.cep50_m == pytest.approx(ref.cep50_m, rel=1e-9)
    lon_range = gfs_winds().lon_range_deg
    assert np.asarray(r.land_lon_deg)[inside].max() <= lon_range[1] + 0.1
    assert any(
        w.startswith(f"members_left_domain: {left.sum()} of {MEMBERS}") for w in ens.warnings
    )
    doc = json.loads(formats.render(ens, "json"))
    assert doc["ensemble"]["fraction_left_domain"] == pytest.approx(left.mean())
    assert doc["ensemble"]["fraction_in_dispersion"] == pytest.approx(inside.mean())
    assert any(w.startswith("members_left_domain") for w in doc["warnings"])
    gj = json.loads(formats.render(ens, "geojson"))
    (pts,) = [f for f in gj["features"] if f["properties"]["kind"] == "member_landings"]
    assert pts["properties"]["of"] == inside.sum()
    assert "members_left_domain" in json.loads(formats.render(ens, "tawhiri-json"))["warnings"]


def test_a_launch_at_the_forecast_s_first_field_loses_no_member():
    """Launched at the first field's time (18Z), about half the members' launch times
    slip before it (launch-time sd 5 min); the winds there are the first field's, within
    half the data's time step, so no member is flagged or left out of the dispersion."""
    winds = gfs_winds()
    first = winds.time_range_posix_s[0]
    assert first == parse_time("2026-05-01T18:00:00Z")
    ens = predict_ensemble(
        Launch(38.0, -77.0, 0.0, "2026-05-01T18:00:00Z"), winds=winds, members=MEMBERS, seed=1
    )
    assert not np.any(np.asarray(ens.run.results.left_domain))
    assert ens.dispersion.n_landed == MEMBERS
    assert not any(w.startswith("members_left_domain") for w in ens.warnings)


def test_too_many_members_outside_the_winds_is_an_error(capsys):
    with pytest.raises(ValueError, match=r"winds: \d+ of 300 members .* left the wind data"):
        near_edge(-67.8)
    argv = ["predict", "--winds", str(GFS_DIR), "--launch-latitude", "38"]
    argv += ["--launch-longitude", "-67.8", "--launch-datetime", GFS_TIME]
    assert cli.main([*argv, "--members", str(MEMBERS), "--format", "csv"]) == 2
    err = capsys.readouterr().err
    assert "--winds" in err and "allowed: at most 50 %" in err
