"""Regular-grid wind field: the fast lookup shared by every gridded source.

Every gridded source (GFS ``.dat``, GRIB2, NetCDF, soundings, flight-derived profiles) is
resampled once, at load, onto a regular grid in time, altitude, latitude and longitude,
so that a wind evaluation in the engine is one multilinear lookup (16 corners at most)
with no search, measured at about 6x the speed of slicing the
pressure-level column and searching it per member.

Vertical treatment (the same for every source), following CUSF Tawhiri: the altitude of
a point is located in the geopotential-height column of the pressure levels, and u, v
and temperature are linear in height between levels; log-pressure is linear in height
too (exact for an isothermal layer). Resampling happens per grid column at load, so the
horizontal interpolation acts on the resampled columns; with ``dz_m`` = 100 m this
differs from interpolating the level heights horizontally first by far less than the
forecast error (checked against Tawhiri in ``benchmarks/vs_tawhiri.py``).

Extensions, continuous by construction:

* below the lowest level and above the highest, u, v and temperature keep the value of
  the end level, and pressure follows the hydrostatic law of an isothermal layer at that
  temperature (``p = p_end exp(-g0 dz / (R T_end))``); the same law continues beyond the
  resampled altitude range;
* horizontally and in time, outside the domain, values are those of the nearest edge and
  ``inside`` is False, so the engine can flag the member (in time only beyond half the
  data's time step, :data:`TIME_EDGE_CELLS`).

Axes of size 1 (a sounding has one column and one time) are used everywhere: a profile
is "one column used everywhere" and never flags a member as outside.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax import Array, lax
from jax.typing import ArrayLike

from habjax.atmosphere import G0_M_S2, R_AIR_J_KG_K, standard_atmosphere
from habjax.geodesy import mod_360
from habjax.winds.base import WindField, WindSample

__all__ = ["GridWind", "WindDataError", "grid_from_pressure_levels", "profile_wind"]

_LON_TOL_DEG = 1e-6
_N_VARS = 4  # u [m/s], v [m/s], temperature [K], ln(pressure [Pa])


class WindDataError(ValueError):
    """A wind file or array that cannot be used; the message names the source."""


#: Cells beyond the first and last time of a grid that still count as inside: a point
#: there lies no farther from a field than a mid-interval point inside the data does.
#: A launch slipped minutes before the forecast's first field is not a member lost.
TIME_EDGE_CELLS = 0.5


def _axis_cell(
    x: Array, x0: ArrayLike, dx: ArrayLike, n: int, edge: float = 0.0
) -> tuple[Array, Array, Array]:
    """Lower cell index, weight of the upper node, and whether ``x`` is inside the axis
    (or within ``edge`` cells beyond an end; the values there are the end's).

    ``n`` is static (an array shape); size-1 axes return index 0, weight 0, inside.
    """
    if n == 1:
        return jnp.zeros((), jnp.int32), jnp.zeros((), x.dtype), jnp.ones((), bool)
    f = (x - x0) / dx
    tol = 1e-6 * n + edge
    inside = (f >= -tol) & (f <= (n - 1) + tol)
    fc = jnp.clip(f, 0.0, float(n - 1))
    i0 = jnp.minimum(jnp.floor(fc), float(n - 2))
    return i0.astype(jnp.int32), fc - i0, inside


class GridWind(WindField):
    """Wind, temperature and pressure on a regular (member, t, z, lat, lon) grid.

    ``data[m, it, iz, ilat, ilon] = (u, v, T, ln p)`` in (m/s, m/s, K, ln Pa). Axis origins
    and spacings are array leaves (a new file of the same shape does not recompile);
    ``epoch`` and ``time_range`` are host-side float64 values (never used in traced code).
    Build it with :func:`grid_from_pressure_levels` or :func:`profile_wind`.
    """

    data: Array
    t0_s: Array
    dt_s: Array
    z0_m: Array
    dz_m: Array
    lat0_deg: Array
    dlat_deg: Array
    lon0_deg: Array
    dlon_deg: Array
    epoch: np.ndarray
    time_range: np.ndarray
    global_lon: bool = eqx.field(static=True)
    source: str = eqx.field(static=True)
    atmosphere_from_source: bool = eqx.field(static=True)

    # --- host-side metadata -----------------------------------------------------------

    @property
    def epoch_posix_s(self) -> float:
        return float(np.asarray(self.epoch))

    @property
    def time_range_posix_s(self) -> tuple[float, float] | None:
        if self.data.shape[1] == 1:
            return None
        tr = np.asarray(self.time_range, dtype=np.float64)
        return float(tr[0]), float(tr[1])

    @property
    def n_members(self) -> int:
        return int(self.data.shape[0])

    @property
    def has_atmosphere(self) -> bool:
        return self.atmosphere_from_source

    @property
    def shape(self) -> dict[str, int]:
        m, t, z, y, x, _ = self.data.shape
        x = x - 1 if self.global_lon else x
        return {"members": m, "times": t, "altitudes": z, "latitudes": y, "longitudes": x}

    @property
    def lat_range_deg(self) -> tuple[float, float] | None:
        ny = self.data.shape[3]
        if ny == 1:
            return None
        lat0 = float(np.asarray(self.lat0_deg))
        return lat0, lat0 + (ny - 1) * float(np.asarray(self.dlat_deg))

    @property
    def lon_range_deg(self) -> tuple[float, float] | None:
        nx = self.data.shape[4]
        if nx == 1 or self.global_lon:
            return None
        lon0 = float(np.asarray(self.lon0_deg))
        return lon0, lon0 + (nx - 1) * float(np.asarray(self.dlon_deg))

    def contains(self, lat_deg: float, lon_deg: float) -> bool:
        lat_r = self.lat_range_deg
        if lat_r is not None and not (lat_r[0] - 1e-9 <= lat_deg <= lat_r[1] + 1e-9):
            return False
        lon_r = self.lon_range_deg
        if lon_r is not None:
            rel = (lon_deg - lon_r[0]) % 360.0
            if rel > (lon_r[1] - lon_r[0]) + 1e-9:
                return False
        return True

    def describe_domain(self) -> str:
        lat_r, lon_r = self.lat_range_deg, self.lon_range_deg
        lat_s = "all latitudes" if lat_r is None else f"latitude {lat_r[0]:g} to {lat_r[1]:g}"
        if lon_r is None:
            lon_s = "all longitudes"
        else:
            w, e = (((x + 180.0) % 360.0) - 180.0 for x in lon_r)
            lon_s = f"longitude {w:g} to {e:g} (eastwards)"
        return f"{lat_s}, {lon_s}"

    def describe(self) -> str:
        s = self.shape
        parts = [f"{self.source}: {s['times']} times x {s['altitudes']} altitudes"]
        parts.append(f"x {s['latitudes']} lat x {s['longitudes']} lon")
        if s["members"] > 1:
            parts.append(f"x {s['members']} members")
        return " ".join(parts)

    # --- traced lookup ----------------------------------------------------------------

    def _gather(
        self,
        t_s: ArrayLike,
        lat_deg: ArrayLike,
        lon_deg: ArrayLike,
        alt_m: ArrayLike,
        member: ArrayLike,
        n_vars: int,
    ) -> tuple[Array, Array, Array]:
        """Multilinear values of the first ``n_vars`` variables at one point.

        One ``dynamic_slice`` of the (2 x 2 x 2 x 2 x n_vars) block around the point (an
        XLA gather of one contiguous-ish block per member under vmap, much cheaper on CPU
        than 16 separate corner gathers), then the weights. Global grids carry a copy of
        their first longitude at the end, so the block never wraps.
        Returns the values, the inside flag, and the altitude beyond the grid's range.
        """
        nm, nt, nz, ny, nxp, nv = self.data.shape
        nx = nxp - 1 if self.global_lon else nxp
        dtype = self.data.dtype
        t = jnp.asarray(t_s, dtype)
        lat = jnp.asarray(lat_deg, dtype)
        lon = jnp.asarray(lon_deg, dtype)
        z = jnp.asarray(alt_m, dtype)
        it, wt, in_t = _axis_cell(t, self.t0_s, self.dt_s, nt, TIME_EDGE_CELLS)
        iz, wz, _ = _axis_cell(z, self.z0_m, self.dz_m, nz)
        iy, wy, in_y = _axis_cell(lat, self.lat0_deg, self.dlat_deg, ny)
        if nx == 1:
            ix, wx, in_x = _axis_cell(lon, self.lon0_deg, self.dlon_deg, 1)
        else:
            rel = mod_360(lon - self.lon0_deg)
            if self.global_lon:
                f = jnp.clip(rel / self.dlon_deg, 0.0, float(nx) - 1e-3)
                i0 = jnp.floor(f)
                ix, wx, in_x = i0.astype(jnp.int32), f - i0, jnp.ones((), bool)
            else:
                # Points west of the grid map to rel near 360: send them to the west edge.
                span = (nx - 1) * self.dlon_deg
                rel = jnp.where(rel > 0.5 * (span + 360.0), rel - 360.0, rel)
                ix, wx, in_x = _axis_cell(rel, 0.0, self.dlon_deg, nx)
        m = jnp.clip(jnp.asarray(member, jnp.int32), 0, nm - 1) if nm > 1 else jnp.int32(0)
        sizes = (1, min(nt, 2), min(nz, 2), min(ny, 2), min(nxp, 2), n_vars)
        zero = jnp.zeros((), jnp.int32)
        block = lax.dynamic_slice(self.data, (m, it, iz, iy, ix, zero), sizes)[0]
        # Contract one axis at a time with its (1 - w, w) weights (size-1 axes: weight 1).
        for w, size in ((wt, sizes[1]), (wz, sizes[2]), (wy, sizes[3]), (wx, sizes[4])):
            block = block[0] * (1.0 - w) + block[1] * w if size == 2 else block[0]
        z_top = self.z0_m + (nz - 1) * self.dz_m
        excess = jnp.maximum(z - z_top, 0.0) - jnp.maximum(self.z0_m - z, 0.0)
        return block, in_t & in_y & in_x, excess

    def __call__(
        self,
        t_s: ArrayLike,
        lat_deg: ArrayLike,
        lon_deg: ArrayLike,
        alt_m: ArrayLike,
        member: ArrayLike = 0,
    ) -> WindSample:
        out, inside, excess = self._gather(t_s, lat_deg, lon_deg, alt_m, member, _N_VARS)
        temp = out[2]
        lnp = out[3] - G0_M_S2 * excess / (R_AIR_J_KG_K * temp)
        return WindSample(out[0], out[1], temp, jnp.exp(lnp), inside)

    def uv(
        self,
        t_s: ArrayLike,
        lat_deg: ArrayLike,
        lon_deg: ArrayLike,
        alt_m: ArrayLike,
        member: ArrayLike = 0,
    ) -> tuple[Array, Array, Array]:
        out, inside, _ = self._gather(t_s, lat_deg, lon_deg, alt_m, member, 2)
        return out[0], out[1], inside


# --- builders (host side, numpy) --------------------------------------------------------


def _regular_axis(values: np.ndarray, name: str, source: str) -> tuple[float, float]:
    """Origin and spacing of a regular, strictly increasing axis."""
    if values.size == 1:
        return float(values[0]), 1.0
    d = np.diff(values)
    if np.any(d <= 0):
        raise WindDataError(f"{source}: {name} axis is not strictly monotonic")
    step = float(np.median(d))
    if np.max(np.abs(d - step)) > 1e-3 * abs(step) + 1e-9:
        raise WindDataError(
            f"{source}: {name} axis is not regularly spaced (steps {np.unique(d)[:5]}...);"
            " habjax needs a regular grid"
        )
    return float(values[0]), step


def _hydrostatic_temperature(height_m: np.ndarray, pressure_pa: np.ndarray) -> np.ndarray:
    """Temperature [K] at each level from layer thickness (hypsometric equation).

    The layer-mean temperature ``g0 dH / (R ln(p_k / p_k+1))`` is assigned to the layer's
    mid-height and interpolated back to the levels (end levels take the end layer's
    value). This is the virtual temperature the heights imply; used when a source
    carries heights but no temperature (CUSF ``.dat``).
    """
    dh = np.diff(height_m, axis=-3)
    dlnp = np.log(pressure_pa[:-1] / pressure_pa[1:])[:, None, None]
    t_layer = G0_M_S2 * dh / (R_AIR_J_KG_K * dlnp)
    t = np.empty_like(height_m)
    t[..., 0, :, :] = t_layer[..., 0, :, :]
    t[..., -1, :, :] = t_layer[..., -1, :, :]
    # Weighted by thickness: the level between two layers gets the thickness-weighted mean.
    w0 = dh[..., 1:, :, :]
    w1 = dh[..., :-1, :, :]
    t[..., 1:-1, :, :] = (t_layer[..., :-1, :, :] * w0 + t_layer[..., 1:, :, :] * w1) / (w0 + w1)
    return np.clip(t, 150.0, 350.0)


def _resample_columns(
    z_grid: np.ndarray,
    height: np.ndarray,
    values: Sequence[np.ndarray],
    lnp_levels: np.ndarray,
    temperature: np.ndarray,
) -> np.ndarray:
    """Resample level columns onto ``z_grid``: returns (..., nz, 4) of (u, v, T, ln p).

    ``height`` and each value array have shape (cols, nlev) with height increasing along
    the level axis; ``lnp_levels`` is (cols, nlev).
    """
    ncol, nlev = height.shape
    nz = z_grid.size
    # k = number of levels at or below z (0 below the column, nlev above it), counted by
    # scattering each level to the first grid node at or above it and summing upwards.
    z0, dz = z_grid[0], z_grid[1] - z_grid[0] if nz > 1 else 1.0
    first = np.clip(np.ceil((height - z0) / dz - 1e-9), 0, nz).astype(np.int64)
    flat = (np.arange(ncol)[:, None] * (nz + 1) + first).ravel()
    counts = np.bincount(flat, minlength=ncol * (nz + 1)).reshape(ncol, nz + 1)
    k = np.cumsum(counts[:, :nz], axis=1)
    below = k == 0
    above = k == nlev
    k0 = np.clip(k - 1, 0, nlev - 2)
    rows = np.arange(ncol)[:, None]
    h0 = height[rows, k0]
    h1 = height[rows, k0 + 1]
    w = np.clip((z_grid[None, :] - h0) / (h1 - h0), 0.0, 1.0)
    out = np.empty((ncol, nz, _N_VARS), dtype=np.float64)
    for j, arr in enumerate([*values, temperature]):
        out[..., j] = arr[rows, k0] * (1.0 - w) + arr[rows, k0 + 1] * w
    lnp = lnp_levels[rows, k0] * (1.0 - w) + lnp_levels[rows, k0 + 1] * w
    # Hydrostatic isothermal continuation outside the column.
    t_bot = temperature[:, :1]
    t_top = temperature[:, -1:]
    lnp_bot = lnp_levels[:, :1] - G0_M_S2 * (z_grid[None, :] - height[:, :1]) / (
        R_AIR_J_KG_K * t_bot
    )
    lnp_top = lnp_levels[:, -1:] - G0_M_S2 * (z_grid[None, :] - height[:, -1:]) / (
        R_AIR_J_KG_K * t_top
    )
    out[..., 3] = np.where(below, lnp_bot, np.where(above, lnp_top, lnp))
    return out


def _make_grid(
    data: np.ndarray,
    times_posix_s: np.ndarray,
    z0: float,
    dz: float,
    lat: np.ndarray,
    lon: np.ndarray,
    source: str,
    atmosphere_from_source: bool,
    dtype: type,
) -> GridWind:
    t0, dt = _regular_axis(times_posix_s, "time", source)
    lat0, dlat = _regular_axis(lat, "latitude", source)
    lon0, dlon = _regular_axis(lon, "longitude", source)
    global_lon = lon.size > 1 and abs(lon.size * dlon - 360.0) < 1e-6 * 360
    if lon.size > 1 and lon.size * dlon > 360.0 + 1e-6:
        raise WindDataError(f"{source}: longitude axis spans more than 360 degrees")
    if global_lon:
        # Repeat the first longitude at the end so a lookup block never wraps.
        data = np.concatenate([data, data[..., :1, :]], axis=-2)
    as_arr = lambda x: jnp.asarray(x, dtype)
    return GridWind(
        data=jnp.asarray(data, dtype),
        t0_s=as_arr(0.0),
        dt_s=as_arr(dt),
        z0_m=as_arr(z0),
        dz_m=as_arr(dz),
        lat0_deg=as_arr(lat0),
        dlat_deg=as_arr(dlat),
        lon0_deg=as_arr(lon0),
        dlon_deg=as_arr(dlon),
        epoch=np.asarray(t0, np.float64),
        time_range=np.asarray([t0, float(times_posix_s[-1])], np.float64),
        global_lon=global_lon,
        source=source,
        atmosphere_from_source=atmosphere_from_source,
    )


def _normalise_lon(lon_deg: np.ndarray, arrays: list[np.ndarray], source: str):
    """Make longitudes strictly increasing (unwrapping a 0/360 or -180/180 seam)."""
    lon = np.asarray(lon_deg, np.float64)
    if lon.size > 1 and lon[1] < lon[0]:
        lon = lon[::-1]
        arrays = [a[..., ::-1] for a in arrays]
    if lon.size > 1:
        lon = np.unwrap(lon, period=360.0)
    lon0 = ((lon[0] + 180.0) % 360.0) - 180.0
    lon = lon - lon[0] + lon0
    return lon, arrays


def grid_from_pressure_levels(
    *,
    times_posix_s: ArrayLike,
    pressure_pa: ArrayLike,
    lat_deg: ArrayLike,
    lon_deg: ArrayLike,
    height_m: np.ndarray,
    u_m_s: np.ndarray,
    v_m_s: np.ndarray,
    temperature_k: np.ndarray | None = None,
    source: str,
    dz_m: float = 100.0,
    dtype: type = np.float32,
) -> GridWind:
    """Build a :class:`GridWind` from fields on pressure levels.

    Args:
        times_posix_s: (nt,) valid times [POSIX s], increasing and regularly spaced.
        pressure_pa: (nlev,) pressure of each level [Pa], any order.
        lat_deg, lon_deg: (nlat,), (nlon,) regular axes, either direction; longitude in
            0..360 or -180..180 (a grid crossing the seam is unwrapped).
        height_m: geopotential height [m] of shape (n_members, nt, nlev, nlat, nlon), or
            (nt, nlev, nlat, nlon) for a single member.
        u_m_s, v_m_s: eastward and northward wind [m/s], same shape.
        temperature_k: air temperature [K], same shape; None derives the layer
            temperature from the thickness of the height field (hypsometric equation).
        source: name of the file or directory, used in messages.
        dz_m: vertical spacing [m] of the resampled altitude grid.
        dtype: storage dtype of the device arrays (float32 by default).

    Raises:
        WindDataError: shapes disagree, non-finite values, heights that do not rise as
            pressure falls, axes that are not regular, or values outside the physical
            ranges of :mod:`habjax.winds.sanity`.
    """
    times = np.atleast_1d(np.asarray(times_posix_s, np.float64))
    p = np.asarray(pressure_pa, np.float64).ravel()
    lat = np.asarray(lat_deg, np.float64).ravel()
    arrays = [np.asarray(a, np.float64) for a in (height_m, u_m_s, v_m_s)]
    if temperature_k is not None:
        arrays.append(np.asarray(temperature_k, np.float64))
    if arrays[0].ndim == 4:
        arrays = [a[None] for a in arrays]
    expected = (arrays[0].shape[0], times.size, p.size, lat.size, np.size(lon_deg))
    for name, a in zip(("height", "u", "v", "temperature"), arrays, strict=False):
        if a.shape != expected:
            raise WindDataError(
                f"{source}: {name} has shape {a.shape}, expected (members, times, levels,"
                f" lat, lon) = {expected}"
            )
        if not np.all(np.isfinite(a)):
            raise WindDataError(f"{source}: {name} contains non-finite values")
    if p.size < 2:
        raise WindDataError(f"{source}: need at least two pressure levels, found {p.size}")
    order = np.argsort(-p)  # increasing height
    p = p[order]
    arrays = [a[:, :, order] for a in arrays]
    if lat.size > 1 and lat[1] < lat[0]:
        lat = lat[::-1]
        arrays = [a[..., ::-1, :] for a in arrays]
    lon, arrays = _normalise_lon(np.asarray(lon_deg), arrays, source)
    height = arrays[0]
    if np.any(np.diff(height, axis=2) <= 0):
        bad = int(np.sum(np.any(np.diff(height, axis=2) <= 0, axis=2)))
        raise WindDataError(
            f"{source}: geopotential height does not rise as pressure falls in {bad} columns"
        )
    _check_levels(source, p, *arrays)
    if temperature_k is None:
        temperature = _hydrostatic_temperature(height, p)
    else:
        temperature = arrays[3]
    nm, nt, nlev, ny, nx = height.shape
    z0 = min(math.floor(float(height[:, :, 0].min()) / dz_m) * dz_m, 0.0) - dz_m
    z1 = math.ceil(float(height[:, :, -1].max()) / dz_m) * dz_m
    z_grid = np.arange(z0, z1 + 0.5 * dz_m, dz_m)

    def cols(a: np.ndarray) -> np.ndarray:  # (nm, nt, nlev, ny, nx) -> (cols, nlev)
        return np.moveaxis(a, 2, -1).reshape(-1, nlev)

    lnp = np.broadcast_to(np.log(p)[:, None, None], (nlev, ny, nx))
    data = np.empty((nm, nt, z_grid.size, ny, nx, _N_VARS), dtype=dtype)
    # One (member, time) slab at a time keeps the float64 temporaries small.
    for im in range(nm):
        for it in range(nt):
            res = _resample_columns(
                z_grid,
                cols(height[im, it][None, None]),
                [cols(arrays[1][im, it][None, None]), cols(arrays[2][im, it][None, None])],
                cols(lnp[None, None]),
                cols(temperature[im, it][None, None]),
            )
            data[im, it] = np.moveaxis(res.reshape(ny, nx, z_grid.size, _N_VARS), 2, 0)
    return _make_grid(data, times, z0, dz_m, lat, lon, source, True, dtype)


def profile_wind(
    *,
    height_m: ArrayLike,
    u_m_s: ArrayLike,
    v_m_s: ArrayLike,
    temperature_k: ArrayLike | None = None,
    pressure_pa: ArrayLike | None = None,
    time_posix_s: float | None = None,
    source: str,
    dz_m: float = 50.0,
    dtype: type = np.float32,
) -> GridWind:
    """A single-column wind field (sounding or flight-derived), used everywhere.

    Args:
        height_m: (nlev,) geopotential height of each level [m], any order.
        u_m_s, v_m_s: (nlev,) eastward / northward wind [m/s]; NaN where missing (such
            levels are skipped for the wind only).
        temperature_k: (nlev,) [K] or None; pressure_pa: (nlev,) [Pa] or None. Missing
            ones come from the US Standard Atmosphere 1976 at the same height; NaNs are
            skipped per variable.
        time_posix_s: valid time of the profile (metadata; a profile has no time axis).
        source: name for messages. dz_m: resampling step [m].

    Raises:
        WindDataError: fewer than two levels with wind, non-finite heights, values
            outside the physical ranges of :mod:`habjax.winds.sanity`, or a pressure
            that rises with height.
    """
    h = np.asarray(height_m, np.float64).ravel()
    u = np.asarray(u_m_s, np.float64).ravel()
    v = np.asarray(v_m_s, np.float64).ravel()
    if not (h.size == u.size == v.size):
        raise WindDataError(f"{source}: height, u and v lengths differ")
    if not np.all(np.isfinite(h)):
        raise WindDataError(f"{source}: non-finite heights")
    _check_profile(source, h, u, v, temperature_k, pressure_pa)
    has_atm = temperature_k is not None and pressure_pa is not None
    std = standard_atmosphere(h)
    t = np.asarray(temperature_k if temperature_k is not None else std.temperature, np.float64)
    p = np.asarray(pressure_pa if pressure_pa is not None else std.pressure, np.float64)
    ok_wind = np.isfinite(u) & np.isfinite(v)
    if ok_wind.sum() < 2:
        raise WindDataError(f"{source}: fewer than two levels with wind (found {ok_wind.sum()})")
    z0 = min(math.floor(h.min() / dz_m) * dz_m, 0.0) - dz_m
    z1 = math.ceil(h.max() / dz_m) * dz_m
    z_grid = np.arange(z0, z1 + 0.5 * dz_m, dz_m)

    def interp(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ok = np.isfinite(values)
        hh, idx = np.unique(h[ok], return_index=True)
        vv = values[ok][idx]
        if hh.size == 0:
            raise WindDataError(f"{source}: a variable has no valid level")
        return np.interp(z_grid, hh, vv), hh, vv

    hu, idx = np.unique(h[ok_wind], return_index=True)
    u_grid = np.interp(z_grid, hu, u[ok_wind][idx])
    v_grid = np.interp(z_grid, hu, v[ok_wind][idx])
    t_grid, _, _ = interp(t)
    ok_p = np.isfinite(p) & (p > 0)
    hp, ip = np.unique(h[ok_p], return_index=True)
    lnp_lev = np.log(p[ok_p][ip])
    if hp.size < 1:
        raise WindDataError(f"{source}: no valid pressure")
    lnp_grid = np.interp(z_grid, hp, lnp_lev)
    # Hydrostatic isothermal continuation beyond the pressure levels.
    below, above = z_grid < hp[0], z_grid > hp[-1]
    lnp_grid[below] = lnp_lev[0] - G0_M_S2 * (z_grid[below] - hp[0]) / (
        R_AIR_J_KG_K * t_grid[below]
    )
    lnp_grid[above] = lnp_lev[-1] - G0_M_S2 * (z_grid[above] - hp[-1]) / (
        R_AIR_J_KG_K * t_grid[above]
    )
    data = np.stack([u_grid, v_grid, t_grid, lnp_grid], axis=-1)
    data = data[None, None, :, None, None, :]
    times = np.array([time_posix_s if time_posix_s is not None else 0.0])
    return _make_grid(data, times, z0, dz_m, np.zeros(1), np.zeros(1), source, has_atm, dtype)


def _check_levels(source: str, p_pa: np.ndarray, *arrays: np.ndarray) -> None:
    """Physical ranges of fields on pressure levels (:mod:`habjax.winds.sanity`):
    ``arrays`` are height, u, v and optionally temperature, (members, times, levels,
    lat, lon)."""
    from habjax.winds import sanity

    axes = ("member", "time", "level", "latitude row", "longitude column")
    height, u, v = arrays[:3]
    sanity.check_range(height, "geopotential height", "m", *sanity.HEIGHT_RANGE_M, source, axes)
    sanity.check_wind(u, v, source, axes)
    if len(arrays) > 3:
        t_lo, t_hi = sanity.TEMPERATURE_RANGE_K
        sanity.check_range(arrays[3], "temperature", "K", t_lo, t_hi, source, axes)
    sanity.check_height_pressure(height, p_pa, source, level_axis=2)


def _check_profile(
    source: str,
    h: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    temperature_k: ArrayLike | None,
    pressure_pa: ArrayLike | None,
) -> None:
    """Physical ranges and monotonicity of one column (:mod:`habjax.winds.sanity`)."""
    from habjax.winds import sanity

    sanity.check_range(h, "height", "m", *sanity.HEIGHT_RANGE_M, source)
    sanity.check_wind(u, v, source)
    if temperature_k is not None:
        t_lo, t_hi = sanity.TEMPERATURE_RANGE_K
        t = np.asarray(temperature_k, np.float64).ravel()
        sanity.check_range(t, "temperature", "K", t_lo, t_hi, source)
    if pressure_pa is not None:
        p = np.asarray(pressure_pa, np.float64).ravel()
        sanity.check_height_pressure(h, p, source)
        sanity.check_pressure_falls(h, p, source)
