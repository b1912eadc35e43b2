"""Compiled kernels (numba) for the simulator's per-step hot spots: the LiDAR raycast.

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


def _cast_padded(
    origins: F64,
    base_angles: F64,
    angle_increment: float,
    segments: F64,
    circles: F64,
    ck: F32,
    sk: F32,
    out: F32,
) -> None:
    """Fill ``out`` (N, B), preset to +inf, with the first hit along every beam."""
    n = origins.shape[0]
    n_beams = out.shape[1]
    n_seg = segments.shape[1]
    n_circ = circles.shape[1]
    inc = angle_increment
    zero32 = np.float32(0.0)
    for i in range(n):
        ox = origins[i, 0]
        oy = origins[i, 1]
        cb = math.cos(base_angles[i])
        sb = math.sin(base_angles[i])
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


_compiled: Callable[..., None] | None = None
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


def cast_kernel() -> Any:
    """The numba dispatcher of the raycast kernel (compiled, or loaded from the cache, on
    its first call)."""
    global _compiled
    if _compiled is None:
        import numba

        _compiled = numba.njit(cache=True, nogil=True, error_model="numpy")(_cast_padded)
    return _compiled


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
    """:func:`~mapless.sim.raycast.cast_rays_padded` through the compiled kernel."""
    out = np.full((origins.shape[0], n_beams), np.inf, dtype=np.float32)
    cast_kernel()(
        np.ascontiguousarray(origins, dtype=np.float64),
        np.ascontiguousarray(base_angles, dtype=np.float64),
        float(angle_increment),
        np.ascontiguousarray(segments, dtype=np.float64),
        np.ascontiguousarray(circles, dtype=np.float64),
        ck,
        sk,
        out,
    )
    return out
