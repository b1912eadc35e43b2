"""Collisions: a numpy broad phase, pymunk contact detection and bisection of the contact time.

The broad phase selects the envs whose clearance (distance from the robot's centre to the
nearest surface) is within the distance the footprint can sweep this step; for those, the
clearance at every substep pose says which substeps may touch, and pymunk
(``Space.shape_query`` of the footprint polygon) checks those. The first touching substep is
bisected (:data:`BISECTION_ITERATIONS` halvings of the arc) and the robot stops at the last
contact-free pose.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
import pymunk

from mapless.sim.kernels import (
    broad_phase_kernel,
    footprint_kernel,
    precheck_kernel,
    use_numba,
)
from mapless.sim.motion import arc
from mapless.sim.world import World

try:  # pymunk's cffi binding of Chipmunk (see shape_overlaps)
    from pymunk._chipmunk import ffi as _cp_ffi
    from pymunk._chipmunk import lib as _CP_LIB

    _CP_NULL = _cp_ffi.NULL
except ImportError:  # pragma: no cover - another pymunk layout: the public query
    _CP_LIB = _CP_NULL = None

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
Bool = npt.NDArray[np.bool_]

BISECTION_ITERATIONS = 9
#: The compiled pre-check leaves to pymunk every pose whose footprint is within this gap (m)
#: of the geometry: far beyond round-off, so it never hides a contact pymunk would report.
#: It tests the footprint against edges and circles, which is exact while the robot's centre
#: is outside every obstacle: the simulator keeps it so (robots start clear and stop at the
#: first contact pymunk reports). tests/test_sim_kernels.py checks it against pymunk.
PRECHECK_GAP_M = 1e-3


def shape_overlaps(space: pymunk.Space, shape: pymunk.Shape) -> bool:
    """``bool(space.shape_query(shape))``: whether ``shape`` overlaps any shape of ``space``.

    Asks Chipmunk's ``cpSpaceShapeQuery`` directly, without a callback: it returns whether
    any pair had contacts (no sensors here) without building pymunk's per-contact Python
    objects (8x faster per query). tests/test_sim_kernels.py compares it with
    ``shape_query``."""
    if _CP_LIB is None:
        return bool(space.shape_query(shape))
    return bool(_CP_LIB.cpSpaceShapeQuery(space._space, shape._shape, _CP_NULL, _CP_NULL))


def _precheck(world: World, edges: F64, circs: F64, i: int) -> Callable[[F64], bool]:
    """``clear_of(pose)`` for env i: the footprint is more than PRECHECK_GAP_M from
    everything (compiled polygon-vs-edges/circles distance)."""
    kernel = footprint_kernel()
    footprint = world.footprint
    radius = float(world.robot.footprint_radius_m)
    reach = float(world.radius)

    def clear_of(pose: F64) -> bool:
        x, y, yaw = pose.tolist()
        gap = kernel(x, y, yaw, footprint, radius, reach, edges, circs, i)
        return bool(gap > PRECHECK_GAP_M)

    return clear_of


def clearance_many(points: F64, segs: F64, circs: F64) -> F64:
    """(K, m) distances from points (K, m, 2) to env j's segments (m, S, 4) and circles."""
    px = points[..., 0:1]
    py = points[..., 1:2]
    ax, ay = segs[None, :, :, 0], segs[None, :, :, 1]
    ex, ey = segs[None, :, :, 2] - ax, segs[None, :, :, 3] - ay
    ll = np.maximum(ex * ex + ey * ey, 1e-18)
    u = np.minimum(np.maximum(((px - ax) * ex + (py - ay) * ey) / ll, 0.0), 1.0)
    d = np.hypot(px - ax - u * ex, py - ay - u * ey).min(axis=2, initial=np.inf)
    if circs.shape[1]:
        dc = np.hypot(px - circs[None, :, :, 0], py - circs[None, :, :, 1]) - circs[None, :, :, 2]
        dc = np.where(circs[None, :, :, 2] > 0, dc, np.inf)
        d = np.minimum(d, dc.min(axis=2))
    return np.asarray(d, dtype=np.float64)


