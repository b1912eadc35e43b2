"""Scans and sectors: a LaserScan-shaped scan reduced to the 9 frontal sector distances.

The one implementation of the contract's first step (``docs/contract.md``): scan validation,
the beam -> sector geometry (cached per scan geometry), and the sector distances with their
blind and fault flags, for one scan (the robot's per-scan path) or a batch (the simulator).
:mod:`mapless.runtime.contract` re-exports every public name.

Numpy only: importing this module never imports torch, pymunk, gymnasium or rclpy.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from mapless.runtime.errors import MaplessRuntimeError

N_SECTORS = 9
FRONTAL_FOV_RAD = math.pi
#: Bearings within this many radians of a sector boundary count as on it. LaserScan angles are
#: float32: rounding angle_min and angle_increment moves a nominal boundary beam by up to ~1e-6
#: rad (e.g. a 1° Neato scan's −90° beam arrives at −π/2 − 1e-7). 1e-5 rad absorbs that and is
#: still ~100x finer than any real LiDAR's beam spacing.
BOUNDARY_TOLERANCE_RAD = 1e-5

FloatArray = npt.NDArray[np.float32]


class LaserScanLike(Protocol):
    """Any object with sensor_msgs/LaserScan's fields (rclpy, rosbags, or our own)."""

    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: Any


@dataclass
class Scan:
    """A plain LaserScan-shaped record: what the simulator produces and tests build."""

    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: Any
    angle_max: float = float("nan")
    frame_id: str = "base_scan"


@dataclass(frozen=True)
class SectorSpec:
    """How a scan becomes sectors: the ``spec`` argument of :func:`scan_to_sectors`.

    Attributes:
        max_range_m: distances are capped here; "no return" (+inf) reads as this value.
        mount_yaw_rad: yaw of the LiDAR frame in the robot's base frame (REP 103, CCW > 0).
    """

    max_range_m: float = 3.5
    mount_yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        max_range = finite_float(self.max_range_m, "SectorSpec.max_range_m")
        if max_range <= 0:
            raise MaplessRuntimeError(
                f"SectorSpec.max_range_m must be a finite number > 0, got {self.max_range_m!r}"
            )
        finite_float(self.mount_yaw_rad, "SectorSpec.mount_yaw_rad")


@dataclass(frozen=True)
class Sectors:
    """The result of reducing one scan (or a batch) to sectors.

    Attributes:
        distances: metres, float32, shape (9,) or (N, 9); always finite, in [0, max_range].
        blind: True where a sector had no beam with a distance (then its value is max_range).
        fault: True where every sector is blind: no valid frontal beam, the controller stops.
    """

    distances: FloatArray
    blind: npt.NDArray[np.bool_]
    fault: npt.NDArray[np.bool_] | bool


@dataclass(frozen=True)
class SectorLayout:
    """Which beam falls in which sector, for one scan geometry (cached per geometry)."""

    n_beams: int
    sector_of_beam: npt.NDArray[np.int64]  # -1 outside the frontal field
    order: npt.NDArray[np.int64]  # in-field beam indices grouped by sector
    starts: npt.NDArray[np.int64]  # reduceat starts into ``order`` for covered sectors
    covered: npt.NDArray[np.bool_]  # sectors with at least one beam

    @property
    def uncovered(self) -> list[int]:
        """Sector indices that no beam of this geometry falls in."""
        return [int(k) for k in np.flatnonzero(~self.covered)]


