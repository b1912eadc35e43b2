"""Compiled kernels (numba) for the simulator's per-step hot spots: the LiDAR scan (sensor
pose, raycast, range limit) and the motion model (motor model and substep arcs).

The kernel runs the same interval algorithm as the numpy caster in
:mod:`mapless.sim.raycast` (each front-facing segment and each circle is projected to the
beam interval it covers; only those (beam, surface) pairs are intersected, float32 per pair),
as plain loops: no temporaries, no per-call overhead, the same code for one world and for
thousands. Single and batched envs therefore run the same kernel and stay bit-identical.

Compilation happens on first use and is cached on disk (``cache=True``): numba writes the
cache next to this file, or, where the package directory is read-only (an installed wheel),
in ``NUMBA_CACHE_DIR`` if set, else in the user's cache directory (numba's own fallback
order). A second process loads the compiled code instead of compiling it
(tests/test_sim_kernels.py checks the dispatcher's cache statistics).

numba ships with the ``sim`` extra. Without it (or with ``MAPLESS_SIM_KERNEL=numpy``) the
simulator uses the numpy caster, with a warning: same algorithm, results equal to float32
round-off (≈ 1e-6 m), but not bit-identical to the kernel's.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

log = logging.getLogger(__name__)

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

TWO_PI = 2.0 * math.pi

#: Environment variable that selects the raycaster: ``numba`` (default) or ``numpy``.
KERNEL_ENV = "MAPLESS_SIM_KERNEL"


def _scan_padded(
    pose: F64,
    mount_x: float,
    mount_y: float,
    yaw_offset: float,
    mount_error: F64,
    angle_increment: float,
    segments: F64,
    circles: F64,
    ck: F32,
    sk: F32,
    range_max: float,
    out: F32,
) -> None:
    """Fill ``out`` (N, B), preset to +inf, with the first hit along every beam.

    The sensor of world i sits at (mount_x, mount_y) in the frame of ``pose[i]`` (x, y, yaw);
    beam 0 points at yaw + yaw_offset + mount_error[i] (+ k · angle_increment for beam k).
    Ranges above ``range_max`` read +inf (pass +inf to keep them).
    """
    n = pose.shape[0]
    n_beams = out.shape[1]
    n_seg = segments.shape[1]
    n_circ = circles.shape[1]
    inc = angle_increment
    zero32 = np.float32(0.0)
    limit32 = np.float32(range_max)
    for i in range(n):
        yaw = pose[i, 2]
        c = math.cos(yaw)
        sn = math.sin(yaw)
        # as the numpy sensor code: x + c·mx − sn·my, y + sn·mx + c·my, in this order
        ox = (pose[i, 0] + c * mount_x) - sn * mount_y
        oy = (pose[i, 1] + sn * mount_x) + c * mount_y
        base = (yaw + yaw_offset) + mount_error[i]
        cb = math.cos(base)
        sb = math.sin(base)
        row = out[i]
        for j in range(n_seg):
            ax0 = segments[i, j, 0] - ox
            ay0 = segments[i, j, 1] - oy
            ex0 = segments[i, j, 2] - segments[i, j, 0]
            ey0 = segments[i, j, 3] - segments[i, j, 1]
            num = ax0 * ey0 - ay0 * ex0  # < 0: the sensor is on the free side (front face)
            if not num < 0.0:
                continue
            ax = cb * ax0 + sb * ay0  # into the frame of beam 0
            ay = cb * ay0 - sb * ax0
            ex = cb * ex0 + sb * ey0
            ey = cb * ey0 - sb * ex0
            th_a = math.atan2(ay, ax)
            th_b = math.atan2(ay + ey, ax + ex)
            r_lo = th_b % TWO_PI
            end = r_lo + (th_a - th_b) % TWO_PI
            num32 = np.float32(num)
            ex32 = np.float32(ex)
            ey32 = np.float32(ey)
            for piece in range(2):
                shift = 0.0 if piece == 0 else TWO_PI
                if piece == 1 and not end > TWO_PI - 1e-12:
                    break
                lo = max(int(math.ceil((r_lo - shift) / inc - 1e-9)), 0)  # noqa: RUF046
                hi = min(int(math.floor((end - shift) / inc + 1e-9)), n_beams - 1)  # noqa: RUF046
                for k in range(lo, hi + 1):
                    t = abs(num32 / (ck[k] * ey32 - sk[k] * ex32))
                    if t < row[k]:
                        row[k] = t
        for j in range(n_circ):
            rad = circles[i, j, 2]
            x0 = circles[i, j, 0] - ox
            y0 = circles[i, j, 1] - oy
            dist = math.hypot(x0, y0)
            if not (dist > rad and rad > 0.0):
                continue
            cx = cb * x0 + sb * y0
            cy = cb * y0 - sb * x0
            half = math.asin(rad / dist)
            r_lo = (math.atan2(cy, cx) - half) % TWO_PI
            end = r_lo + 2.0 * half
            pcx = np.float32(cx)
            pcy = np.float32(cy)
            r32 = np.float32(rad)
            rr = r32 * r32
            for piece in range(2):
                shift = 0.0 if piece == 0 else TWO_PI
                if piece == 1 and not end > TWO_PI - 1e-12:
                    break
                lo = max(int(math.ceil((r_lo - shift) / inc - 1e-9)), 0)  # noqa: RUF046
                hi = min(int(math.floor((end - shift) / inc + 1e-9)), n_beams - 1)  # noqa: RUF046
                for k in range(lo, hi + 1):
                    proj = ck[k] * pcx + sk[k] * pcy
                    perp = ck[k] * pcy - sk[k] * pcx
                    t = proj - np.float32(math.sqrt(max(rr - perp * perp, zero32)))
                    t = max(t, zero32)  # >= 0 outside the circle; round-off gives -1e-6
                    if t < row[k]:
                        row[k] = t
        for k in range(n_beams):
            if row[k] > limit32:
                row[k] = np.inf


def _motion_arcs(
    wheels: F64,
    pose: F64,
    radps: F64,
    radius: F64,
    max_wheel: F64,
    accel: F64,
    sep: F64,
    dt: F64,
    dts: F64,
    wheel_end: F64,
    v: F64,
    w: F64,
    poses: F64,
) -> None:
    """The motor model and the substep arcs of :class:`~mapless.sim.motion.Motion` for N envs
    whose odometry is the true motion (no wheel noise, slip or scaling).

    Each wheel approaches its target rim speed at the acceleration limit, then holds it; its
    exact mean over each substep drives that substep's arc. Fills ``wheel_end`` (N, 2),
    ``v``, ``w`` (K, N) and ``poses`` (K + 1, N, 3).
    """
    n = pose.shape[0]
    k = v.shape[0]
    rims = np.empty((k, 2))
    for i in range(n):
        h = dts[i]
        a = accel[i]
        limit = max_wheel[i]
        budget = a * dt[i]
        for j in range(2):
            w0 = wheels[i, j]
            target = min(max(radps[i, j] * radius[i], -limit), limit)
            delta = target - w0
            t_sat = abs(delta) / a
            sign = 1.0 if delta > 0.0 else -1.0 if delta < 0.0 else 0.0
            before = 0.0
            for s in range(k + 1):
                ti = float(s) * h
                if ti < t_sat:
                    area = w0 * ti + sign * a * ti * ti / 2.0
                else:
                    area = w0 * ti + delta * (ti - t_sat / 2.0)
                if s > 0:
                    rims[s - 1, j] = (area - before) / h
                before = area
            wheel_end[i, j] = w0 + min(max(delta, -budget), budget)
        x = pose[i, 0]
        y = pose[i, 1]
        yaw = pose[i, 2]
        poses[0, i, 0] = x
        poses[0, i, 1] = y
        poses[0, i, 2] = yaw
        turned = 0.0
        sx = 0.0
        sy = 0.0
        for s in range(k):
            vs = 0.5 * (rims[s, 0] + rims[s, 1])
            ws = (rims[s, 1] - rims[s, 0]) / sep[i]
            v[s, i] = vs
            w[s, i] = ws
            d = ws * h
            half = 0.5 * d
            mid = (yaw + turned) + half
            chord = vs * h * (math.sin(half) / half if half != 0.0 else 1.0)
            sx += math.cos(mid) * chord
            sy += math.sin(mid) * chord
            turned += d
            poses[s + 1, i, 0] = x + sx
            poses[s + 1, i, 1] = y + sy
            poses[s + 1, i, 2] = ((yaw + turned) + math.pi) % (2 * math.pi) - math.pi


def _wavefront_sweeps(
    dist: F64, ok: npt.NDArray[np.bool_], max_cost: float, sweeps: int, tr: int, tc: int
) -> None:
    """The Jacobi relaxation of :func:`~mapless.sim.sampling.wavefront` in place on the
    padded (H + 2, W + 2) ``dist`` (start cell 0, else +inf): every sweep takes each clear
    cell's minimum over itself and its 8 neighbours' previous lengths plus 1 or √2, exactly
    as the numpy version does (same candidates, same additions, so the same lengths). Stops
    when nothing changes, or once the target (tr, tc; -1: none) has a finite length."""
    h = dist.shape[0] - 2
    w = dist.shape[1] - 2
    diag = math.sqrt(2.0)
    best = np.empty((h + 2, w + 2))
    for _ in range(sweeps):
        changed = False
        for r in range(1, h + 1):
            up = dist[r - 1]
            mid = dist[r]
            down = dist[r + 1]
            out = best[r]
            okr = ok[r]
            for c in range(1, w + 1):
                cur = mid[c]
                b = min(
                    cur,
                    up[c - 1] + diag, up[c] + 1.0, up[c + 1] + diag,
                    mid[c - 1] + 1.0, mid[c + 1] + 1.0,
                    down[c - 1] + diag, down[c] + 1.0, down[c + 1] + diag,
                )  # fmt: skip
                if not okr[c] or b > max_cost:
                    b = np.inf
                out[c] = b
                if b != cur:
                    changed = True
        if not changed:
            return
        for r in range(1, h + 1):
            for c in range(1, w + 1):
                dist[r, c] = best[r, c]
        if tr >= 0 and dist[tr + 1, tc + 1] < np.inf:
            return


def _clearance(px: float, py: float, segs: F64, circs: F64, i: int) -> float:
    """Distance from (px, py) to world i's nearest segment or circle (as ``clearance_many``)."""
    d = np.inf
    for j in range(segs.shape[1]):
        ax = segs[i, j, 0]
        ay = segs[i, j, 1]
        ex = segs[i, j, 2] - ax
        ey = segs[i, j, 3] - ay
        ll = max(ex * ex + ey * ey, 1e-18)
        u = min(max(((px - ax) * ex + (py - ay) * ey) / ll, 0.0), 1.0)
        dj = math.hypot(px - ax - u * ex, py - ay - u * ey)
        if dj < d:
            d = dj
    for j in range(circs.shape[1]):
        r = circs[i, j, 2]
        if r > 0:
            dj = math.hypot(px - circs[i, j, 0], py - circs[i, j, 1]) - r
            if dj < d:
                d = dj
    return d