class Collisions:
    """Broad and narrow phase for N envs, with the broad phase's clearance bounds.

    Args:
        n_envs: N.
        moving: the worlds have moving obstacles (no cached clearance bounds then).
    """

    def __init__(self, n_envs: int, moving: bool) -> None:
        self.n = n_envs
        self.moving = moving
        # clearance at the pose where it was last computed (the anchor), per env
        self.anchor_xy = np.zeros((n_envs, 2))
        self.anchor_clear = np.full(n_envs, -math.inf)
        #: numba: sweep, broad phase and per-substep clearance in one compiled kernel
        self.compiled = use_numba()
        self._no_margin = np.zeros(n_envs)

    def forget(self, i: int) -> None:
        """Env i's geometry changed: its clearance bound no longer holds."""
        self.anchor_clear[i] = -math.inf

    def broad_phase(self, pose: F64, segs: F64, circs: F64, reach: F64) -> I64:
        """Envs whose clearance (distance to the nearest surface) is <= reach.

        Without moving obstacles the geometry is fixed between resets and re-crops, so the
        clearance at the pose where it was last computed (the anchor) minus the distance
        moved since is a lower bound (triangle inequality); only envs where that bound is not
        above ``reach`` (with a 1e-9 m margin for round-off) get the exact computation, which
        decides exactly as computing it for every env would.
        """
        if self.moving:
            clear: F64 = clearance_many(pose[None, :, :2], segs, circs)[0]
            return np.flatnonzero(clear <= reach)
        xy = pose[:, :2]
        moved = xy - self.anchor_xy
        bound = self.anchor_clear - np.hypot(moved[:, 0], moved[:, 1])
        check = (bound - 1e-9 <= reach).nonzero()[0]
        if check.size == 0:
            return check
        if check.size == self.n:
            clear = clearance_many(xy[None], segs, circs)[0]
            self.anchor_xy[:] = xy
            self.anchor_clear[:] = clear
            return np.asarray((clear <= reach).nonzero()[0], dtype=np.int64)
        clear = clearance_many(xy[None, check], segs[check], circs[check])[0]
        self.anchor_xy[check] = xy[check]
        self.anchor_clear[check] = clear
        return np.asarray(check[clear <= reach[check]], dtype=np.int64)

    def resolve(
        self,
        worlds: list[World | None],
        pose: F64,
        poses: F64,
        odoms: F64,
        speeds: F64 | None,
        v: F64,
        w: F64,
        dt: F64,
        dts: F64,
        v_true: F64,
        w_true: F64,
        extra_sweep: F64 | None,
        body_radius: F64,
        margin_speed: float,
        segs: F64,
        circs: F64,
        circs_broad: F64,
        mov_before: F64 | None,
        mov_after: F64 | None,
        collision_edges: F64 | None = None,
        footprints: F64 | None = None,
        footprint_radius: F64 | None = None,
    ) -> tuple[Bool, F64, F64]:
        """Collisions of one step: (collided (N,), final pose, final odometry (N, 3)).

        ``pose`` is the pose at the start of the step, ``poses``/``odoms`` (K + 1, N, 3) the
        substep poses, ``speeds`` (K, 4, N) the true and odometry v, w per substep (built
        from ``v``, ``w`` when None), ``v_true``, ``w_true`` (K, N) the true motion; the
        footprint can sweep Σ (|v| + |w|·r)·dt plus ``extra_sweep`` (moving obstacles).
        ``circs_broad`` are the circles at the start of the step (moving obstacles),
        ``circs`` at its end; ``margin_speed`` is the moving obstacles' speed.
        ``collision_edges`` (N, S', 4) (static worlds, with the compiled kernels): where the
        footprint is more than :data:`PRECHECK_GAP_M` clear of them and of the circles,
        pymunk is not asked (it would find no contact); ``footprints`` (N, P, 2) and
        ``footprint_radius`` (N,) are the envs' footprints for that pre-check.
        """
        n = self.n
        k_sub = poses.shape[0] - 1
        may_touch = np.zeros((k_sub + 1, n), dtype=bool)
        if self.compiled:
            near_mask = np.empty(n, dtype=bool)
            broad_phase_kernel()(
                np.ascontiguousarray(pose), np.ascontiguousarray(poses),
                np.ascontiguousarray(v_true), np.ascontiguousarray(w_true),
                np.ascontiguousarray(dts), body_radius,
                self._no_margin if extra_sweep is None else np.ascontiguousarray(extra_sweep),
                segs, circs_broad, circs, not self.moving, self.anchor_xy, self.anchor_clear,
                margin_speed * dt if self.moving else self._no_margin, near_mask, may_touch,
            )  # fmt: skip
            near = near_mask.nonzero()[0]
            precheck = not self.moving and collision_edges is not None
            if precheck and near.size and footprints is not None and footprint_radius is not None:
                # substeps whose footprint is clear by more than the gap: no pymunk query
                precheck_kernel()(
                    np.ascontiguousarray(poses), near.astype(np.int64), footprints,
                    footprint_radius, body_radius, collision_edges, circs, PRECHECK_GAP_M,
                    may_touch,
                )  # fmt: skip
        else:
            sweep = ((np.abs(v_true) + np.abs(w_true) * body_radius) * dts).sum(axis=0)
            if extra_sweep is not None:
                sweep += extra_sweep
            near = self.broad_phase(pose, segs, circs_broad, body_radius + sweep + 1e-6)
            # per-substep clearance of the envs that may touch: pymunk only where needed
            if near.size:
                c_sub = clearance_many(poses[:, near, :2], segs[near], circs[near])
                margin = margin_speed * dt[near] if self.moving else 0.0
                may_touch[:, near] = c_sub <= body_radius[near] + margin + 1e-6
        collided = np.zeros(n, dtype=bool)
        final_pose = poses[-1].copy()
        final_odom = odoms[-1].copy()
        if near.size and speeds is None:
            speeds = np.stack([v, w, v, w], axis=1)
        for i in near.tolist():
            assert speeds is not None
            world = worlds[i]
            assert world is not None
            clear_of = None
            if self.compiled and not self.moving and collision_edges is not None:
                clear_of = _precheck(world, collision_edges, circs, i)
            hit = self.narrow_phase(
                world, i, poses, odoms, speeds, dts, mov_before, mov_after, may_touch[:, i],
                clear_of,
            )  # fmt: skip
            if hit is not None:
                collided[i] = True
                final_pose[i], final_odom[i] = hit
        return collided, final_pose, final_odom

    @staticmethod
    def narrow_phase(
        w: World,
        i: int,
        poses: F64,
        odoms: F64,
        speeds: F64,
        dts: F64,
        mov_before: F64 | None,
        mov_after: F64 | None,
        may_touch: Bool,
        clear_of: Callable[[F64], bool] | None = None,
    ) -> tuple[F64, F64] | None:
        """pymunk contact detection along env i's substeps: (pose, odom) at contact, or None.

        ``clear_of(pose)``, when given, says True where the footprint certainly touches
        nothing (pymunk is then not asked)."""
        k_sub = len(speeds)

        def touches(pose: F64, tau: float) -> bool:
            if clear_of is not None and clear_of(pose):
                return False
            w.body.position = (float(pose[0]), float(pose[1]))
            w.body.angle = float(pose[2])
            if w.moving_bodies and mov_before is not None and mov_after is not None:
                pos = mov_before[i] * (1 - tau) + mov_after[i] * tau
                for mb, p in zip(w.moving_bodies, pos, strict=True):
                    mb.position = (float(p[0]), float(p[1]))
            return shape_overlaps(w.space, w.shape)

        if may_touch[0] and touches(poses[0][i], 0.0):
            return poses[0][i].copy(), odoms[0][i].copy()
        for k in range(1, k_sub + 1):
            if not may_touch[k] or not touches(poses[k][i], k / k_sub):
                continue
            v, om, vo, wo = (float(x) for x in speeds[k - 1][:, i])
            lo, hi = 0.0, 1.0
            p0 = poses[k - 1][i]
            dti = float(dts[i])
            for _ in range(BISECTION_ITERATIONS):
                mid = 0.5 * (lo + hi)
                if touches(arc(p0, v, om, dti * mid), (k - 1 + mid) / k_sub):
                    hi = mid
                else:
                    lo = mid
            return arc(p0, v, om, dti * lo), arc(odoms[k - 1][i], vo, wo, dti * lo)
        return None
