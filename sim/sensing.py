"""Sensing: LiDAR scans of N worlds, sensor randomization, latency, sectors and the state.

A scan is raycast from each robot's sensor pose against its world's padded geometry
(:func:`~mapless.sim.raycast.cast_rays_padded`), then the sensor model applies the
per-episode range clip and bias, per-beam noise and dropouts, and the range limit. Scans
pass through an optional latency queue; the contract's ``compute_sectors_batch`` (one env:
``sectors_from_ranges``, which equals its batch row exactly) turns them into the 9 sectors, and
``build_states`` into the 14-value state. Nothing else computes sectors.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from mapless.runtime.contract import (
    Contract,
    OneScanSectors,
    SectorSpec,
    build_state,
    build_states,
    compute_sectors_batch,
    padded_sector_index,
    reading_limits,
    sector_layout,
    sectors_from_ranges,
    sectors_one_scan,
)
from mapless.sim.kernels import scan_compiled, use_numba
from mapless.sim.noise import StepNoise
from mapless.sim.randkernels import sensor_model_compiled
from mapless.sim.randomization import Randomization
from mapless.sim.raycast import _beam_cos_sin, cast_rays_padded
from mapless.sim.sensors import SensorConfig

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]


class Sensing:
    """The LiDAR of N envs, its per-episode randomization and the latest scans and sectors.

    Args:
        contract: gives the sector spec and the state.
        sensor: the sensor profile.
        spec: the contract's sector spec for the sensor's nominal mount yaw.
        rand: the randomization options.
        noise: the per-step noise streams (shared with the simulator; only options that
            are on have one).
        n_envs: N.
    """

    def __init__(
        self,
        contract: Contract,
        sensor: SensorConfig,
        spec: SectorSpec,
        rand: Randomization,
        noise: dict[str, StepNoise],
        n_envs: int,
    ) -> None:
        n, b = n_envs, sensor.n_beams
        self.contract = contract
        self.sensor = sensor
        self.spec = spec
        self.rand = rand
        self.noise = noise
        self.n = n
        self.ranges = np.full((n, b), np.inf, dtype=np.float32)  # latest observed scan
        self.sectors = np.zeros((n, 9), dtype=np.float32)
        self.scan_queue = np.full((n, rand.sensor_latency_max_steps + 1, b), np.inf, np.float32)
        self.scan_delay = np.zeros(n, dtype=np.int64)
        self.mount_error = np.zeros(n)
        self.range_bias = np.zeros(n)
        self.range_clip = np.full(n, np.inf)
        r = rand
        self.randomized = bool(
            r.max_range_clip_min_m > 0
            or r.range_bias_max_m > 0
            or "range_noise" in noise
            or "dropout" in noise
        )
        s = sensor
        self.layout = sector_layout(
            float(s.angle_min_rad),
            float(s.angle_increment_rad),
            int(s.n_beams),
            float(spec.mount_yaw_rad),
        )
        #: numba: sensor pose, raycast and range limit in one compiled kernel
        self.compiled = use_numba()
        #: the float32 reading limits of the contract's per-scan path, computed once
        self._limits = reading_limits(s.range_min_m, s.range_max_m, spec.max_range_m)
        #: one scan: the controller's per-scan reduction (index matrix and buffers built once)
        index = padded_sector_index(self.layout) if self.layout.order.size else None
        self._one_scan = OneScanSectors(index, *self._limits) if index is not None else None
        self._cos_sin = _beam_cos_sin(s.n_beams, s.angle_increment_rad)
        #: the scan kernel's float arguments: mount x, y, yaw of beam 0, increment, limit
        self._scan_floats = (
            float(s.mount_x_m),
            float(s.mount_y_m),
            float(s.mount_yaw_rad + s.angle_min_rad),
            float(s.angle_increment_rad),
            math.inf if self.randomized else float(s.range_max_m),
        )

    def scan(self, pose: F64, segs: F64, circs: F64, envs: I64) -> F32:
        """Simulated LaserScan ranges (after sensor randomization) of the listed envs, from
        their poses (M, 3) and padded geometry (M, S, 4), (M, C, 3)."""
        s = self.sensor
        full = envs.size == self.n
        if self.compiled:
            ck, sk = self._cos_sin
            mount_x, mount_y, yaw_offset, increment, limit = self._scan_floats
            ranges = scan_compiled(
                np.ascontiguousarray(pose),
                mount_x,
                mount_y,
                yaw_offset,
                self.mount_error if full else self.mount_error[envs],
                s.n_beams,
                increment,
                segs,
                circs,
                ck,
                sk,
                limit,
            )
            return self.sensor_model(ranges, envs) if self.randomized else ranges
        yaw = pose[:, 2]
        c, sn = np.cos(yaw), np.sin(yaw)
        # x + c·mx − sn·my, y + sn·mx + c·my, evaluated in this order (as one expression)
        origins = np.empty((envs.size, 2))
        np.add(pose[:, 0], c * s.mount_x_m, out=origins[:, 0])
        origins[:, 0] -= sn * s.mount_y_m
        np.add(pose[:, 1], sn * s.mount_x_m, out=origins[:, 1])
        origins[:, 1] += c * s.mount_y_m
        mount_error = self.mount_error if full else self.mount_error[envs]
        base = yaw + s.mount_yaw_rad + mount_error + s.angle_min_rad
        ranges = cast_rays_padded(origins, base, s.n_beams, s.angle_increment_rad, segs, circs)
        return self.sensor_model(ranges, envs)

    def sensor_model(self, ranges: F32, envs: I64) -> F32:
        """Range clip, bias, noise, the range limit and dropouts (in place where possible)."""
        r = self.rand
        s = self.sensor
        out = ranges
        if not self.randomized:
            # raycast ranges are >= 0 (np.maximum(out, 0) would return them unchanged)
            np.copyto(out, np.float32(np.inf), where=out > np.float32(s.range_max_m))
            return out
        if self.compiled and out.dtype == np.float32 and out.flags.c_contiguous:
            # the same float32 operations per reading, in one call (sim/randkernels.py)
            return sensor_model_compiled(
                out,
                self.range_clip[envs].astype(np.float32) if r.max_range_clip_min_m > 0 else None,
                self.range_bias[envs].astype(np.float32) if r.range_bias_max_m > 0 else None,
                self.noise["range_noise"].take(envs) if "range_noise" in self.noise else None,
                r.range_noise_std_m,
                s.range_max_m,
                self.noise["dropout"].take(envs) if "dropout" in self.noise else None,
                r.dropout_prob,
                {"nan": np.nan, "inf": np.inf, "zero": 0.0}[r.dropout_value],
            )
        if r.max_range_clip_min_m > 0:
            out = np.where(out > self.range_clip[envs, None].astype(np.float32), np.inf, out)
        if r.range_bias_max_m > 0:
            out = out + self.range_bias[envs, None].astype(np.float32)
        if "range_noise" in self.noise:
            out = out + np.float32(r.range_noise_std_m) * self.noise["range_noise"].take(envs)
        out = np.where(out > np.float32(s.range_max_m), np.float32(np.inf), np.maximum(out, 0))
        if "dropout" in self.noise:
            drop = self.noise["dropout"].take(envs) < np.float32(r.dropout_prob)
            value = {"nan": np.nan, "inf": np.inf, "zero": 0.0}[r.dropout_value]
            out = np.where(drop, np.float32(value), out)
        return np.asarray(out, dtype=np.float32)

    def observe(self, envs: I64, fresh: F32, reset: bool) -> None:
        """Push fresh scans through the sensor-latency queue and build sectors."""
        if self.scan_queue.shape[1] > 1:
            if reset:
                self.scan_queue[envs] = fresh[:, None, :]
            else:
                self.scan_queue[envs] = np.roll(self.scan_queue[envs], 1, axis=1)
                self.scan_queue[envs, 0] = fresh
            observed = self.scan_queue[envs, self.scan_delay[envs]]
        else:
            observed = fresh
        if envs.size == self.n:
            self.ranges[...] = observed
        else:
            self.ranges[envs] = observed
        s = self.sensor
        if envs.size == 1:
            # one scan: the contract's per-scan path (OneScanSectors, as the controller runs
            # it; it equals the batch row exactly, tests/test_contract_properties.py and
            # tests/test_contract_perscan.py), with the limits of reading_limits computed once
            row = observed[0]
            if self._one_scan is not None and row.dtype == np.float32:
                one = self._one_scan(row)  # what the robot's controller runs per scan
            elif self.layout.order.size and row.dtype == np.float32:
                one = sectors_one_scan(row, self.layout, *self._limits)
            else:
                one = sectors_from_ranges(
                    row, self.layout, s.range_min_m, s.range_max_m, self.spec.max_range_m
                )
            self.sectors[int(envs[0])] = one.distances
            return
        sec = compute_sectors_batch(
            observed,
            s.angle_min_rad,
            s.angle_increment_rad,
            s.range_min_m,
            s.range_max_m,
            self.spec,
        )
        self.sectors[envs] = sec.distances

    def states(self, envs: I64, odom: F64, goal: F64, prev_action: F64) -> F32:
        """The contract state (M, 14) of the listed envs from the latest sectors and the
        full (N, ...) odometry, goal and previous action."""
        if envs.size == 1:
            # the contract's per-scan build_state (equals the build_states row exactly)
            i = int(envs[0])
            state = build_state(self.sectors[i], odom[i], goal[i], prev_action[i], self.contract)
            return np.asarray(state[None], dtype=np.float32)
        return build_states(
            self.sectors[envs], odom[envs], goal[envs], prev_action[envs], self.contract
        )