def wrap_angle(angle: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Wrap angles (radians) into [−π, π)."""
    a = np.asarray(angle, dtype=np.float64)
    return np.asarray(np.mod(a + math.pi, 2.0 * math.pi) - math.pi, dtype=np.float64)


def beam_bearings(
    angle_min: float, angle_increment: float, n_beams: int, mount_yaw_rad: float = 0.0
) -> npt.NDArray[np.float64]:
    """Bearing of every beam in the base frame: angle_min + i·increment + mount_yaw, wrapped."""
    i = np.arange(n_beams, dtype=np.float64)
    return wrap_angle(float(angle_min) + i * float(angle_increment) + float(mount_yaw_rad))


def _check_geometry_numbers(angle_min: float, angle_increment: float, n_beams: int) -> None:
    if n_beams <= 0:
        raise MaplessRuntimeError("scan has no beams: expected a non-empty 'ranges', got 0 values")
    if not math.isfinite(angle_min):
        raise MaplessRuntimeError(f"scan angle_min must be finite, got {angle_min!r}")
    if not math.isfinite(angle_increment) or angle_increment == 0.0:
        raise MaplessRuntimeError(
            f"scan angle_increment must be finite and non-zero, got {angle_increment!r}"
        )


@functools.lru_cache(maxsize=64)
def sector_layout(
    angle_min: float, angle_increment: float, n_beams: int, mount_yaw_rad: float = 0.0
) -> SectorLayout:
    """Assign each beam of a scan geometry to one of the 9 frontal sectors (or none).

    Sector k covers bearings [−π/2 + kπ/9, −π/2 + (k+1)π/9); the last one also includes +π/2.
    """
    _check_geometry_numbers(angle_min, angle_increment, n_beams)
    bearings = beam_bearings(angle_min, angle_increment, n_beams, mount_yaw_rad)
    width = FRONTAL_FOV_RAD / N_SECTORS
    half = FRONTAL_FOV_RAD / 2.0
    tol = BOUNDARY_TOLERANCE_RAD
    position = (bearings + half + tol) / width
    sector = np.floor(position).astype(np.int64)
    # The closed right end: bearing within tol above +π/2 belongs to the last sector.
    sector[(sector == N_SECTORS) & (bearings <= half + tol)] = N_SECTORS - 1
    inside = (bearings >= -half - tol) & (bearings <= half + tol)
    sector = np.where(inside & (sector >= 0) & (sector < N_SECTORS), sector, -1)
    in_field = np.flatnonzero(sector >= 0)
    order = in_field[np.argsort(sector[in_field], kind="stable")]
    counts = np.bincount(sector[in_field], minlength=N_SECTORS)
    covered = counts > 0
    boundaries = np.concatenate(([0], np.cumsum(counts)[:-1]))
    starts = boundaries[covered].astype(np.int64)
    sector.setflags(write=False)
    order.setflags(write=False)
    starts.setflags(write=False)
    covered.setflags(write=False)
    return SectorLayout(n_beams, sector, order, starts, covered)


def check_scan_geometry(
    angle_min: float,
    angle_increment: float,
    n_beams: int,
    spec: SectorSpec | None = None,
) -> SectorLayout:
    """Check at configuration time that a scan geometry covers all 9 frontal sectors.

    Raises:
        MaplessRuntimeError: naming the uncovered sectors and their bearing ranges.
    """
    spec = spec or SectorSpec()
    layout = sector_layout(
        float(angle_min), float(angle_increment), int(n_beams), float(spec.mount_yaw_rad)
    )
    if layout.uncovered:
        width = 180.0 / N_SECTORS
        spans = ", ".join(
            f"sector {k} [{-90 + k * width:+.0f}°, {-90 + (k + 1) * width:+.0f}°)"
            for k in layout.uncovered
        )
        last = angle_min + (n_beams - 1) * angle_increment
        raise MaplessRuntimeError(
            "scan does not cover the frontal 180°: no beam falls in "
            f"{spans}. The scan has {n_beams} beams from {math.degrees(angle_min):.1f}° to "
            f"{math.degrees(last):.1f}° (step {math.degrees(angle_increment):.3f}°) with mount "
            f"yaw {math.degrees(spec.mount_yaw_rad):.1f}°; check the driver's angle settings "
            "and the mount_yaw parameter"
        )
    return layout


def _as_float(scan: Any, name: str) -> float:
    try:
        value = getattr(scan, name)
    except AttributeError:
        raise MaplessRuntimeError(
            f"expected a LaserScan-like object with field {name!r}; got a "
            f"{type(scan).__name__} without it"
        ) from None
    if isinstance(value, str | bytes | bool | np.bool_):
        raise MaplessRuntimeError(
            f"scan field {name!r} must be a number, got {type(value).__name__} {value!r}"
        )
    try:
        return float(value)
    except (TypeError, ValueError):
        raise MaplessRuntimeError(
            f"scan field {name!r} must be a number, got {type(value).__name__} {value!r}"
        ) from None
    except OverflowError:
        raise MaplessRuntimeError(
            f"scan field {name!r} must be finite, got an integer too large for a float"
        ) from None


def finite_float(value: Any, what: str) -> float:
    """``value`` as a finite float, or a :class:`MaplessRuntimeError` naming ``what``.

    The one check for every number the runtime is given (scan fields, stamps, odometry,
    goals, parameters): NaN, ±inf, integers beyond the float range (OverflowError in
    ``float()``), strings, booleans and non-numbers are all refused with the same wording.
    """
    if isinstance(value, str | bytes | bool | np.bool_) or value is None:
        raise MaplessRuntimeError(
            f"{what} must be a finite number, got {type(value).__name__} {value!r}"
        )
    try:
        number = float(value)
    except OverflowError:
        raise MaplessRuntimeError(
            f"{what} must be a finite number, got an integer too large for a float"
        ) from None
    except (TypeError, ValueError):
        raise MaplessRuntimeError(
            f"{what} must be a finite number, got {type(value).__name__} {value!r}"
        ) from None
    if not math.isfinite(number):
        raise MaplessRuntimeError(f"{what} must be a finite number, got {number!r}")
    return number


def _to_float32(ranges: Any) -> npt.NDArray[np.float32]:
    """Ranges as float32 (LaserScan's type); finite values beyond float32 become NaN, not inf."""
    arr = np.asarray(ranges)
    if arr.dtype == np.float32:
        return arr
    wide = np.array(arr, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        wide[np.isfinite(wide) & (np.abs(wide) > np.finfo(np.float32).max)] = np.nan
    return wide.astype(np.float32)


def _not_numbers(ranges: Any, what: str) -> MaplessRuntimeError:
    return MaplessRuntimeError(
        "scan 'ranges' must be a sequence of numbers (list, array.array or numpy array), "
        f"got {type(ranges).__name__} {what}"
    )


def _ranges_array(ranges: Any) -> npt.NDArray[np.float32]:
    if isinstance(ranges, str | bytes):
        raise MaplessRuntimeError(
            f"scan 'ranges' must be a sequence of numbers, got {type(ranges).__name__}"
        )
    if type(ranges) is np.ndarray and ranges.dtype == np.float32:
        arr: npt.NDArray[Any] = ranges  # what rosbags gives: nothing to check or convert
    else:
        try:
            arr = np.asarray(ranges)
        except (TypeError, ValueError, OverflowError):
            raise _not_numbers(ranges, "that does not convert to float") from None
        if arr.ndim != 1:
            raise MaplessRuntimeError(
                f"scan 'ranges' must be one-dimensional, got shape {tuple(arr.shape)}"
            )
        kind = arr.dtype.kind
        if kind == "O":
            # A list holding None, strings or ints beyond float64: np.array(..., float) would
            # turn None into NaN (an "invalid reading") and raise OverflowError on huge ints.
            for value in arr.flat:
                if value is None or isinstance(value, str | bytes | bool | np.bool_):
                    raise _not_numbers(ranges, f"holding {type(value).__name__} {value!r}")
        elif kind not in "iuf":
            raise _not_numbers(ranges, f"of dtype {arr.dtype} that does not convert to float")
        try:
            arr = _to_float32(arr)
        except OverflowError:
            raise _not_numbers(ranges, "holding an integer too large for a float") from None
        except (TypeError, ValueError):
            raise _not_numbers(ranges, "that does not convert to float") from None
    if arr.ndim != 1:
        raise MaplessRuntimeError(
            f"scan 'ranges' must be one-dimensional, got shape {tuple(arr.shape)}"
        )
    return arr


def sectors_from_ranges(
    ranges: npt.ArrayLike,
    layout: SectorLayout,
    range_min: float,
    range_max: float,
    max_range_m: float,
) -> Sectors:
    """Reduce ranges of shape (n_beams,) or (N, n_beams) to sectors, for one geometry.

    This is the single implementation; :func:`compute_sectors` (one scan) and
    :func:`compute_sectors_batch` (the simulator's batch) both call it.
    """
    r = _to_float32(ranges)
    single = r.ndim == 1
    r2 = r.reshape(1, -1) if single else np.atleast_2d(r)
    if r2.shape[1] != layout.n_beams:
        raise MaplessRuntimeError(
            f"ranges have {r2.shape[1]} beams but the scan geometry has {layout.n_beams}"
        )
    lo, hi, max_r = reading_limits(range_min, range_max, max_range_m)
    if single and layout.order.size:
        return _sectors_one(r, layout, lo, hi, max_r)
    n = r2.shape[0]
    if layout.starts.size == N_SECTORS:
        out = np.ascontiguousarray(_covered_minima_rows(r2, layout, lo, hi, max_r))
    else:
        out = np.full((n, N_SECTORS), np.inf, dtype=np.float32)
        if layout.order.size:
            out[:, layout.covered] = _covered_minima_rows(r2, layout, lo, hi, max_r)
    blind = out == _INF32  # sector distances are never NaN or -inf
    out[blind] = max_r
    fault: npt.NDArray[np.bool_] = np.asarray(blind.all(axis=1), dtype=np.bool_)
    if single:
        return Sectors(out[0], blind[0], bool(fault[0]))
    return Sectors(out, blind, fault)


_INF32 = np.float32(np.inf)


#: :func:`_covered_minima` takes at most this many scans at once (its (beam, scan) copy of
#: them then stays in the CPU's cache: 40,000 real Hokuyo scans of 512 beams take 81 ms in
#: blocks of 256, 127 ms in blocks of 8,192; AMD EPYC VM). Each scan's sectors depend on that
#: scan alone, so the blocks change no result.
SECTOR_ROWS = 256


def _covered_minima_rows(
    r2: npt.NDArray[np.float32],
    layout: SectorLayout,
    lo: np.float32,
    hi: np.float32,
    max_r: np.float32,
) -> npt.NDArray[np.float32]:
    """:func:`_covered_minima` in blocks of at most SECTOR_ROWS scans."""
    n = r2.shape[0]
    if n <= SECTOR_ROWS:
        return _covered_minima(r2, layout, lo, hi, max_r)
    return np.concatenate(
        [
            _covered_minima(r2[a : a + SECTOR_ROWS], layout, lo, hi, max_r)
            for a in range(0, n, SECTOR_ROWS)
        ]
    )


def _covered_minima(
    r2: npt.NDArray[np.float32],
    layout: SectorLayout,
    lo: np.float32,
    hi: np.float32,
    max_r: np.float32,
) -> npt.NDArray[np.float32]:
    """(N, covered sectors) sector distances of N scans, +inf where a sector has no reading.

    Per beam: a valid reading (lo <= r <= hi) reads min(r, max_r), +inf ("no return") reads
    max_r, -inf ("too close") min(lo, max_r), anything else (NaN, out of limits) is no
    reading. Rows whose in-field readings are all valid, +inf or NaN (what a simulator and
    most LiDARs produce) take the shortcut min(min over the sector's non-NaN readings,
    max_r); the other rows get the rules above.
    The in-field beams are gathered as (beam, scan) rows, so that each sector's minimum is
    one reduction over contiguous rows of N values (``minimum.reduceat`` along the rows of
    (scan, beam) is several times slower).
    """
    rt = r2.T[layout.order]  # (in-field beams grouped by sector, N)
    starts = layout.starts.tolist()
    bounds = list(zip(starts, [*starts[1:], rt.shape[0]], strict=True))
    mins = np.empty((len(bounds), r2.shape[0]), dtype=np.float32)
    for k, (a, b) in enumerate(bounds):
        # NaN readings are no readings: fmin skips them (NaN only where a sector holds
        # nothing else), so real scans with a few NaN take the shortcut too
        np.fmin.reduce(rt[a:b], axis=0, out=mins[k])
    with np.errstate(invalid="ignore"):
        fine = mins.min(axis=0) >= lo  # no all-NaN sector, no -inf, nothing below lo
        above = rt > hi
        if np.count_nonzero(above) != np.count_nonzero(rt == _INF32):
            # some finite reading above hi (every +inf is above the finite hi)
            above &= rt != _INF32
            fine &= ~above.any(axis=0)
    out: npt.NDArray[np.float32] = np.minimum(mins, max_r).T
    if fine.all():
        return out
    rows = np.flatnonzero(~fine)
    x = rt[:, rows]
    with np.errstate(invalid="ignore"):
        valid = (x >= lo) & (x <= hi) & np.isfinite(x)
        dist = np.where(valid, np.minimum(x, max_r), _INF32)
        dist = np.where(np.isposinf(x), max_r, dist)
        dist = np.where(np.isneginf(x), np.minimum(lo, max_r), dist)
    out[rows] = np.stack([dist[a:b].min(axis=0) for a, b in bounds], axis=1)
    return out


def reading_limits(
    range_min: float, range_max: float, max_range_m: float
) -> tuple[np.float32, np.float32, np.float32]:
    """The float32 (lo, hi, max_range) that readings are compared with (docs/contract.md)."""
    # Distances are never negative, whatever range_min a driver reports. range_min = +inf
    # leaves no finite reading valid (and -inf readings at max_range); compute_sectors and
    # compute_sectors_batch refuse non-finite limits before this.
    with np.errstate(over="ignore"):  # limits beyond float32 (1e300) become ±inf
        lo = np.float32(max(range_min, 0.0)) if not math.isnan(range_min) else np.float32(np.inf)
        hi = np.float32(range_max) if not math.isnan(range_max) else np.float32(-np.inf)
    return lo, hi, np.float32(max_range_m)


def sectors_one_scan(
    r: npt.NDArray[np.float32],
    layout: SectorLayout,
    lo: np.float32,
    hi: np.float32,
    max_r: np.float32,
) -> Sectors:
    """:func:`sectors_from_ranges` for one float32 scan whose layout has in-field beams, with
    the limits of :func:`reading_limits` computed once: the controller's cached per-scan path.
    """
    return _sectors_one(r, layout, lo, hi, max_r)


def _sectors_one(
    r: npt.NDArray[np.float32],
    layout: SectorLayout,
    lo: np.float32,
    hi: np.float32,
    max_r: np.float32,
) -> Sectors:
    """The one-scan case of :func:`sectors_from_ranges`: the same result in fewer numpy passes.

    This is the robot's per-scan hot path (see docs/benchmarks.md, "Latency"). It reduces only
    the in-field beams and takes a shortcut when every one of them is a valid reading.
    ``tests/test_latency_guard.py`` checks it against the batched path.
    """
    g = r.take(layout.order)
    mins = np.minimum.reduceat(g, layout.starts)  # NaN wherever a sector holds a NaN
    # Every reading valid <=> lo <= min and max <= hi with no NaN (a NaN fails both tests;
    # min over the sector minima is the min over all in-field beams).
    if lo <= mins.min() and g.max() <= hi:
        # min over min(x, max_r) == min(min over x, max_r); no covered sector can be blind.
        covered = np.minimum(mins, max_r)
        covered_blind: npt.NDArray[np.bool_] | None = None
    else:
        valid = (g >= lo) & (g <= hi)  # NaN and -inf are never valid; +inf only if hi is inf
        d = np.minimum(g, max_r)  # +inf ("no return") already reads max_r
        bad = ~valid
        infinite = np.isinf(g)
        if np.count_nonzero(infinite):
            bad &= ~infinite  # ±inf are readings, not invalid ones
            # -inf ("too close to measure") reads min(range_min, max_range)
            np.maximum(d, lo if lo < max_r else max_r, out=d, where=infinite)
        d[bad] = _INF32  # the "no reading" marker, before the reduction
        covered = np.minimum.reduceat(d, layout.starts)
        covered_blind = covered == _INF32
        covered[covered_blind] = max_r
    if layout.starts.size == N_SECTORS:
        out = covered
        blind = covered_blind if covered_blind is not None else np.zeros(N_SECTORS, np.bool_)
    else:
        out = np.full(N_SECTORS, max_r, dtype=np.float32)
        out[layout.covered] = covered
        blind = ~layout.covered
        if covered_blind is not None:
            blind[layout.covered] = covered_blind
    fault = bool(np.count_nonzero(blind) == N_SECTORS)
    return Sectors(out, blind, fault)


def padded_sector_index(layout: SectorLayout) -> npt.NDArray[np.intp] | None:
    """The beam indices of each sector as one (9, K) matrix, K = the largest sector's beam
    count; a shorter sector repeats its first beam (a minimum does not change when a value
    is repeated). None when a sector has no beam (such a geometry is a fault anyway)."""
    if not bool(layout.covered.all()):
        return None
    counts = np.diff(np.append(layout.starts, layout.order.size))
    width = int(counts.max())
    index = np.empty((N_SECTORS, width), dtype=np.intp)
    for k, (start, count) in enumerate(zip(layout.starts.tolist(), counts.tolist(), strict=True)):
        beams = layout.order[start : start + count]
        index[k, :count] = beams
        index[k, count:] = beams[0]
    index.setflags(write=False)
    return index


def _clip_ufunc() -> Any:
    """numpy's ``clip`` ufunc (what ``np.clip`` calls after ~3 µs of Python-level checks)."""
    core = getattr(np, "_core", None) or getattr(np, "core")  # noqa: B009 (numpy 1.26)
    return core.umath.clip


_clip = _clip_ufunc()
_new = object.__new__


def new_sectors(
    distances: FloatArray, blind: npt.NDArray[np.bool_], fault: npt.NDArray[np.bool_] | bool
) -> Sectors:
    """``Sectors(distances, blind, fault)`` filled in one dict update (a frozen dataclass's
    ``__init__`` sets each field through ``object.__setattr__``): the per-scan path's."""
    sectors: Sectors = _new(Sectors)
    sectors.__dict__.update(distances=distances, blind=blind, fault=fault)
    return sectors


class OneScanSectors:
    """:func:`sectors_from_ranges` for one float32 scan of one geometry, as the controller's
    per-scan step runs it: the beam -> sector index matrix is built once per geometry and
    every intermediate array is preallocated, so one call allocates only its result.

    The same numbers as :func:`sectors_from_ranges` (a minimum is exact, so not merely close).
    A finite reading with ``clip(r, lo, hi) != r`` is out of range: it becomes NaN, which
    ``np.fmin`` skips (NaN and ±inf never equal their clipped value, but are not finite).
    Each sector's minimum (NaN when it holds no reading: blind) is then raised to
    min(lo, max_range), which turns a -inf ("too close") into that value and leaves valid
    readings (>= lo) alone, and ``np.fmin`` with max_range caps it (+inf, "no return", reads
    max_range) and fills the blind sectors with max_range. With lo > hi no finite reading is
    valid: hi is NaN then, so that no clipped value equals its reading.
    ``tests/test_contract_perscan.py`` checks it against the general path. Not thread-safe
    (shared scratch buffers): one per controller.
    """

    def __init__(
        self, index: npt.NDArray[np.intp], lo: np.float32, hi: np.float32, max_r: np.float32
    ) -> None:
        self.index = index
        self.lo, self.hi, self.max_r = lo, hi, max_r
        self.too_close = lo if lo < max_r else max_r
        # 0-d arrays, not numpy scalars: a ufunc takes them without a scalar conversion
        # (0.4 vs 0.8 µs per call on a slow core)
        self._lo = np.array(lo, dtype=np.float32)
        self._hi = np.array(hi if lo <= hi else np.nan, dtype=np.float32)
        self._too_close = np.array(self.too_close, dtype=np.float32)
        self._max_r = np.array(max_r, dtype=np.float32)
        self._clipped = np.empty(index.shape, dtype=np.float32)
        self._bad = np.empty(index.shape, dtype=np.bool_)
        self._finite = np.empty(index.shape, dtype=np.bool_)

    def __call__(self, r: npt.NDArray[np.float32]) -> Sectors:
        # Each line is one numpy call of ~0.4-2 µs on a slow core, the cheapest measured
        # (docs/benchmarks.md, "The per-scan step"); ``out`` positional where numpy allows.
        clipped, bad, finite = self._clipped, self._bad, self._finite
        g = r[self.index]  # (9, K): a fresh copy, cheaper than take(out=) into a buffer
        _clip(g, self._lo, self._hi, clipped)
        np.not_equal(clipped, g, bad)  # out of range, ±inf or NaN
        np.isfinite(g, finite)
        np.logical_and(bad, finite, bad)  # finite and out of range: not a reading
        g[bad] = np.nan
        out = np.fmin.reduce(g, 1)
        blind = np.isnan(out)
        np.maximum(out, self._too_close, out=out)  # -inf -> min(lo, max_r); NaN stays NaN
        np.fmin(out, self._max_r, out=out)
        return new_sectors(out, blind, bool(np.count_nonzero(blind) == N_SECTORS))


def check_range_limits(range_min: float, range_max: float) -> None:
    """Refuse non-finite range limits: a scan with them cannot say which reading is valid.

    ``range_min = +inf`` would make every finite reading invalid while ``-inf`` readings
    ("too close") still read as distances, and ``range_max = ±inf`` or NaN would accept
    or refuse readings at random; no LiDAR driver sends such limits, so they are a fault.
    """
    if not (math.isfinite(range_min) and math.isfinite(range_max)):
        raise MaplessRuntimeError(
            "scan range_min/range_max must be finite numbers, got "
            f"range_min={range_min!r}, range_max={range_max!r}"
        )


def compute_sectors(scan: LaserScanLike, spec: SectorSpec | None = None) -> Sectors:
    """Reduce one LaserScan-like message to 9 sectors, with blind flags and the fault flag.

    Raises:
        MaplessRuntimeError: for input that is not a usable scan (missing fields, wrong
            types, empty ranges, zero or NaN angle_increment, NaN range limits).
    """
    spec = spec or SectorSpec()
    angle_min = _as_float(scan, "angle_min")
    angle_increment = _as_float(scan, "angle_increment")
    range_min = _as_float(scan, "range_min")
    range_max = _as_float(scan, "range_max")
    check_range_limits(range_min, range_max)
    try:
        raw = scan.ranges
    except AttributeError:
        raise MaplessRuntimeError(
            f"expected a LaserScan-like object with field 'ranges'; got a "
            f"{type(scan).__name__} without it"
        ) from None
    ranges = _ranges_array(raw)
    layout = sector_layout(angle_min, angle_increment, int(ranges.size), spec.mount_yaw_rad)
    return sectors_from_ranges(ranges, layout, range_min, range_max, spec.max_range_m)


def scan_to_sectors(scan: LaserScanLike, spec: SectorSpec | None = None) -> FloatArray:
    """The closest distance in each of the 9 frontal sectors, float32 metres, shape (9,).

    Sector 0 is at the robot's right (−90°), sector 8 at its left (+90°). See
    ``docs/contract.md`` for the exact rules on bearings, invalid readings and blind sectors.
    """
    return compute_sectors(scan, spec).distances


def compute_sectors_batch(
    ranges: npt.ArrayLike,
    angle_min: float,
    angle_increment: float,
    range_min: float,
    range_max: float,
    spec: SectorSpec | None = None,
) -> Sectors:
    """Batched :func:`compute_sectors` for N scans that share one geometry: ranges (N, beams)."""
    spec = spec or SectorSpec()
    check_range_limits(float(range_min), float(range_max))
    r = _to_float32(ranges)
    if r.ndim != 2:
        raise MaplessRuntimeError(f"batched ranges must be (N, beams), got shape {r.shape}")
    layout = sector_layout(
        float(angle_min), float(angle_increment), int(r.shape[1]), float(spec.mount_yaw_rad)
    )
    return sectors_from_ranges(r, layout, range_min, range_max, spec.max_range_m)
