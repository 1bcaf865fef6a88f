"""The JSON answer of ``/api/v1/`` written straight from a flight's arrays (the hot path).

:meth:`habjax.server_core.ServerState.body` builds Tawhiri's response as a dict (one dict
per trajectory point, a ``datetime`` per point); :func:`prediction_json` writes the same
bytes without them: each column (times as ``datetime64[us]``, latitudes, longitudes
0..360, altitudes) is serialised once by orjson as a numpy array, split into its items,
and interleaved with the fixed key text by slice assignment, so the per-point cost is a
few list slots, not a dict, a ``datetime`` and their serialisation. Same orjson, same
options, same key order: the bytes equal ``orjson.dumps(body(...))``
(``tests/test_server_json.py`` checks it on the benchmark's request mix).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import orjson

from habjax.server_engine import FlightOut

__all__ = ["ORJSON_OPTIONS", "dumps", "prediction_json", "document_json"]

#: Trajectory datetimes are naive UTC: written as RFC 3339 with a "Z".
ORJSON_OPTIONS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NAIVE_UTC | orjson.OPT_UTC_Z

_KEYS = (b'{"datetime":', b',"latitude":', b',"longitude":', b',"altitude":', b"},")
_WIDTH = 2 * len(_KEYS) - 1  # list slots per point: 5 key texts and 4 values


def dumps(doc: Any) -> bytes:
    return orjson.dumps(doc, option=ORJSON_OPTIONS)


def _items(a: np.ndarray) -> list[bytes]:
    """The JSON text of each element of a 1-D array (orjson's, as for the Python list of
    it: float64, whose shortest text is that of the Python float)."""
    if a.dtype.kind == "f" and a.dtype != np.float64:
        a = a.astype(np.float64)
    if not a.flags.c_contiguous:
        a = np.ascontiguousarray(a)
    return orjson.dumps(a, option=ORJSON_OPTIONS)[1:-1].split(b",")


def _points(out: FlightOut) -> list[bytes]:
    """The flight's points as list slots: point ``i`` is ``slots[9 i: 9 i + 9]``, each
    point's text ending in ``},`` (the comma is cut at the end of a stage)."""
    n = len(out.t_s)
    # As habjax.server_tawhiri.datetimes: POSIX microseconds, rounded.
    us = np.round((out.row.launch_posix_s + out.t_s) * 1e6).astype(np.int64)
    cols = (
        us.astype("datetime64[us]"),
        out.lat_deg,
        out.lon_deg % 360.0,
        out.alt_m,
    )
    slots: list[bytes] = [b""] * (_WIDTH * n)
    for k, key in enumerate(_KEYS):
        slots[2 * k :: _WIDTH] = [key] * n
    for k, col in enumerate(cols):
        slots[2 * k + 1 :: _WIDTH] = _items(col)
    return slots


def prediction_json(out: FlightOut) -> bytes:
    """Tawhiri's ``prediction`` (:func:`habjax.server_tawhiri.stages`) as JSON bytes:
    ``ascent`` then ``descent`` (or ``float``), sharing the burst / float-reached point."""
    second = b"float" if out.row.profile == "float" else b"descent"
    n = len(out.t_s)
    cut = out.split if out.split is not None else n - 1
    slots = _points(out)
    first = b"".join(slots[: _WIDTH * (cut + 1)])[:-1]
    rest = b"".join(slots[_WIDTH * cut : _WIDTH * n])[:-1]
    return b"".join(
        (
            b'[{"stage":"ascent","trajectory":[',
            first,
            b']},{"stage":"',
            second,
            b'","trajectory":[',
            rest,
            b"]}]",
        )
    )


def document_json(head: dict[str, Any], out: FlightOut, tail: dict[str, Any]) -> bytes:
    """``{**head, "prediction": ..., **tail}`` as JSON bytes (key order kept): orjson for
    ``head`` and ``tail`` (one call each; both non-empty), :func:`prediction_json` for
    the trajectory, spliced between them."""
    return b"".join(
        (dumps(head)[:-1], b',"prediction":', prediction_json(out), b",", dumps(tail)[1:])
    )
