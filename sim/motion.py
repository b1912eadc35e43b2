"""The motion model: wheel commands → true wheel speeds → arcs over the substeps.

Each wheel approaches its target at the acceleration limit a, then holds it:
w(t) = w0 + clip(target − w0, ±a·t). Its exact mean over every substep drives the substep's
arc (exact unicycle integration), so distances are exact for straight motion. With slip or a
scaled robot the odometry (what the encoders report with the nominal wheel radius and
separation) is integrated alongside the true motion.

:class:`Motion` holds the per-env true robot parameters. Without wheel noise, slip or
scaling, :meth:`Motion.substeps_compiled` runs the numba kernel of :mod:`mapless.sim.kernels`
for any number of envs. Otherwise (or without numba) :meth:`Motion.substeps` is the array
path for N envs and :meth:`Motion.substeps_one` the same operations in Python floats for one
env without wheel noise, slip or scaling (bit-identical, far less numpy overhead).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from mapless.runtime.profiles import RobotProfile
from mapless.sim.kernels import motion_compiled, use_numba
from mapless.sim.randkernels import motion_noisy_compiled
from mapless.sim.world import circumscribed_radius

F64 = npt.NDArray[np.float64]
AnyFloat = npt.NDArray[np.floating[Any]]


def integrate_substeps(pose: F64, v: F64, w: F64, dt: F64) -> F64:
    """Poses after each of K substeps, (K + 1, N, 3), from pose (N, 3), v, w (K, N), dt (N,).

    Same arcs as :func:`integrate`, accumulated with cumulative sums.
    """
    dth = w * dt[None]
    theta = pose[None, :, 2] + np.concatenate([np.zeros((1, pose.shape[0])), np.cumsum(dth, 0)])
    mid = theta[:-1] + 0.5 * dth
    half = 0.5 * dth
    nonzero = half != 0.0
    safe = np.where(nonzero, half, 1.0)
    chord = v * dt[None] * np.where(nonzero, np.sin(safe) / safe, 1.0)
    out = np.empty((v.shape[0] + 1, pose.shape[0], 3))
    out[0] = pose
    out[1:, :, 0] = pose[None, :, 0] + np.cumsum(chord * np.cos(mid), 0)
    out[1:, :, 1] = pose[None, :, 1] + np.cumsum(chord * np.sin(mid), 0)
    out[1:, :, 2] = np.mod(theta[1:] + math.pi, 2 * math.pi) - math.pi
    return out


def integrate(pose: F64, v: F64, w: F64, dt: F64) -> F64:
    """Exact unicycle integration over dt with constant v, w (arcs); pose (N, 3)."""
    half = 0.5 * w * dt
    chord = v * dt * np.sinc(half / math.pi)
    out = np.empty_like(pose)
    mid = pose[:, 2] + half
    out[:, 0] = pose[:, 0] + chord * np.cos(mid)
    out[:, 1] = pose[:, 1] + chord * np.sin(mid)
    out[:, 2] = np.mod(pose[:, 2] + w * dt + math.pi, 2 * math.pi) - math.pi
    return out


def arc(pose: F64, v: float, w: float, dt: float) -> F64:
    """:func:`integrate` for one pose with Python floats (the bisection's inner loop)."""
    half = 0.5 * w * dt
    chord = v * dt * (math.sin(half) / half if abs(half) > 1e-12 else 1.0)
    mid = float(pose[2]) + half
    yaw = (float(pose[2]) + w * dt + math.pi) % (2 * math.pi) - math.pi
    return np.array([pose[0] + chord * math.cos(mid), pose[1] + chord * math.sin(mid), yaw])


class Motion:
    """Per-env true robot parameters and the motor model / arc integration of one step.

    Args:
        robot: the nominal robot (what odometry assumes).
        n_envs: N.
        odom_is_truth: no slip and no robot scaling: odometry is exactly the true motion.
        wheel_noise: multiplicative wheel-speed noise is on.
    """

    def __init__(
        self, robot: RobotProfile, n_envs: int, odom_is_truth: bool, wheel_noise: bool
    ) -> None:
        n = n_envs
        self.robot = robot
        self.n = n
        self.odom_is_truth = odom_is_truth
        self.wheel_noise = wheel_noise
        self.true_radius = np.full(n, robot.wheel_radius_m)
        self.true_sep = np.full(n, robot.wheel_separation_m)
        self.true_max_wheel = np.full(n, robot.max_wheel_speed_mps)
        self.true_accel = np.full(n, robot.max_wheel_accel_mps2)
        self.body_radius = np.full(n, circumscribed_radius(robot))
        #: no wheel noise, slip or scaling, and numba: every batch size runs the kernel
        self.kernel_path = odom_is_truth and not wheel_noise and use_numba()
        #: numba: the array path (:meth:`substeps`) runs its compiled kernel
        self.compiled = use_numba()
        self._ones2 = np.ones((n, 2))

    @property
    def scalar_path(self) -> bool:
        """Whether :meth:`substeps_one` applies (one env, no noise, slip or scaling)."""
        return self.n == 1 and self.odom_is_truth and not self.wheel_noise

    def substeps_compiled(
        self, wheels: F64, pose: F64, radps: F64, dt: F64, dts: F64, k: int
    ) -> tuple[F64, F64, F64, F64]:
        """The motor model and arcs through the compiled kernel (:attr:`kernel_path`):
        (wheels at the end (N, 2), v (K, N), w (K, N), poses (K + 1, N, 3))."""
        return motion_compiled(
            np.ascontiguousarray(wheels),
            np.ascontiguousarray(pose),
            np.ascontiguousarray(radps, dtype=np.float64),
            self.true_radius,
            self.true_max_wheel,
            self.true_accel,
            self.true_sep,
            np.ascontiguousarray(dt),
            np.ascontiguousarray(dts),
            k,
        )

    def set_robot(self, i: int, robot: RobotProfile, radius: float) -> None:
        """Env i's true (possibly scaled) robot for its new episode."""
        self.true_radius[i] = robot.wheel_radius_m
        self.true_sep[i] = robot.wheel_separation_m
        self.true_max_wheel[i] = robot.max_wheel_speed_mps
        self.true_accel[i] = robot.max_wheel_accel_mps2
        self.body_radius[i] = radius

    def substeps(
        self,
        wheels: F64,
        pose: F64,
        odom: F64,
        radps: F64,
        dt: F64,
        dts: F64,
        t: F64,
        noise_f: npt.NDArray[np.floating[Any]],
        slip: npt.NDArray[np.floating[Any]],
    ) -> tuple[F64, F64, F64, F64 | None, F64, F64, F64, F64]:
        """Motor model and arcs for all envs.

        Args:
            wheels: (N, 2) true rim speeds at the start of the step.
            pose, odom: (N, 3).
            radps: (N, 2) commanded wheel speeds (rad/s).
            dt: (N,) step length; dts: (N,) substep length; t: (K + 1, N, 1) substep times.
            noise_f: (N, 2) wheel-speed factors; slip: (N, 2) slip fractions.

        Returns:
            wheels at the end (N, 2), poses and odometry (K + 1, N, 3), the narrow phase's
            per-substep speeds (K, 4, N) (None when odometry is the truth: stacked later only
            if needed), v and w as integrated, and the true v, w (K, N).
        """
        n = self.n
        if self.compiled:  # the same operations per env in one call (sim/randkernels.py)
            return self._substeps_noisy(wheels, pose, odom, radps, dt, dts, t, noise_f, slip)
        limit = self.true_max_wheel[:, None]
        target = np.minimum(np.maximum(radps * self.true_radius[:, None], -limit), limit)
        accel = self.true_accel[None, :, None]
        delta = (target - wheels)[None]
        t_sat = np.abs(delta) / accel
        area = wheels[None] * t + np.where(
            t < t_sat, np.sign(delta) * accel * t * t / 2.0, delta * (t - t_sat / 2.0)
        )
        wheel_k = (area[1:] - area[:-1]) / dts[None, :, None]  # mean rim speed per substep
        budget = (self.true_accel * dt)[:, None]
        wheel_end = wheels + np.minimum(np.maximum(delta[0], -budget), budget)
        turning = wheel_k * noise_f[None] if self.wheel_noise else wheel_k
        if self.odom_is_truth:
            # no slip, no robot scaling: odometry integrates exactly the true motion
            v = 0.5 * (turning[..., 0] + turning[..., 1])
            w = (turning[..., 1] - turning[..., 0]) / self.true_sep
            poses = integrate_substeps(pose, v, w, dts)
            odoms = poses
            speeds = None  # (K, 4, N), stacked by the caller only if the narrow phase runs
            v_true, w_true = v, w
        else:
            ground = turning * (1.0 - slip)[None]
            enc = turning * (self.robot.wheel_radius_m / self.true_radius)[None, :, None]
            # true motion and odometry integrated together: columns [0, n) true, [n, 2n) odom
            v = np.concatenate(
                [0.5 * (ground[..., 0] + ground[..., 1]), 0.5 * (enc[..., 0] + enc[..., 1])],
                axis=1,
            )
            w = np.concatenate(
                [
                    (ground[..., 1] - ground[..., 0]) / self.true_sep,
                    (enc[..., 1] - enc[..., 0]) / self.robot.wheel_separation_m,
                ],
                axis=1,
            )
            both = integrate_substeps(np.concatenate([pose, odom]), v, w, np.tile(dts, 2))
            poses = both[:, :n]
            odoms = both[:, n:]
            speeds = np.stack([v[:, :n], w[:, :n], v[:, n:], w[:, n:]], axis=1)  # (K, 4, N)
            v_true, w_true = v[:, :n], w[:, :n]
        return wheel_end, poses, odoms, speeds, v, w, v_true, w_true

    def _substeps_noisy(
        self,
        wheels: F64,
        pose: F64,
        odom: F64,
        radps: F64,
        dt: F64,
        dts: F64,
        t: F64,
        noise_f: npt.NDArray[np.floating[Any]],
        slip: npt.NDArray[np.floating[Any]],
    ) -> tuple[F64, F64, F64, F64 | None, F64, F64, F64, F64]:
        """:meth:`substeps` through the compiled kernel (the same results)."""
        wheel_end, poses, odoms, speeds = motion_noisy_compiled(
            wheels, pose, odom, radps, self.true_radius, self.true_max_wheel, self.true_accel,
            self.true_sep, self.robot.wheel_separation_m,
            self.robot.wheel_radius_m / self.true_radius,
            np.ascontiguousarray(noise_f if self.wheel_noise else self._ones2),
            np.ascontiguousarray(1.0 - slip), dt, dts, t.shape[0] - 1,
        )  # fmt: skip
        v_true, w_true = speeds[:, 0], speeds[:, 1]
        if self.odom_is_truth:  # as the array path: odometry is the true motion, no speeds
            return wheel_end, poses, poses, None, v_true, w_true, v_true, w_true
        return wheel_end, poses, odoms, speeds, v_true, w_true, v_true, w_true

    def substeps_one(
        self, wheels: F64, pose: F64, radps: F64, dt: F64, dts: F64, k: int
    ) -> tuple[F64, F64, F64, F64]:
        """:meth:`substeps` then :func:`integrate_substeps` for one env without wheel noise,
        slip or scaling, in Python floats: the same IEEE operations in the same order as the
        array code (sin and cos through the same numpy functions), so the result is
        bit-identical (tests/test_sim_env.py compares single and batched envs). Returns
        (wheels at the end (1, 2), v (K, 1), w (K, 1), poses (K + 1, 1, 3)).
        """
        radius = float(self.true_radius[0])
        limit = float(self.true_max_wheel[0])
        accel = float(self.true_accel[0])
        h = float(dts[0])
        budget = accel * float(dt[0])
        times = [float(i) * h for i in range(k + 1)]
        rims = []  # per wheel: mean rim speed of every substep
        ends = []
        for w0, rate in zip(wheels[0].tolist(), radps[0].tolist(), strict=True):
            target = min(max(rate * radius, -limit), limit)
            delta = target - w0
            t_sat = abs(delta) / accel
            sign = 1.0 if delta > 0.0 else -1.0 if delta < 0.0 else 0.0
            area = [
                w0 * ti
                + (sign * accel * ti * ti / 2.0 if ti < t_sat else delta * (ti - t_sat / 2.0))
                for ti in times
            ]
            rims.append([(area[i + 1] - area[i]) / h for i in range(k)])
            ends.append(w0 + min(max(delta, -budget), budget))
        left, right = rims
        sep = float(self.true_sep[0])
        v = [0.5 * (left[i] + right[i]) for i in range(k)]
        w = [(right[i] - left[i]) / sep for i in range(k)]
        # integrate_substeps
        x, y, yaw = pose[0].tolist()
        dth = [wi * h for wi in w]
        turned = [0.0]
        for i, d in enumerate(dth):
            turned.append(d if i == 0 else turned[-1] + d)  # cumsum copies the first term
        theta = [yaw + tr for tr in turned]
        half = [0.5 * d for d in dth]
        mid = [theta[i] + half[i] for i in range(k)]
        safe = [hf if hf != 0.0 else 1.0 for hf in half]
        sin_safe = np.sin(np.array(safe)).tolist()
        chord = [v[i] * h * (sin_safe[i] / safe[i] if half[i] != 0.0 else 1.0) for i in range(k)]
        mids = np.array(mid)
        cos_mid = np.cos(mids).tolist()
        sin_mid = np.sin(mids).tolist()
        rows = [[x, y, yaw]]
        sx = sy = 0.0
        for i in range(k):
            px = cos_mid[i] * chord[i]
            py = sin_mid[i] * chord[i]
            sx = px if i == 0 else sx + px
            sy = py if i == 0 else sy + py
            rows.append([x + sx, y + sy, (theta[i + 1] + math.pi) % (2 * math.pi) - math.pi])
        poses = np.array(rows).reshape(k + 1, 1, 3)
        return np.array([ends]), np.array(v)[:, None], np.array(w)[:, None], poses
