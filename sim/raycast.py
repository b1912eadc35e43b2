"""Vectorized 2D raycasting for N worlds at once (numpy only).

Geometry is a flat list of one-sided segments and circles, each tagged with the world (env)
it belongs to. A segment a→b has its free side on its right (the outside of a
counter-clockwise polygon), so a ray can only hit it from that side; back faces are skipped.

Instead of testing every beam against every segment (N·B·S work), each front-facing segment
and each circle is projected to the interval of beam indices it covers as seen from the
sensor; only those (beam, primitive) pairs are intersected, and the closest hit per beam is
kept with ``np.minimum.at``. The work is proportional to the number of beams times the
number of surfaces each beam crosses (typically 1–3), not to the size of the world.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from mapless.sim.kernels import cast_rays_compiled, use_numba

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

TWO_PI = 2.0 * math.pi


def _pairs(lo: I64, hi: I64, n_beams: int) -> tuple[I64, I64]:
    """Expand inclusive beam-index intervals [lo, hi] (clipped) to (primitive, beam) pairs."""
    lo = np.maximum(lo, 0)
    counts = np.minimum(hi, n_beams - 1) - lo
    counts += 1
    np.maximum(counts, 0, out=counts)
    ends = counts.cumsum()
    total = int(ends[-1]) if ends.size else 0
    prim = np.arange(lo.size, dtype=np.int64).repeat(counts)
    starts = ends - counts
    starts -= lo
    beam = np.arange(total, dtype=np.int64) - starts.repeat(counts)
    return prim, beam


def _intervals(r_lo: F64, width: F64, inc: float) -> tuple[I64, I64, I64]:
    """Beam-index intervals (primitive index, lo, hi) covering angles [r_lo, r_lo + width].

    ``r_lo`` is in [0, 2π); an interval that wraps past 2π gets a second piece at negative
    angles (only those primitives pay for it). Returns concatenated lo, hi of all pieces and
    the primitive index of each piece through the caller's ``% n`` convention.
    """
    end = r_lo + width
    lo = np.ceil(r_lo / inc - 1e-9).astype(np.int64)
    hi = np.floor(end / inc + 1e-9).astype(np.int64)
    wrap = (end > TWO_PI - 1e-12).nonzero()[0]
    if wrap.size:
        lo2 = np.ceil((r_lo.take(wrap) - TWO_PI) / inc - 1e-9).astype(np.int64)
        hi2 = np.floor((end.take(wrap) - TWO_PI) / inc + 1e-9).astype(np.int64)
        return np.concatenate((lo, lo2)), np.concatenate((hi, hi2)), wrap
    return lo, hi, wrap


_BEAM_CACHE: dict[tuple[int, float], npt.NDArray[np.float32]] = {}


def _beam_dirs(n_beams: int, inc: float) -> npt.NDArray[np.float32]:
    """(n_beams, 2) float32 cos, sin of every beam's angle from beam 0 (cached)."""
    key = (n_beams, inc)
    if key not in _BEAM_CACHE:
        k = np.arange(n_beams, dtype=np.float64) * inc
        dirs = np.stack([np.cos(k), np.sin(k)], axis=1).astype(np.float32)
        dirs.setflags(write=False)
        _BEAM_CACHE[key] = dirs
    return _BEAM_CACHE[key]


def _beam_cos_sin(
    n_beams: int, inc: float
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """The columns of :func:`_beam_dirs` as contiguous arrays (cached)."""
    key = (n_beams, inc)
    if key not in _BEAM_COS_SIN:
        dirs = _beam_dirs(n_beams, inc)
        _BEAM_COS_SIN[key] = (dirs[:, 0].copy(), dirs[:, 1].copy())
    return _BEAM_COS_SIN[key]


_BEAM_COS_SIN: dict[tuple[int, float], tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]] = {}

#: Up to this many worlds, :func:`_cast_rays_padded_few` is faster; above, the batch version.
FEW_WORLDS = 3


