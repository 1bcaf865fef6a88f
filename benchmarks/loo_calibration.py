"""Calibration statistics of the leave-one-out benchmark (``validate_flights.py``).

* :func:`coverage`: pooled 50 % / 90 % coverage over flights and quantities with the
  binomial standard error at the nominal probability;
* :func:`coverage_by_quantity`: the same per quantity (7 flights each: a 90 % interval
  should miss 0.7 of them), with the exact two-sided binomial probability of the hits
  seen under the nominal (Clopper-Pearson's test, ``scipy.stats.binomtest``): how
  surprising a quantity's misses are, not only how many;
* :func:`time_to_burst_joint`: how the members' time to burst carries the ascent's and
  the burst's uncertainty. Per member ``T = (H - h0) / v`` (burst height above the
  launch over the mean ascent rate), so ``var ln T = var ln (H - h0) + var ln v - 2 cov``:
  a member whose fill is low climbs slower *and* bursts higher (positive ``-cov``: wider
  ``T``); the function gives the members' correlation of ``ln v`` and ``ln (H - h0)``
  and ``sd ln T`` against what independent ascent and burst draws would give;
* :func:`held_out_joint`: the same correlation over the held-out flights' standardised
  errors (observed minus members' median, in members' sds), to set beside it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats

LEVELS = (("in50", 0.5), ("in90", 0.9))


def coverage(rows: list[dict[str, Any]], quantities: Sequence[str]) -> dict[str, Any]:
    """Pooled 50 % / 90 % coverage over flights and ``quantities`` (NaN for no rows,
    e.g. ``--only`` an early burst)."""
    out: dict[str, Any] = {}
    for level, p in LEVELS:
        hits = [r[q][level] for r in rows for q in quantities]
        n = len(hits)
        out[level] = {
            "fraction": float(np.mean(hits)) if n else math.nan,
            "n": n,
            "binomial_se_at_nominal": math.sqrt(p * (1 - p) / n) if n else math.nan,
            "binomial_p_two_sided": float(stats.binomtest(int(sum(hits)), n, p).pvalue)
            if n
            else math.nan,
        }
    return out


def coverage_by_quantity(
    rows: list[dict[str, Any]], quantities: Sequence[str]
) -> dict[str, dict[str, Any]]:
    """Per quantity: for each level the hits, n, fraction, binomial standard error at
    the nominal and the exact two-sided binomial probability of that many hits."""
    return {q: coverage(rows, (q,)) for q in quantities}


def time_to_burst_joint(
    ascent_m_s: np.ndarray, burst_height_m: np.ndarray, time_s: np.ndarray
) -> dict[str, float]:
    """The members' decomposition of ``ln T`` (module docstring): sds of ``ln v``,
    ``ln (H - h0)``, ``ln T``, their correlation, and ``sd ln T`` were ascent and burst
    drawn independently (``hypot`` of the two sds)."""
    la, lh, lt = (np.log(np.asarray(x, float)) for x in (ascent_m_s, burst_height_m, time_s))
    ok = np.isfinite(la) & np.isfinite(lh) & np.isfinite(lt)
    la, lh, lt = la[ok], lh[ok], lt[ok]
    if la.size < 3:
        return {}
    sa, sh = float(np.std(la)), float(np.std(lh))
    return {
        "sd_log_ascent": sa,
        "sd_log_burst_height": sh,
        "sd_log_time": float(np.std(lt)),
        "sd_log_time_if_independent": math.hypot(sa, sh),
        "corr_log_ascent_log_burst": float(np.corrcoef(la, lh)[0, 1]),
    }


def held_out_joint(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Over held-out flights (their ``vehicle`` score rows): the ascent-rate and burst
    errors of the observation about the members' median in members' sds, their
    correlation, and the members' mean correlation (:func:`time_to_burst_joint`)."""
    za = [r["ascent_rate_m_s"]["median_error"] / r["ascent_rate_m_s"]["sd"] for r in rows]
    zb = [r["burst_alt_m"]["median_error"] / r["burst_alt_m"]["sd"] for r in rows]
    members = [r["time_to_burst_joint"]["corr_log_ascent_log_burst"] for r in rows]
    return {
        "z_ascent": za,
        "z_burst": zb,
        "corr_held_out": float(np.corrcoef(za, zb)[0, 1]) if len(rows) >= 3 else math.nan,
        "corr_members_mean": float(np.mean(members)) if members else math.nan,
        "n": len(rows),
    }
