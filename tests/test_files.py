"""Safe files (issue 9, items 1-4): atomic writes that never replace a device, a FIFO or
a symlink and keep a file's mode; checked inputs; the private cfgrib index cache; short,
sanitised error messages; one writer per output."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import REPO_ROOT

from habjax import cli
from habjax.io import files
from habjax.io.files import FileError, atomic_write, check_input_path, check_output_path

ROOT = os.geteuid() == 0


@pytest.mark.skipif(not ROOT, reason="mknod of a character device needs root")
def test_a_character_device_is_written_in_place(tmp_path: Path):
    null = tmp_path / "null"
    os.mknod(null, 0o666 | stat.S_IFCHR, os.makedev(1, 3))  # the /dev/null device
    atomic_write(null, "prediction\n")
    assert stat.S_ISCHR(os.stat(null).st_mode)  # still the device, not a regular file
    assert os.stat(null).st_rdev == os.makedev(1, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["null"]


def test_a_fifo_is_written_in_place_or_refused(tmp_path: Path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    t0 = time.monotonic()
    with pytest.raises(FileError, match="out: .*FIFO with no reader"):
        atomic_write(fifo, "x")
    assert time.monotonic() - t0 < 5.0  # refused at once, never blocked
    got: list[bytes] = []
    fd = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)  # a reader is waiting
    try:
        reader = threading.Thread(target=lambda: got.append(_read_all(fd)))
        atomic_write(fifo, "through the pipe\n")
        reader.start()
        reader.join(10)
    finally:
        os.close(fd)
    assert got == [b"through the pipe\n"] and stat.S_ISFIFO(os.stat(fifo).st_mode)


def _read_all(fd: int) -> bytes:
    os.set_blocking(fd, True)
    out = b""
    while chunk := os.read(fd, 4096):
        out += chunk
    return out


def test_a_symlink_is_followed_and_stays_a_link(tmp_path: Path):
    target = tmp_path / "real.json"
    target.write_text("old\n")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    assert atomic_write(link, "new\n") == target
    assert link.is_symlink() and target.read_text() == "new\n"
    dangling = tmp_path / "dangling.json"
    dangling.symlink_to(tmp_path / "created.json")
    atomic_write(dangling, "made\n")
    assert dangling.is_symlink() and (tmp_path / "created.json").read_text() == "made\n"


def test_the_mode_of_an_existing_file_is_kept(tmp_path: Path):
    secret = tmp_path / "secret.csv"
    secret.write_text("a\n")
    secret.chmod(0o600)
    atomic_write(secret, "b\n")
    assert stat.S_IMODE(os.stat(secret).st_mode) == 0o600 and secret.read_text() == "b\n"
    old = os.umask(0o027)
    try:
        atomic_write(tmp_path / "new.csv", "c\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "new.csv").st_mode) == 0o640


def test_what_cannot_be_written_is_named(tmp_path: Path):
    (tmp_path / "d").mkdir()
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    for path, match in [
        ("", "empty path"),
        (tmp_path / "d", "is a directory"),
        (loop, "symbolic link loop"),
        (tmp_path / "no" / "x", "does not exist"),
    ]:
        with pytest.raises(FileError, match=f"out: .*{match}"):
            atomic_write(path, "x")
        with pytest.raises(FileError, match=match):
            check_output_path(path)
    with pytest.raises(FileError, match="json: cannot write in /proc"):
        check_output_path("/proc/habjax-fit.json", "json")


def test_inputs_are_checked_before_they_are_opened(tmp_path: Path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    (tmp_path / "f.csv").write_text("x\n")
    assert check_input_path(tmp_path / "f.csv", "sites") == tmp_path / "f.csv"
    assert check_input_path(tmp_path, "winds", directory=True) == tmp_path
    for path, match in [
        (fifo, "is a FIFO"),
        (tmp_path, "is a directory"),
        (loop, "symbolic link loop"),
        (tmp_path / "none", "no such file"),
        ("/dev/null", "is a character device"),
    ]:
        with pytest.raises(FileError, match=f"sites: .*{match}"):
            check_input_path(path, "sites")


def test_predict_refuses_an_empty_out_before_running(capsys):
    argv = ["predict", "--launch-latitude", "52", "--launch-longitude", "0", "--out", ""]
    assert cli.main([*argv, "--launch-datetime", "2026-05-01T00:00Z"]) == 2
    err = capsys.readouterr().err
    assert "--out: empty path" in err and "busy" not in err


def test_the_cfgrib_index_cache_is_private(tmp_path: Path, monkeypatch):
    from habjax.winds.gridded import _grib_index_path

    monkeypatch.delenv("HABJAX_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    grib = tmp_path / "x.grib2"
    grib.write_bytes(b"GRIB")
    cache = files.private_cache_dir("cfgrib-index")
    assert cache == tmp_path / "cache" / "habjax" / "cfgrib-index"
    for d in (cache, cache.parent):
        assert stat.S_IMODE(os.stat(d).st_mode) == 0o700
    assert _grib_index_path(grib).startswith(str(cache) + "/")
    cache.chmod(0o777)  # world-writable: someone could plant an index there
    assert files.private_cache_dir("cfgrib-index") is None
    assert _grib_index_path(grib) == ""  # cfgrib then keeps no index at all
    cache.chmod(0o700)
    if ROOT:
        os.chown(cache, 12345, 12345)  # owned by another user
        assert files.private_cache_dir("cfgrib-index") is None
        os.chown(cache, 0, 0)
    cache.rmdir()
    cache.symlink_to(tmp_path)  # a link to somewhere else
    assert files.private_cache_dir("cfgrib-index") is None


def test_messages_quote_a_short_sanitised_excerpt(tmp_path: Path, capsys):
    quoted = files.excerpt("a\x1bb" * 100)
    assert quoted == "'" + "a\\x1bb" * 13 + "a...'"  # 40 characters, ESC escaped
    assert files.excerpt(b"VAR=secret\x00B=2") == "(binary data, not quoted)"
    env = tmp_path / "environ"  # what /proc/self/environ looks like: one NUL-joined line
    env.write_bytes(b"\x00".join(f"VAR{i}=value{i}".encode() for i in range(200)) + b"SECRET=tail")
    argv = ["predict", "--launch-latitude", "52", "--launch-longitude", "0"]
    rc = cli.main([*argv, "--launch-datetime", "2026-05-01T00:00Z", "--winds", str(env)])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("habjax predict: error: --winds:")
    assert len(err) <= files.MESSAGE_CHARS + 60 and "\x00" not in err
    assert "SECRET" not in err and err.count("\n") == 1
    assert "VAR0=" not in err and "value0" not in err  # binary content is never quoted
    # The real one (issue 9 item 3): not one variable of this process's environment.
    os.environ["HABJAX_TEST_SECRET"] = "s3cr3t-value"
    try:
        for cmd in (["--winds", "/proc/self/environ"], ["--vehicle", "/proc/self/environ"]):
            rc = cli.main([*argv, "--launch-datetime", "2026-05-01T00:00Z", *cmd])
            err = capsys.readouterr().err
            assert rc == 2 and err.startswith(f"habjax predict: error: {cmd[0]}:"), err
            assert not any(f"{k}={v}"[:12] in err for k, v in os.environ.items()), err
        rc = cli.main(["batch", "--sites", "/proc/self/environ", "--out", str(tmp_path / "o")])
        err = capsys.readouterr().err
        assert rc == 2 and "--sites:" in err and "s3cr3t" not in err and "PATH=" not in err
    finally:
        del os.environ["HABJAX_TEST_SECRET"]


def test_output_lock_refuses_a_second_writer_and_dies_with_its_process(tmp_path: Path):
    out = tmp_path / "ellipses.csv"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from habjax.io.files import output_lock\n"
            f"with output_lock({str(out)!r}):\n print('held', flush=True); time.sleep(60)",
        ],
        cwd=REPO_ROOT,
        stdout=subprocess.PIPE,
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline() == b"held\n"
        with pytest.raises(FileError, match="being written by another habjax process"):
            with files.output_lock(out):
                pass
    finally:
        holder.kill()
        holder.wait()
        if holder.stdout:
            holder.stdout.close()
    with files.output_lock(out) as lp:  # the kill released it
        assert lp == tmp_path / "ellipses.csv.lock"


def test_a_fifo_as_winds_or_sites_is_refused_at_once(tmp_path: Path, capsys):
    fifo = tmp_path / "winds.csv"
    os.mkfifo(fifo)  # nobody ever writes to it: opening it would block for ever
    launch = ["--launch-latitude", "52", "--launch-longitude", "0"]
    t0 = time.monotonic()
    rc = cli.main(
        ["predict", *launch, "--launch-datetime", "2026-05-01T00:00Z", "--winds", str(fifo)]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "--winds:" in err and "is a FIFO" in err
    rc = cli.main(
        [
            "batch",
            "--sites",
            str(fifo),
            "--out",
            str(tmp_path / "o.csv"),
            "--launch-datetime",
            "2026-05-01T00:00Z",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "--sites:" in err and "is a FIFO" in err
    assert time.monotonic() - t0 < 30.0


def test_fit_json_is_checked_before_the_fit(capsys):
    from habjax.cli.fit import main as cli_main

    flights = require_flights()
    t0 = time.monotonic()
    rc = cli_main([str(flights), "--json", "/proc/habjax-fit.json"])
    err = capsys.readouterr().err
    assert rc == 2 and "json: cannot write in /proc" in err
    assert time.monotonic() - t0 < 20.0  # refused before any fitting


def require_flights() -> Path:
    from conftest import SHARED_DATA, require_path

    return require_path(SHARED_DATA / "flights" / "eoss" / "EOSS-322-22.csv")


def test_predict_and_batch_outputs_keep_devices_links_and_modes(tmp_path: Path, capsys):
    """Issue 9 item 1 through the commands themselves: ``predict --out`` to a device and
    to a 0600 file behind a symlink, ``batch --out`` to a symlink."""
    secret = tmp_path / "secret.csv"
    secret.write_text("old\n")
    secret.chmod(0o600)
    link = tmp_path / "link.csv"
    link.symlink_to(secret)
    argv = ["predict", "--launch-latitude", "52.2", "--launch-longitude", "0.1"]
    argv += ["--launch-datetime", "2026-05-01T00:00Z", "--format", "csv"]
    outs = [link]
    if ROOT:
        null = tmp_path / "null"
        os.mknod(null, 0o666 | stat.S_IFCHR, os.makedev(1, 3))
        outs.append(null)
    for out in outs:
        assert cli.main([*argv, "--out", str(out)]) == 0, capsys.readouterr().err
    assert link.is_symlink() and stat.S_IMODE(os.stat(secret).st_mode) == 0o600
    assert secret.read_text().startswith("member,outcome,")
    if ROOT:
        assert stat.S_ISCHR(os.stat(tmp_path / "null").st_mode)
    target = tmp_path / "rows.csv"
    target.write_text("")
    target.chmod(0o640)
    blink = tmp_path / "batch.csv"
    blink.symlink_to(target)
    argv = ["batch", "--launch-latitude", "52.2", "--launch-longitude", "0.1"]
    argv += ["--start", "2026-05-01T00:00Z", "--end", "2026-05-01T00:00Z", "--members", "1"]
    assert cli.main([*argv, "--out", str(blink)]) == 0, capsys.readouterr().err
    assert blink.is_symlink() and stat.S_IMODE(os.stat(target).st_mode) == 0o640
    assert "52.2" in target.read_text()
