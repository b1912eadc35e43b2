"""Compiled (numba) kernels of the randomized step: the sensor model and the motion model
with wheel noise, slip and a scaled robot.

With the ``training`` randomization preset (what ``mapless train --recipe transfer`` runs)
the step used numpy's array path for these two, about a fifth of a 32-env step in numpy
temporaries. These kernels run the same operations on the same types in the same order
(float32 where the array code is float32, each noise factor prepared by the caller exactly as
before), so they give the same bits: the digests of recorded randomized trajectories are
unchanged, and tests/test_sim_speed_paths.py compares them with the array code.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from mapless.sim.kernels import _dispatcher

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
Bool = npt.NDArray[np.bool_]


def _sensor_model(
    ranges: F32,
    clip: F32,
    bias: F32,
    noise: F32,
    std: F32,
    range_max: F32,
    drop: F32,
    drop_prob: F32,
    drop_value: F32,
    flags: Bool,
) -> None:
    """In place on ``ranges`` (M, B) float32, per reading: clip (``> clip[i]`` → +inf),
    bias (``+ bias[i]``), noise (``+ std · noise``), the range limit (``> range_max`` → +inf,
    else ``max(r, 0)``), dropout (``drop < drop_prob`` → ``drop_value``). ``flags`` says
    which of clip, bias, noise, dropout are on; scalars come as 1-element float32 arrays."""
    use_clip, use_bias, use_noise, use_drop = flags[0], flags[1], flags[2], flags[3]
    inf = np.float32(np.inf)
    zero = np.float32(0.0)
    for i in range(ranges.shape[0]):
        for b in range(ranges.shape[1]):
            r = ranges[i, b]
            if use_clip and r > clip[i]:
                r = inf
            if use_bias:
                r = r + bias[i]
            if use_noise:
                r = r + std[0] * noise[i, b]
            if r > range_max[0]:
                r = inf
            elif r < zero:  # np.maximum(r, 0): NaN and -0.0 stay
                r = zero
            if use_drop and drop[i, b] < drop_prob[0]:
                r = drop_value[0]
            ranges[i, b] = r


def sensor_model_compiled(
    ranges: F32,
    clip: F32 | None,
    bias: F32 | None,
    noise: F32 | None,
    std: float,
    range_max: float,
    drop: F32 | None,
    drop_prob: float,
    drop_value: float,
) -> F32:
    """:meth:`mapless.sim.sensing.Sensing.sensor_model` (randomized) through the kernel, in
    place on ``ranges`` (M, B) float32; None switches an option off."""
    m = ranges.shape[0]
    empty = np.zeros((m, 1), dtype=np.float32)
    flags = np.array([clip is not None, bias is not None, noise is not None, drop is not None])
    _dispatcher(_sensor_model)(
        ranges,
        np.zeros(m, np.float32) if clip is None else clip,
        np.zeros(m, np.float32) if bias is None else bias,
        empty if noise is None else noise,
        np.array([std], np.float32),
        np.array([range_max], np.float32),
        empty if drop is None else drop,
        np.array([drop_prob], np.float32),
        np.array([drop_value], np.float32),
        flags,
    )
    return ranges


def _motion_noisy(
    wheels: F64,
    pose: F64,
    odom: F64,
    radps: F64,
    radius: F64,
    max_wheel: F64,
    accel: F64,
    sep: F64,
    nominal_sep: float,
    enc_scale: F64,
    noise_f: F32,
    keep: F32,
    dt: F64,
    dts: F64,
    wheel_end: F64,
    both: F64,
    speeds: F64,
) -> None:
    """The array path of :meth:`mapless.sim.motion.Motion.substeps` for N envs: the motor
    model, the rim speeds times the wheel-noise factors ``noise_f``, the ground speeds
    (times ``keep`` = 1 − slip) and the encoder speeds (times ``enc_scale`` = nominal /
    true wheel radius), and the arcs of both. Fills ``wheel_end`` (N, 2), ``both``
    (2, K + 1, N, 3): true poses, odometry, and ``speeds`` (K, 4, N): true v, w, odometry
    v, w."""
    n = pose.shape[0]
    k = speeds.shape[0]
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
        for s in range(k):
            left = rims[s, 0] * noise_f[i, 0]
            right = rims[s, 1] * noise_f[i, 1]
            g0 = left * keep[i, 0]
            g1 = right * keep[i, 1]
            e0 = left * enc_scale[i]
            e1 = right * enc_scale[i]
            speeds[s, 0, i] = 0.5 * (g0 + g1)
            speeds[s, 1, i] = (g1 - g0) / sep[i]
            speeds[s, 2, i] = 0.5 * (e0 + e1)
            speeds[s, 3, i] = (e1 - e0) / nominal_sep
        for c in range(2):  # 0: the true motion from pose, 1: odometry from odom
            start = pose if c == 0 else odom
            x = start[i, 0]
            y = start[i, 1]
            yaw = start[i, 2]
            both[c, 0, i, 0] = x
            both[c, 0, i, 1] = y
            both[c, 0, i, 2] = yaw
            turned = 0.0
            sx = 0.0
            sy = 0.0
            for s in range(k):
                vs = speeds[s, 2 * c, i]
                d = speeds[s, 2 * c + 1, i] * h
                half = 0.5 * d
                mid = (yaw + turned) + half
                chord = vs * h * (math.sin(half) / half if half != 0.0 else 1.0)
                sx += math.cos(mid) * chord
                sy += math.sin(mid) * chord
                turned += d
                both[c, s + 1, i, 0] = x + sx
                both[c, s + 1, i, 1] = y + sy
                both[c, s + 1, i, 2] = ((yaw + turned) + math.pi) % (2 * math.pi) - math.pi


def motion_noisy_compiled(
    wheels: F64,
    pose: F64,
    odom: F64,
    radps: F64,
    radius: F64,
    max_wheel: F64,
    accel: F64,
    sep: F64,
    nominal_sep: float,
    enc_scale: F64,
    noise_f: F32,
    keep: F32,
    dt: F64,
    dts: F64,
    k: int,
) -> tuple[F64, F64, F64, F64]:
    """:func:`_motion_noisy` through the compiled kernel: (wheels at the end (N, 2), true
    poses (K + 1, N, 3), odometry (K + 1, N, 3), speeds (K, 4, N))."""
    n = pose.shape[0]
    wheel_end = np.empty((n, 2))
    both = np.empty((2, k + 1, n, 3))
    speeds = np.empty((k, 4, n))
    _dispatcher(_motion_noisy)(
        np.ascontiguousarray(wheels), np.ascontiguousarray(pose), np.ascontiguousarray(odom),
        np.ascontiguousarray(radps, dtype=np.float64), radius, max_wheel, accel, sep,
        float(nominal_sep), enc_scale, noise_f, keep, np.ascontiguousarray(dt),
        np.ascontiguousarray(dts), wheel_end, both, speeds,
    )  # fmt: skip
    return wheel_end, both[0], both[1], speeds


__all__ = ["motion_noisy_compiled", "sensor_model_compiled"]
