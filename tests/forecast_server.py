"""A loopback HTTP server that serves real GRIB2 files in the public GFS bucket layout.

The two real GFS files of ``../shared/data/winds/gfs-grib2`` (pygrib's sample data, see
PROVENANCE.md) are placed as the cycles they are (2011-10-08 00Z +72 h and 2011-01-10
12Z +120 h) under ``gfs.YYYYMMDD/HH/atmos/gfs.tHHz.pgrb2.0p25.fFFF``, each with a wgrib2
style ``.idx`` inventory generated from the file's own messages by eccodes. The handler
answers GET (with single ``Range: bytes=a-b``) and HEAD like S3, 404 for anything else,
logs every request, and can cut a response short or stall it (to test resuming and a
killed fetch). ``etags`` (served path -> ETag) are sent like S3's, which stores a
single-part object's MD5 when it is uploaded (so a file corrupted afterwards no longer
matches its ETag). ``tests/test_terrain_fetch.py`` serves DEM tiles with it.
"""

from __future__ import annotations

import http.server
import os
import shutil
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

WGRIB2_NAMES = {"gh": "HGT", "t": "TMP", "u": "UGRD", "v": "VGRD", "orog": "HGT"}
CYCLES = {
    # served path stem -> shared file
    "gfs.20111008/00/atmos/gfs.t00z.pgrb2.0p25.f072": "gfs.grb",
    "gfs.20110110/12/atmos/gfs.t12z.pgrb2.0p25.f120": "gfs.t12z.pgrbf120.2p5deg.grib2",
}


def wgrib2_inventory(path: Path) -> tuple[str, list[dict]]:
    """``.idx`` text of a GRIB2 file in wgrib2's format, and its messages (offset,
    length, shortName, typeOfLevel, level), read with eccodes."""
    import eccodes

    lines, msgs = [], []
    # NCEP packs u and v into one multi-field GRIB message; wgrib2 lists its fields as
    # n.1, n.2 at the same byte offset.
    eccodes.codes_grib_multi_support_on()
    with open(path, "rb") as fh:
        n, sub, last = 0, 0, -1
        while True:
            h = eccodes.codes_grib_new_from_file(fh)
            if h is None:
                break
            try:
                rec = {
                    "offset": int(eccodes.codes_get(h, "offset")),
                    "length": int(eccodes.codes_get(h, "totalLength")),
                    "short": eccodes.codes_get(h, "shortName"),
                    "tol": eccodes.codes_get(h, "typeOfLevel"),
                    "level": int(eccodes.codes_get(h, "level")),
                    "date": f"{eccodes.codes_get(h, 'dataDate')}"
                    f"{int(eccodes.codes_get(h, 'dataTime')) // 100:02d}",
                    "step": eccodes.codes_get(h, "stepRange"),
                }
            finally:
                eccodes.codes_release(h)
            if rec["offset"] == last:
                sub += 1
                num = f"{n}.{sub}"
                if sub == 2:  # the first field of the message gets its .1 afterwards
                    lines[-1] = lines[-1].replace(f"{n}:", f"{n}.1:", 1)
            else:
                n, sub, last = n + 1, 1, rec["offset"]
                num = str(n)
            msgs.append(rec)
            if rec["tol"] == "isobaricInhPa":
                var = WGRIB2_NAMES.get(rec["short"], rec["short"].upper())
                lev = f"{rec['level']} mb"
            elif rec["tol"] == "surface":
                var = WGRIB2_NAMES.get(rec["short"], rec["short"].upper())
                lev = "surface"
            else:
                var, lev = rec["short"].upper(), f"{rec['level']} {rec['tol']}"
            lines.append(
                f"{num}:{rec['offset']}:d={rec['date']}:{var}:{lev}:{rec['step']} hour fcst:"
            )
    return "\n".join(lines) + "\n", msgs


def build_tree(root: Path, grib_dir: Path) -> dict[str, list[dict]]:
    """Lay out the real files under ``root`` (copies, so a test may corrupt one) with
    their ``.idx``; returns the messages of each served file."""
    out = {}
    for stem, name in CYCLES.items():
        dst = root / stem
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(grib_dir / name, dst)
        text, msgs = wgrib2_inventory(dst)
        (root / (stem + ".idx")).write_text(text)
        out[stem] = msgs
    return out


@dataclass
class Faults:
    """Per-path faults: ``cut[path] = n`` ends the next ranged GET after n bytes (once);
    ``stall[path] = n`` sends n bytes then sleeps (until the client goes away)."""

    cut: dict[str, int] = field(default_factory=dict)
    stall: dict[str, int] = field(default_factory=dict)


