"""A corpus of malformed files through every reader (issue 9): truncated, corrupted,
wrong columns, random bytes, empty, a FIFO, a directory, a character device, a symlink
loop. Each reader must refuse with a ValueError naming the file (WindDataError,
TelemetryError, FileError are ValueErrors), or, for damage that leaves the file
readable, load it with finite values; never another exception, never a hang (each case
runs under an alarm)."""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from conftest import SHARED_DATA, require_path, time_budget

from habjax.batch import plan_csv
from habjax.io.telemetry import read_eoss_metadata, read_telemetry
from habjax.prediction import Flight
from habjax.winds.cusf_dat import read_cusf_dat
from habjax.winds.load import load_winds

CASE_BUDGET_S = 20  # a reader that takes longer than this has hung
WINDS = SHARED_DATA / "winds"
FLIGHTS = SHARED_DATA / "flights" / "eoss"
SOURCES = {
    "wyoming.csv": WINDS / "soundings" / "wyoming_OUN_1999-05-04_00Z.csv",
    "iastate.json": WINDS / "soundings" / "iastate_BOI_2010-12-09_12Z.json",
    "igra2.txt": WINDS / "soundings" / "igra2_USM00070026_data_excerpt.txt",
    "gfs.grib2": WINDS / "gfs-grib2" / "gfs.t12z.pgrbf120.2p5deg.grib2",
    "flight.csv": FLIGHTS / "EOSS-322-22.csv",
}
SITES = "name,latitude,longitude,altitude,datetime\nA,52.2,0.1,0,2026-05-01T00:00Z\n"


def _finite(result: object) -> None:
    data = getattr(result, "data", None)
    if data is not None:  # a wind grid
        assert np.all(np.isfinite(np.asarray(data))), "a reader accepted non-finite winds"
    for name in ("lat_deg", "lon_deg", "alt_m"):
        if hasattr(result, name):
            assert np.all(np.isfinite(np.asarray(getattr(result, name))))


def run_reader(reader: Callable[[Path], object], path: Path) -> str:
    """'refused: <message>' or 'loaded'; fails on anything else."""
    with time_budget(CASE_BUDGET_S):
        try:
            result = reader(path)
        except ValueError as exc:
            msg = str(exc)
            assert msg and "\x00" not in msg and len(msg) < 2000, msg[:300]
            return f"refused: {msg}"
    _finite(result)
    return "loaded"