def _broad_phase(
    pose: F64,
    poses: F64,
    v: F64,
    w: F64,
    dts: F64,
    body_radius: F64,
    extra: F64,
    segs: F64,
    circs_start: F64,
    circs_end: F64,
    use_anchor: bool,
    anchor_xy: F64,
    anchor_clear: F64,
    margin: F64,
    near: npt.NDArray[np.bool_],
    may_touch: npt.NDArray[np.bool_],
) -> None:
    """The broad phase of :class:`~mapless.sim.collisions.Collisions` for N envs.

    Reach of env i: its footprint's circumscribed radius plus what it can sweep this step
    (Σ_k (|v_k| + |w_k|·r)·dt_k, plus ``extra[i]`` for moving obstacles). With ``use_anchor``
    (static worlds) the clearance at the anchor minus the distance moved bounds the
    clearance from below; only where that bound is not above the reach is the clearance
    computed (and the anchor moved). Sets ``near[i]`` where clearance <= reach and, for
    those, ``may_touch[k, i]`` where the clearance at substep k is <= r + margin[i] + 1e-6.
    """
    n = pose.shape[0]
    k_sub = v.shape[0]
    for i in range(n):
        r = body_radius[i]
        sweep = 0.0
        for k in range(k_sub):
            term = (abs(v[k, i]) + abs(w[k, i]) * r) * dts[i]
            sweep = term if k == 0 else sweep + term
        sweep += extra[i]
        reach = r + sweep + 1e-6
        px = pose[i, 0]
        py = pose[i, 1]
        near[i] = False
        if use_anchor:
            moved = math.hypot(px - anchor_xy[i, 0], py - anchor_xy[i, 1])
            if not anchor_clear[i] - moved - 1e-9 <= reach:
                continue
            clear = _clearance(px, py, segs, circs_start, i)
            anchor_xy[i, 0] = px
            anchor_xy[i, 1] = py
            anchor_clear[i] = clear
        else:
            clear = _clearance(px, py, segs, circs_start, i)
        if not clear <= reach:
            continue
        near[i] = True
        limit = r + margin[i] + 1e-6
        for k in range(k_sub + 1):
            c = _clearance(poses[k, i, 0], poses[k, i, 1], segs, circs_end, i)
            may_touch[k, i] = c <= limit