class _Handler(http.server.BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    server: _Server

    def log_message(self, format: str, *args: object) -> None:  # quiet
        pass

    def _target(self) -> Path | None:
        rel = self.path.split("?", 1)[0].lstrip("/")
        p = (self.server.root / rel).resolve()
        if self.server.root.resolve() not in p.parents or not p.is_file():
            return None
        return p

    def do_HEAD(self) -> None:
        self.server.log.append(("HEAD", self.path, None))
        p = self._target()
        if p is None:
            self.send_error(404)
            return
        self.send_response(200)
        self.send_header("Content-Length", str(p.stat().st_size))
        self._etag()
        self.end_headers()

    def _etag(self) -> None:
        etag = self.server.etags.get(self.path.split("?", 1)[0])
        if etag is not None:
            self.send_header("ETag", f'"{etag}"')

    def do_GET(self) -> None:
        rng = self.headers.get("Range")
        self.server.log.append(("GET", self.path, rng))
        p = self._target()
        if p is None:
            self.send_error(404)
            return
        data = p.read_bytes()
        if rng is None:
            body, status = data, 200
        else:
            a, b = rng.removeprefix("bytes=").split("-")
            start = int(a)
            end = int(b) if b else len(data) - 1
            body, status = data[start : end + 1], 206
        self.send_response(status)
        self.send_header("Content-Length", str(len(body)))
        if status == 206:
            self.send_header("Content-Range", f"bytes {start}-{start + len(body) - 1}/{len(data)}")
        self._etag()
        self.end_headers()
        path = self.path.split("?", 1)[0]
        faults = self.server.faults
        if status == 206 and path in faults.cut:
            n = faults.cut.pop(path)
            self.wfile.write(body[:n])
            self.wfile.flush()
            self.close_connection = True
            return
        if status == 206 and path in faults.stall:
            self.wfile.write(body[: faults.stall[path]])
            self.wfile.flush()
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and path in faults.stall:
                time.sleep(0.05)
            self.close_connection = True
            return
        self.wfile.write(body)


class _Server(http.server.ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self, root: Path, etags: dict[str, str] | None = None) -> None:
        super().__init__(("127.0.0.1", 0), _Handler)
        self.root = root
        self.log: list[tuple[str, str, str | None]] = []
        self.faults = Faults()
        self.etags = dict(etags or {})


class ForecastServer:
    """``with ForecastServer(root) as srv: srv.url ...`` serves ``root`` on 127.0.0.1."""

    def __init__(self, root: Path, etags: dict[str, str] | None = None) -> None:
        self.httpd = _Server(root, etags)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    @property
    def log(self) -> list[tuple[str, str, str | None]]:
        return self.httpd.log

    @property
    def faults(self) -> Faults:
        return self.httpd.faults

    def __enter__(self) -> ForecastServer:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.httpd.faults.stall.clear()
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(timeout=5)


def corrupt_message_end(path: Path, offset: int, length: int) -> None:
    """Overwrite the ``7777`` end marker of the message at ``offset`` (a corrupt file)."""
    with open(path, "r+b") as fh:
        fh.seek(offset + length - 4)
        fh.write(b"XXXX")
        fh.flush()
        os.fsync(fh.fileno())


@contextmanager
def gfs_bucket(
    www: Path, env: Any = None, *, cache: Path | None = None, bound: bool = False
) -> Iterator[ForecastServer]:
    """The real GFS files of ``../shared/data/winds/gfs-grib2`` laid out under ``www``
    (:func:`build_tree`) and served on 127.0.0.1; the server carries ``www`` and
    ``messages`` (per served file). With ``env`` (a ``pytest.MonkeyPatch``):
    ``$HABJAX_GFS_BASE_URL`` is the server, ``$HABJAX_CACHE_DIR`` is ``cache`` (default
    ``www``'s sibling ``cache``: empty) and the automatic cache bound is off unless
    ``bound``. Skips (fails under ``HABJAX_REQUIRE_DATA``) without the shared data."""
    from tests.conftest import SHARED_DATA, require_path

    messages = build_tree(www, require_path(SHARED_DATA / "winds" / "gfs-grib2"))
    if env is not None:
        env.setenv("HABJAX_CACHE_DIR", str(cache or www.parent / "cache"))
        if not bound:
            env.setenv("HABJAX_CACHE_MAX_GB", "off")
    with ForecastServer(www) as srv:
        if env is not None:
            env.setenv("HABJAX_GFS_BASE_URL", srv.url)
        srv.www, srv.messages = www, messages  # type: ignore[attr-defined]
        yield srv