def damaged(tmp: Path, name: str, raw: bytes) -> dict[str, Path]:
    """The damage variants of one file's bytes (plus special files of the same name)."""
    rng = np.random.default_rng(len(raw))
    out: dict[str, bytes] = {
        "empty": b"",
        "truncated_half": raw[: len(raw) // 2],
        "truncated_10": raw[:10],
        "random_bytes": rng.integers(0, 256, 4096, dtype=np.uint8).tobytes(),
        "nul_bytes": b"\x00" * 2048,
    }
    flipped = bytearray(raw)
    idx = rng.integers(len(raw) // 10, len(raw), max(len(raw) // 200, 8))
    for i in idx:
        flipped[i] ^= 0xFF
    out["corrupted"] = bytes(flipped)
    if raw[:1].isalpha() or raw[:1] in (b"#", b"{", b"["):
        text = raw.decode("utf-8", "replace").splitlines()
        out["wrong_columns"] = ("\n".join(["x,y,z"] + text[1:]) + "\n").encode()
        out["one_column"] = ("\n".join(ln.split(",")[0] for ln in text) + "\n").encode()
    tmp.mkdir(exist_ok=True)
    paths: dict[str, Path] = {}
    for kind, data in out.items():
        d = tmp / kind
        d.mkdir(exist_ok=True)
        (d / name).write_bytes(data)
        paths[kind] = d / name
    specials = tmp / "special"
    specials.mkdir(exist_ok=True)
    fifo = specials / f"fifo-{name}"
    os.mkfifo(fifo)
    paths["fifo"] = fifo
    (specials / f"dir-{name}").mkdir()
    paths["directory"] = specials / f"dir-{name}"
    loop = specials / f"loop-{name}"
    loop.symlink_to(loop)
    paths["symlink_loop"] = loop
    (specials / f"null-{name}").symlink_to("/dev/null")
    paths["char_device"] = specials / f"null-{name}"
    paths["missing"] = specials / f"none-{name}"
    return paths


# Damage that no reader may accept (the rest may load when what is left is valid).
ALWAYS_REFUSED = {
    "empty",
    "truncated_10",
    "random_bytes",
    "nul_bytes",
    "fifo",
    "directory",
    "symlink_loop",
    "char_device",
    "missing",
}


@pytest.mark.parametrize("name", sorted(SOURCES))
def test_every_reader_refuses_malformed_files(tmp_path: Path, name: str):
    src = require_path(SOURCES[name])
    reader: Callable[[Path], object] = read_telemetry if name == "flight.csv" else load_winds
    assert run_reader(reader, src) == "loaded"  # the undamaged file is fine
    outcomes = {}
    for kind, path in damaged(tmp_path, name, src.read_bytes()).items():
        outcomes[kind] = run_reader(reader, path)
        if kind in ALWAYS_REFUSED:
            assert outcomes[kind].startswith("refused"), (kind, outcomes[kind])
    assert "fifo" in outcomes["fifo"].lower() or "FIFO" in outcomes["fifo"]
    assert "symbolic link loop" in outcomes["symlink_loop"]


def test_corrupted_grib_data_sections_are_refused_by_name(tmp_path: Path):
    """The framing intact (GRIB ... 7777, every length right), section 7 scrambled."""
    raw = bytearray(require_path(SOURCES["gfs.grib2"]).read_bytes())
    pos = 0
    while raw[pos : pos + 4] == b"GRIB":
        length = int.from_bytes(raw[pos + 8 : pos + 16], "big")
        q = pos + 16
        while q < pos + length - 4:
            size, number = int.from_bytes(raw[q : q + 4], "big"), raw[q + 4]
            if number == 7:
                for k in range(q + 5, q + size, 7):
                    raw[k] ^= 0xA5
            q += size
        pos += length
    path = tmp_path / "scrambled.grib2"
    path.write_bytes(bytes(raw))
    msg = run_reader(load_winds, path)
    assert msg.startswith("refused:") and "cannot decode its data" in msg


def test_cusf_dat_caches(tmp_path: Path):
    gfs = require_path(WINDS / "gfs-2026050118z")
    first = sorted(gfs.glob("gfs_*.dat"))[0]
    raw = first.read_bytes()
    for kind, data in {
        "truncated": raw[: len(raw) // 3],
        "header_only": raw[: raw.find(b"\n", 600) + 1],
        "random": np.random.default_rng(1).integers(0, 256, 5000, dtype=np.uint8).tobytes(),
        "empty": b"",
    }.items():
        d = tmp_path / kind
        d.mkdir()
        (d / first.name).write_bytes(data)
        shutil.copy(gfs / "dataset.txt", d / "dataset.txt")
        assert run_reader(read_cusf_dat, d).startswith("refused"), kind
        assert run_reader(load_winds, d).startswith("refused"), kind
    empty = tmp_path / "no_files"
    empty.mkdir()
    assert "no gfs_" in run_reader(read_cusf_dat, empty)
    fifo_dir = tmp_path / "fifo_dir"
    fifo_dir.mkdir()
    os.mkfifo(fifo_dir / first.name)
    assert "FIFO" in run_reader(read_cusf_dat, fifo_dir)


def test_sites_and_metadata_csvs(tmp_path: Path):
    sites = tmp_path / "sites.csv"
    sites.write_text(SITES)
    flight = Flight()
    assert len(plan_csv(sites, flight)) == 1
    for kind, path in damaged(tmp_path, "sites.csv", SITES.encode()).items():
        outcome = run_reader(lambda p: plan_csv(p, flight), path)
        if kind in ALWAYS_REFUSED | {"wrong_columns", "one_column", "truncated_half"}:
            assert outcome.startswith("refused: sites:"), (kind, outcome)
    meta = require_path(FLIGHTS / "metadata.csv")
    for kind, path in damaged(tmp_path / "m", "metadata.csv", meta.read_bytes()).items():
        outcome = run_reader(read_eoss_metadata, path)
        if kind in ALWAYS_REFUSED:
            assert outcome.startswith("refused"), (kind, outcome)


# --- the readers whose valid files are made here (from the real data) -------------------


def _telemetry_sources(tmp: Path) -> dict[str, Path]:
    """The EOSS flight rewritten as SondeHub JSON, an auto_rx log and a generic CSV
    (tests/test_fit_logs.py's writers: the formats' real layouts)."""
    from test_fit_logs import write_autorx, write_generic, write_sondehub

    tel = read_telemetry(require_path(SOURCES["flight.csv"]))
    return {
        "sondehub.json": write_sondehub(tel, tmp / "sondehub.json"),
        "U1440085_sonde.log": write_autorx(tel, tmp / "U1440085_sonde.log"),
        "generic.csv": write_generic(tel, tmp / "generic.csv"),
    }


def _era5_netcdf(tmp: Path) -> Path:
    from test_wind_readers import _era5_like, _grib_dataset

    ds = _grib_dataset(require_path(SOURCES["gfs.grib2"]))
    path = tmp / "era5.nc"
    _era5_like(ds, [ds.valid_time.values]).to_netcdf(path)
    return path


def _dems(tmp: Path) -> dict[str, Path]:
    from dem_files import jacksboro, write_geotiff, write_hgt, write_netcdf

    dem = jacksboro()
    return {
        "hgt": write_hgt(tmp, dem),
        "dem.tif": write_geotiff(tmp / "dem.tif", dem),
        "dem.nc": write_netcdf(tmp / "dem.nc", dem),
    }


def _terrain(path: Path) -> object:
    from habjax.terrain.load import load_terrain

    t = load_terrain(path)
    heights = np.asarray(t.height_m) if hasattr(t, "height_m") else None
    if heights is not None:
        assert np.all(np.isfinite(heights[~np.isnan(heights)]))
    return t


def _vehicle_file(tmp: Path) -> Path:
    from test_learned import _vehicle

    from habjax.learned import write_vehicle

    return write_vehicle(_vehicle(), tmp / "vehicle.json")


def _facts_files(tmp: Path) -> dict[str, Path]:
    log = require_path(SOURCES["flight.csv"])
    row = {"log": str(log), "balloon": "k1500", "neck_lift_kg": 2.0, "payload_mass_kg": 1.5}
    csv_path = tmp / "facts.csv"
    csv_path.write_text(",".join(row) + "\n" + ",".join(str(v) for v in row.values()) + "\n")
    toml_path = tmp / "facts.toml"
    toml_path.write_text(
        "[[flight]]\n" + "".join(f"{k} = {v!r}\n".replace("'", '"') for k, v in row.items())
    )
    return {"facts.csv": csv_path, "facts.toml": toml_path}


def _corpus(tmp: Path, name: str, src: Path, reader: Callable[[Path], object]) -> dict:
    assert run_reader(reader, src) == "loaded", name  # the undamaged file is fine
    outcomes = {}
    for kind, path in damaged(tmp / f"bad-{name}", name, src.read_bytes()).items():
        outcomes[kind] = run_reader(reader, path)
        if kind in ALWAYS_REFUSED:
            assert outcomes[kind].startswith("refused"), (name, kind, outcomes[kind])
    assert "fifo" in outcomes["fifo"].lower(), (name, outcomes["fifo"])
    assert "loop" in outcomes["symlink_loop"], (name, outcomes["symlink_loop"])
    return outcomes


def test_every_telemetry_format_refuses_malformed_files(tmp_path: Path):
    for name, src in _telemetry_sources(tmp_path).items():
        _corpus(tmp_path, name, src, read_telemetry)


def test_netcdf_winds_refuse_malformed_files(tmp_path: Path):
    _corpus(tmp_path, "era5.nc", _era5_netcdf(tmp_path), load_winds)


def test_dem_readers_refuse_malformed_files(tmp_path: Path):
    (tmp_path / "src").mkdir()
    for name, src in _dems(tmp_path / "src").items():
        _corpus(tmp_path, src.name if name == "hgt" else name, src, _terrain)


def test_vehicle_and_facts_files_refuse_malformed_files(tmp_path: Path):
    from habjax.fit.data import read_launch_facts
    from habjax.learned_flight import load_vehicle

    _corpus(tmp_path, "vehicle.json", _vehicle_file(tmp_path), load_vehicle)
    for name, src in _facts_files(tmp_path).items():
        _corpus(tmp_path, name, src, read_launch_facts)


def test_cusf_dat_special_files(tmp_path: Path):
    """A symlink loop or a directory in place of one ``gfs_*.dat`` file of the cache."""
    gfs = require_path(WINDS / "gfs-2026050118z")
    names = sorted(p.name for p in gfs.glob("gfs_*.dat"))
    for kind in ("loop", "directory"):
        d = tmp_path / kind
        d.mkdir()
        for n in names[1:]:
            (d / n).symlink_to(gfs / n)
        shutil.copy(gfs / "dataset.txt", d / "dataset.txt")
        bad = d / names[0]
        bad.symlink_to(bad) if kind == "loop" else bad.mkdir()
        outcome = run_reader(load_winds, d)
        assert outcome.startswith("refused") or outcome == "loaded", (kind, outcome)
        if outcome.startswith("refused"):
            assert names[0] in outcome, (kind, outcome)
