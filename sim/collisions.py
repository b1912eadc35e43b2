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

import numpy as np
import numpy.typing as npt

from mapless.sim.motion import arc
from mapless.sim.world import World

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
Bool = npt.NDArray[np.bool_]

BISECTION_ITERATIONS = 9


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
            clear = clearance_many(pose[None, :, :2], segs, circs)[0]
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
            return (clear <= reach).nonzero()[0]
        clear = clearance_many(xy[None, check], segs[check], circs[check])[0]
        self.anchor_xy[check] = xy[check]
        self.anchor_clear[check] = clear
        return check[clear <= reach[check]]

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
        reach: F64,
        body_radius: F64,
        margin_speed: float,
        segs: F64,
        circs: F64,
        circs_broad: F64,
        mov_before: F64 | None,
        mov_after: F64 | None,
    ) -> tuple[Bool, F64, F64]:
        """Collisions of one step: (collided (N,), final pose, final odometry (N, 3)).

        ``pose`` is the pose at the start of the step, ``poses``/``odoms`` (K + 1, N, 3) the
        substep poses, ``speeds`` (K, 4, N) the true and odometry v, w per substep (built
        from ``v``, ``w`` when None), ``reach`` what the footprint can sweep (N,).
        ``circs_broad`` are the circles at the start of the step (moving obstacles),
        ``circs`` at its end; ``margin_speed`` is the moving obstacles' speed.
        """
        n = self.n
        k_sub = poses.shape[0] - 1
        near = self.broad_phase(pose, segs, circs_broad, reach)
        collided = np.zeros(n, dtype=bool)
        final_pose = poses[-1].copy()
        final_odom = odoms[-1].copy()
        # per-substep clearance of the envs that may touch: pymunk only where it is needed
        may_touch = np.zeros((k_sub + 1, n), dtype=bool)
        if near.size:
            c_sub = clearance_many(poses[:, near, :2], segs[near], circs[near])
            margin = margin_speed * dt[near] if self.moving else 0.0
            may_touch[:, near] = c_sub <= body_radius[near] + margin + 1e-6
        if near.size and speeds is None:
            speeds = np.stack([v, w, v, w], axis=1)
        for i in near.tolist():
            assert speeds is not None
            world = worlds[i]
            assert world is not None
            hit = self.narrow_phase(
                world, i, poses, odoms, speeds, dts, mov_before, mov_after, may_touch[:, i]
            )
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
    ) -> tuple[F64, F64] | None:
        """pymunk contact detection along env i's substeps: (pose, odom) at contact, or None."""
        k_sub = len(speeds)

        def touches(pose: F64, tau: float) -> bool:
            w.body.position = (float(pose[0]), float(pose[1]))
            w.body.angle = float(pose[2])
            if w.moving_bodies and mov_before is not None and mov_after is not None:
                pos = mov_before[i] * (1 - tau) + mov_after[i] * tau
                for mb, p in zip(w.moving_bodies, pos, strict=True):
                    mb.position = (float(p[0]), float(p[1]))
            return bool(w.space.shape_query(w.shape))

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