def cast_rays_padded(
    origins: F64,
    base_angles: F64,
    n_beams: int,
    angle_increment: float,
    segments: F64,
    circles: F64,
) -> npt.NDArray[np.float32]:
    """Distances from each world's sensor to the first surface along every beam.

    Args:
        origins: (N, 2) sensor positions in the world frame.
        base_angles: (N,) world angle of beam 0 (robot yaw + mount yaw + angle_min).
        n_beams: beams per scan; beam k points at base_angle + k·angle_increment.
        angle_increment: > 0, radians.
        segments: (N, S, 4) per world: ax, ay, bx, by, free side on the right of a→b;
            unused slots are degenerate (a == b), never hit.
        circles: (N, C, 3) per world: cx, cy, radius; unused slots have radius 0.

    Returns:
        (N, n_beams) float32 distances, +inf where nothing is hit. Interval bookkeeping is
        float64; the per-(beam, surface) arithmetic is float32 (≈1e-6 m at 3.5 m).

    With numba (the ``sim`` extra) this is the compiled kernel of :mod:`mapless.sim.kernels`
    for any number of worlds. Without it, :func:`cast_rays_numpy`: two numpy implementations
    with bit-identical results, one with few numpy calls for a few worlds (a single env is
    dominated by per-call overhead) and one that compacts the arrays first for many worlds.
    """
    if use_numba():
        ck, sk = _beam_cos_sin(n_beams, angle_increment)
        return cast_rays_compiled(
            origins, base_angles, n_beams, angle_increment, segments, circles, ck, sk
        )
    return cast_rays_numpy(origins, base_angles, n_beams, angle_increment, segments, circles)


def cast_rays_numpy(
    origins: F64,
    base_angles: F64,
    n_beams: int,
    angle_increment: float,
    segments: F64,
    circles: F64,
) -> npt.NDArray[np.float32]:
    """:func:`cast_rays_padded` in numpy (without numba): the same algorithm, results equal
    to the compiled kernel's up to float32 round-off."""
    if origins.shape[0] <= FEW_WORLDS:
        return _cast_rays_padded_few(
            origins, base_angles, n_beams, angle_increment, segments, circles
        )
    return _cast_rays_padded_batch(
        origins, base_angles, n_beams, angle_increment, segments, circles
    )


#: Back faces, invalid circles: an interval width that covers no beam.
_NO_BEAMS = -8.0