def _point_segment(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    """Distance from a point to a segment."""
    ex = bx - ax
    ey = by - ay
    ll = max(ex * ex + ey * ey, 1e-18)
    u = min(max(((px - ax) * ex + (py - ay) * ey) / ll, 0.0), 1.0)
    return math.hypot(px - ax - u * ex, py - ay - u * ey)


def _inside_convex(px: float, py: float, vx: F64, vy: F64) -> bool:
    """Whether a point is inside (or on) a convex polygon of either orientation."""
    m = vx.shape[0]
    pos = False
    neg = False
    for j in range(m):
        k = (j + 1) % m
        cross = (vx[k] - vx[j]) * (py - vy[j]) - (vy[k] - vy[j]) * (px - vx[j])
        if cross > 0.0:
            pos = True
        elif cross < 0.0:
            neg = True
    return not (pos and neg)


def _footprint_clearance(
    x: float,
    y: float,
    yaw: float,
    footprint: F64,
    radius: float,
    reach: float,
    edges: F64,
    circs: F64,
    i: int,
) -> float:
    """A lower bound of the gap between the robot's footprint at (x, y, yaw) and world i's
    collision geometry (edges (N, S, 4), circles (N, C, 3)): exact where the footprint is
    clear, 0 where anything crosses or nearly touches it. ``footprint`` (P, 2) is a convex
    polygon in the robot frame; without one (P = 0) it is a disc of ``radius``. ``reach``
    is the footprint's circumscribed radius: surfaces farther than reach + 1 cm from (x, y)
    only bound the gap (distance − reach) without the polygon test."""
    if footprint.shape[0] == 0:
        return _clearance(x, y, edges, circs, i) - radius
    m = footprint.shape[0]
    c = math.cos(yaw)
    sn = math.sin(yaw)
    vx = np.empty(m)
    vy = np.empty(m)
    for j in range(m):
        vx[j] = x + c * footprint[j, 0] - sn * footprint[j, 1]
        vy[j] = y + sn * footprint[j, 0] + c * footprint[j, 1]
    d = np.inf
    for s in range(edges.shape[1]):
        ax = edges[i, s, 0]
        ay = edges[i, s, 1]
        bx = edges[i, s, 2]
        by = edges[i, s, 3]
        far = _point_segment(x, y, ax, ay, bx, by) - reach
        if far > 0.01:
            d = min(d, far)
            continue
        if _inside_convex(ax, ay, vx, vy):
            return 0.0
        for j in range(m):
            k = (j + 1) % m
            cx = vx[j]
            cy = vy[j]
            dx = vx[k]
            dy = vy[k]
            o1 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
            o2 = (bx - ax) * (dy - ay) - (by - ay) * (dx - ax)
            o3 = (dx - cx) * (ay - cy) - (dy - cy) * (ax - cx)
            o4 = (dx - cx) * (by - cy) - (dy - cy) * (bx - cx)
            if o1 * o2 <= 0.0 and o3 * o4 <= 0.0:
                return 0.0  # crossing (or collinear: let pymunk decide)
            d = min(
                d,
                _point_segment(cx, cy, ax, ay, bx, by),
                _point_segment(ax, ay, cx, cy, dx, dy),
                _point_segment(bx, by, cx, cy, dx, dy),
            )
    for s in range(circs.shape[1]):
        r = circs[i, s, 2]
        if not r > 0.0:
            continue
        px = circs[i, s, 0]
        py = circs[i, s, 1]
        far = math.hypot(px - x, py - y) - r - reach
        if far > 0.01:
            d = min(d, far)
            continue
        if _inside_convex(px, py, vx, vy):
            return 0.0
        for j in range(m):
            k = (j + 1) % m
            d = min(d, _point_segment(px, py, vx[j], vy[j], vx[k], vy[k]) - r)
    return max(d, 0.0)


def _precheck_substeps(
    poses: F64,
    near: npt.NDArray[np.int64],
    footprints: F64,
    radius: F64,
    reach: F64,
    edges: F64,
    circs: F64,
    gap: float,
    may_touch: npt.NDArray[np.bool_],
) -> None:
    """Clear ``may_touch[k, i]`` (for the listed envs) where the footprint at substep pose
    ``poses[k, i]`` is more than ``gap`` from world i's edges and circles (pymunk would find
    no contact there)."""
    for i in near:
        for k in range(poses.shape[0]):
            if may_touch[k, i]:
                clear = _footprint_clearance(
                    poses[k, i, 0], poses[k, i, 1], poses[k, i, 2], footprints[i],
                    radius[i], reach[i], edges, circs, i,
                )  # fmt: skip
                if clear > gap:
                    may_touch[k, i] = False


def _episode_flags(
    goal: F64,
    odom: F64,
    steps: npt.NDArray[np.int64],
    max_steps: int,
    tolerance: float,
    collided: npt.NDArray[np.bool_],
    distance: F64,
    reached: npt.NDArray[np.bool_],
    timed_out: npt.NDArray[np.bool_],
    done: npt.NDArray[np.bool_],
    outcome: npt.NDArray[np.int64],
) -> None:
    """After a step: goal distance (by odometry), reached, collided (not when reached),
    timed out (neither), done and the outcome code (0 running, 1 goal, 2 collision,
    3 timeout; :class:`~mapless.sim.outcomes.Outcome`). ``collided`` is updated in place."""
    for i in range(goal.shape[0]):
        d = math.hypot(goal[i, 0] - odom[i, 0], goal[i, 1] - odom[i, 1])
        distance[i] = d
        r = d <= tolerance
        c = collided[i] and not r
        t = steps[i] >= max_steps and not r and not c
        reached[i] = r
        collided[i] = c
        timed_out[i] = t
        done[i] = r or c
        outcome[i] = 1 if r else 2 if c else 3 if t else 0


#: Plain functions that kernels call (compiled before the first kernel).
_HELPERS = ("_clearance", "_point_segment", "_inside_convex", "_footprint_clearance")
_compiled: dict[str, Callable[..., Any]] = {}
_missing_reported = False


def numba_available() -> bool:
    """Whether numba can be imported (the ``sim`` extra installs it)."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def use_numba() -> bool:
    """Whether the simulator runs the compiled kernel (numba present, not switched off)."""
    global _missing_reported
    choice = os.environ.get(KERNEL_ENV, "numba").strip().lower()
    if choice == "numpy":
        return False
    if numba_available():
        return True
    if not _missing_reported:
        log.warning(
            "numba is not installed: the simulator uses its numpy raycaster (slower); "
            "pip install 'mapless[sim]' installs numba"
        )
        _missing_reported = True
    return False


def _dispatcher(func: Callable[..., Any]) -> Any:
    """The numba dispatcher of a kernel (compiled, or loaded from the cache, on its first
    call)."""
    name = func.__name__
    if name not in _compiled:
        import numba

        jit = numba.njit(cache=True, nogil=True, error_model="numpy")
        for helper in _HELPERS:  # functions the kernels call: compiled in their place
            if not hasattr(globals()[helper], "py_func"):
                globals()[helper] = jit(globals()[helper])
        # a helper is also a kernel of its own: use its compiled version
        _compiled[name] = globals()[name] if name in _HELPERS else jit(func)
    return _compiled[name]


def cast_kernel() -> Any:
    """The numba dispatcher of the raycast kernel."""
    return _dispatcher(_scan_padded)


def motion_kernel() -> Any:
    """The numba dispatcher of the motion kernel."""
    return _dispatcher(_motion_arcs)


def footprint_kernel() -> Any:
    """The numba dispatcher of the footprint clearance (the narrow phase's pre-check)."""
    return _dispatcher(_footprint_clearance)


def precheck_kernel() -> Any:
    """The numba dispatcher of the substep footprint pre-check."""
    return _dispatcher(_precheck_substeps)


def flags_kernel() -> Any:
    """The numba dispatcher of the episode-flags kernel."""
    return _dispatcher(_episode_flags)


def broad_phase_kernel() -> Any:
    """The numba dispatcher of the broad-phase kernel."""
    return _dispatcher(_broad_phase)


def wavefront_kernel() -> Any:
    """The numba dispatcher of the wavefront kernel."""
    return _dispatcher(_wavefront_sweeps)


def scan_compiled(
    pose: F64,
    mount_x: float,
    mount_y: float,
    yaw_offset: float,
    mount_error: F64,
    n_beams: int,
    angle_increment: float,
    segments: F64,
    circles: F64,
    ck: F32,
    sk: F32,
    range_max: float,
) -> F32:
    """LiDAR ranges (N, n_beams) float32 from robot poses (N, 3) through the compiled kernel
    (sensor pose from the mount, ranges above ``range_max`` +inf)."""
    out = np.full((pose.shape[0], n_beams), np.inf, dtype=np.float32)
    cast_kernel()(
        pose, mount_x, mount_y, yaw_offset, mount_error, angle_increment,
        segments, circles, ck, sk, range_max, out,
    )  # fmt: skip
    return out


def motion_compiled(
    wheels: F64,
    pose: F64,
    radps: F64,
    radius: F64,
    max_wheel: F64,
    accel: F64,
    sep: F64,
    dt: F64,
    dts: F64,
    k: int,
) -> tuple[F64, F64, F64, F64]:
    """:func:`_motion_arcs` through the compiled kernel: (wheels at the end (N, 2), v (K, N),
    w (K, N), poses (K + 1, N, 3))."""
    n = pose.shape[0]
    wheel_end = np.empty((n, 2))
    v = np.empty((k, n))
    w = np.empty((k, n))
    poses = np.empty((k + 1, n, 3))
    motion_kernel()(
        wheels, pose, radps, radius, max_wheel, accel, sep, dt, dts, wheel_end, v, w, poses
    )
    return wheel_end, v, w, poses


def cast_rays_compiled(
    origins: F64,
    base_angles: F64,
    n_beams: int,
    angle_increment: float,
    segments: F64,
    circles: F64,
    ck: F32,
    sk: F32,
) -> F32:
    """:func:`~mapless.sim.raycast.cast_rays_padded` through the compiled kernel: sensors at
    ``origins`` (no mount offset), beam 0 at ``base_angles``, no range limit."""
    n = origins.shape[0]
    pose = np.empty((n, 3))
    pose[:, :2] = origins
    pose[:, 2] = base_angles
    return scan_compiled(
        pose, 0.0, 0.0, 0.0, np.zeros(n), n_beams, angle_increment,
        np.ascontiguousarray(segments, dtype=np.float64),
        np.ascontiguousarray(circles, dtype=np.float64),
        ck, sk, math.inf,
    )  # fmt: skip