def _cast_rays_padded_few(
    origins: F64,
    base_angles: F64,
    n_beams: int,
    angle_increment: float,
    segments: F64,
    circles: F64,
) -> npt.NDArray[np.float32]:
    """:func:`cast_rays_padded` for a few worlds, written for few numpy calls: segments and
    circles are rotated together, back faces and invalid circles get an empty beam interval
    instead of being compacted out, and one interval expansion serves both kinds of surface.
    """
    n = origins.shape[0]
    n_seg = segments.shape[1]
    n_circ = circles.shape[1]
    ns = n * n_seg
    out = np.empty(n * n_beams, dtype=np.float32)
    out.fill(np.inf)
    if ns + n * n_circ == 0:
        return out.reshape(n, n_beams)
    dirs = _beam_dirs(n_beams, angle_increment)
    cb = np.cos(base_angles)[:, None]
    sb = np.sin(base_angles)[:, None]
    o = origins[:, None, :]
    # columns: [a − o (S), b − a (S), centre − o (C)], rotated into the frame of beam 0
    rel = np.empty((n, 2 * n_seg + n_circ, 2))
    np.subtract(segments[..., 0:2], o, out=rel[:, :n_seg])
    np.subtract(segments[..., 2:4], segments[..., 0:2], out=rel[:, n_seg : 2 * n_seg])
    np.subtract(circles[..., 0:2], o, out=rel[:, 2 * n_seg :])
    x0 = rel[..., 0]
    y0 = rel[..., 1]
    rx = cb * x0 + sb * y0
    ry = cb * y0 - sb * x0
    per_env = n_seg + n_circ
    r_lo = np.empty((n, per_env))
    width = np.empty((n, per_env))
    if n_seg:
        ax0, ay0 = x0[:, :n_seg], y0[:, :n_seg]
        ex0, ey0 = x0[:, n_seg : 2 * n_seg], y0[:, n_seg : 2 * n_seg]
        # cross(A, e) < 0 when the sensor is on the free side (rotation invariant)
        num = ax0 * ey0 - ay0 * ex0
        ax, ay = rx[:, :n_seg], ry[:, :n_seg]
        ex, ey = rx[:, n_seg : 2 * n_seg], ry[:, n_seg : 2 * n_seg]
        th_a = np.arctan2(ay, ax)
        th_b = np.arctan2(ay + ey, ax + ex)
        np.mod(th_b, TWO_PI, out=r_lo[:, :n_seg])
        w_seg = np.mod(th_a - th_b, TWO_PI, out=width[:, :n_seg])
        np.copyto(w_seg, _NO_BEAMS, where=num >= 0.0)  # back faces (geometry is finite)
    if n_circ:
        cx, cy = rx[:, 2 * n_seg :], ry[:, 2 * n_seg :]
        rad = circles[..., 2]
        dist = np.hypot(x0[:, 2 * n_seg :], y0[:, 2 * n_seg :])
        valid = (dist > rad) & (rad > 0.0)
        # invalid circles (sensor inside, padding) get a harmless 0 instead of NaN
        half = np.arcsin(np.divide(rad, dist, out=np.zeros(dist.shape), where=valid))
        np.subtract(np.arctan2(cy, cx), half, out=r_lo[:, n_seg:])
        np.mod(r_lo[:, n_seg:], TWO_PI, out=r_lo[:, n_seg:])
        w_circ = np.multiply(half, 2.0, out=width[:, n_seg:])
        np.copyto(w_circ, _NO_BEAMS, where=~valid)
    r_lo = r_lo.ravel()
    width = width.ravel()
    lo, hi, wrap = _intervals(r_lo, width, angle_increment)
    prim, beam = _pairs(lo, hi, n_beams)
    if wrap.size:
        prim = np.concatenate((np.arange(r_lo.size), wrap)).take(prim)
    # primitive p: env p // (S + C), slot p % (S + C): a segment below S, else a circle.
    # Gathers use take (much cheaper than fancy indexing on small arrays).
    prim32 = np.empty((n, per_env, 3), dtype=np.float32)
    if n_seg:
        prim32[:, :n_seg, 0] = num
        prim32[:, :n_seg, 1] = ex
        prim32[:, :n_seg, 2] = ey
    if n_circ:
        prim32[:, n_seg:, 0] = cx
        prim32[:, n_seg:, 1] = cy
        prim32[:, n_seg:, 2] = rad
    g = prim32.reshape(-1, 3).take(prim, axis=0)
    d = dirs.take(beam, axis=0)
    flat = beam if n == 1 else (prim // per_env) * n_beams + beam
    if n_seg and n_circ:
        is_seg = (prim if n == 1 else prim % per_env) < n_seg
        sel = is_seg.nonzero()[0]
        selc = (~is_seg).nonzero()[0]
        gs, ds, fs = g.take(sel, axis=0), d.take(sel, axis=0), flat.take(sel)
        gc, dc, fc = g.take(selc, axis=0), d.take(selc, axis=0), flat.take(selc)
    elif n_seg:
        gs, ds, fs = g, d, flat
    else:
        gc, dc, fc = g, d, flat
    t_parts = []
    if n_seg:
        with np.errstate(divide="ignore", invalid="ignore"):
            t = gs[:, 0] / (ds[:, 0] * gs[:, 2] - ds[:, 1] * gs[:, 1])
        # num < 0 and, for beams inside the segment's angular span, the denominator < 0:
        # |t| only differs from t at grazing round-off, where it is huge (harmless)
        t_parts.append(np.abs(t))
    if n_circ:
        cbm = dc[:, 0]
        sbm = dc[:, 1]
        pcx = gc[:, 0]
        pcy = gc[:, 1]
        r = gc[:, 2]
        proj = cbm * pcx + sbm * pcy
        perp = cbm * pcy - sbm * pcx
        tc = proj - np.sqrt(np.maximum(r * r - perp * perp, np.float32(0.0)))
        # t >= 0 for a sensor outside the circle; round-off can make it -0.000001
        t_parts.append(np.maximum(tc, np.float32(0.0)))
    if n_seg and n_circ:
        np.minimum.at(out, np.concatenate((fs, fc)), np.concatenate(t_parts))
    else:
        np.minimum.at(out, flat, t_parts[0])
    return out.reshape(n, n_beams)


def _cast_rays_padded_batch(
    origins: F64,
    base_angles: F64,
    n_beams: int,
    angle_increment: float,
    segments: F64,
    circles: F64,
) -> npt.NDArray[np.float32]:
    """:func:`cast_rays_padded` for many worlds: back faces and invalid circles are compacted
    out before the trigonometry, which pays when the arrays are large."""
    n = origins.shape[0]
    out = np.full(n * n_beams, np.inf, dtype=np.float32)
    ck, sk = _beam_cos_sin(n_beams, angle_increment)
    cb = np.cos(base_angles)[:, None]
    sb = np.sin(base_angles)[:, None]
    ox = origins[:, 0:1]
    oy = origins[:, 1:2]
    env_base = np.arange(n, dtype=np.int64) * n_beams
    if segments.shape[1]:
        ax0 = segments[..., 0] - ox
        ay0 = segments[..., 1] - oy
        ex0 = segments[..., 2] - segments[..., 0]
        ey0 = segments[..., 3] - segments[..., 1]
        # cross(A, e) is rotation invariant: the front test needs no rotation
        num = ax0 * ey0 - ay0 * ex0
        front = np.flatnonzero(num < 0.0)
        if front.size:
            ax0, ay0, ex0, ey0 = (v.ravel()[front] for v in (ax0, ay0, ex0, ey0))
            envs = front // segments.shape[1]
            c = cb[envs, 0]
            sn = sb[envs, 0]
            ax = c * ax0 + sn * ay0  # into the frame of beam 0
            ay = c * ay0 - sn * ax0
            ex = c * ex0 + sn * ey0
            ey = c * ey0 - sn * ex0
            th_a = np.arctan2(ay, ax)
            th_b = np.arctan2(ay + ey, ax + ex)
            r_lo = np.mod(th_b, TWO_PI)
            width = np.mod(th_a - th_b, TWO_PI)
            lo, hi, wrap = _intervals(r_lo, width, angle_increment)
            prim, beam = _pairs(lo, hi, n_beams)
            if wrap.size:
                prim = np.concatenate((np.arange(front.size), wrap))[prim]
            ex32 = ex.astype(np.float32)
            ey32 = ey.astype(np.float32)
            num32 = num.ravel()[front].astype(np.float32)
            base = env_base[envs]
            with np.errstate(divide="ignore", invalid="ignore"):
                t = num32[prim] / (ck[beam] * ey32[prim] - sk[beam] * ex32[prim])
            # num < 0 and, for beams inside the segment's angular span, the denominator < 0:
            # |t| only differs from t at grazing round-off, where it is huge (harmless)
            np.minimum.at(out, base[prim] + beam, np.abs(t))
    if circles.shape[1]:
        x0 = circles[..., 0] - ox
        y0 = circles[..., 1] - oy
        rad = circles[..., 2]
        dist = np.hypot(x0, y0)
        valid = np.flatnonzero((dist > rad) & (rad > 0.0))
        if valid.size:
            x0, y0, rad, dist = (
                x0.ravel()[valid],
                y0.ravel()[valid],
                rad.ravel()[valid],
                dist.ravel()[valid],
            )
            envs = valid // circles.shape[1]
            c = cb[envs, 0]
            s = sb[envs, 0]
            cx = c * x0 + s * y0
            cy = c * y0 - s * x0
            half = np.arcsin(rad / dist)
            r_lo = np.mod(np.arctan2(cy, cx) - half, TWO_PI)
            lo, hi, wrap = _intervals(r_lo, 2.0 * half, angle_increment)
            prim, beam = _pairs(lo, hi, n_beams)
            if wrap.size:
                prim = np.concatenate((np.arange(valid.size), wrap))[prim]
            pcx = cx.astype(np.float32)[prim]
            pcy = cy.astype(np.float32)[prim]
            r = rad.astype(np.float32)[prim]
            cbm = ck[beam]
            sbm = sk[beam]
            proj = cbm * pcx + sbm * pcy
            perp = cbm * pcy - sbm * pcx
            t = proj - np.sqrt(np.maximum(r * r - perp * perp, np.float32(0.0)))
            # t >= 0 for a sensor outside the circle; round-off can make it -0.000001
            np.minimum.at(out, env_base[envs][prim] + beam, np.maximum(t, np.float32(0.0)))
    return out.reshape(n, n_beams)
