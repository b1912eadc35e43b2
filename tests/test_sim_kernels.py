"""The compiled (numba) raycast kernel: equal to the numpy caster, cached on disk."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mapless.sim import kernels
from mapless.sim.raycast import _beam_cos_sin, cast_rays_numpy, cast_rays_padded

pytest.importorskip("numba", reason="numba (the sim extra) is not installed")


def _scenes(n_worlds: int, seed: int) -> tuple[np.ndarray, ...]:
    """Random sensor poses in procedural layouts, with padding slots and a moving circle."""
    from mapless.sim.scenarios import procedural_layout
    from mapless.sim.world import FAR

    rng = np.random.default_rng(seed)
    layouts = [procedural_layout(int(s)) for s in rng.integers(0, 50, n_worlds)]
    n_seg = max(lay.edges.shape[0] for lay in layouts) + 2
    n_circ = max(lay.circles.shape[0] for lay in layouts) + 2
    segs = np.full((n_worlds, n_seg, 4), FAR)
    circs = np.full((n_worlds, n_circ, 3), FAR)
    circs[..., 2] = 0.0
    origins = np.empty((n_worlds, 2))
    for i, lay in enumerate(layouts):
        segs[i, : lay.edges.shape[0]] = lay.edges
        circs[i, : lay.circles.shape[0]] = lay.circles
        centers = lay.cell_centers().reshape(-1, 2)[lay.clear(0.15).reshape(-1)]
        origins[i] = centers[rng.integers(centers.shape[0])]
        circs[i, -1] = (*(origins[i] + rng.uniform(-1, 1, 2)), 0.12)  # a moving obstacle
    base = rng.uniform(-math.pi, math.pi, n_worlds)
    return origins, base, segs, circs


@pytest.mark.parametrize(("n_worlds", "n_beams"), [(1, 360), (2, 181), (9, 360)])
def test_kernel_equals_the_numpy_caster(n_worlds: int, n_beams: int) -> None:
    inc = 2 * math.pi / 360
    ck, sk = _beam_cos_sin(n_beams, inc)
    for seed in range(8):
        origins, base, segs, circs = _scenes(n_worlds, seed)
        want = cast_rays_numpy(origins, base, n_beams, inc, segs, circs)
        got = kernels.cast_rays_compiled(origins, base, n_beams, inc, segs, circs, ck, sk)
        assert got.dtype == np.float32 and got.shape == (n_worlds, n_beams)
        hit = np.isfinite(want)
        assert np.array_equal(hit, np.isfinite(got))
        assert hit.mean() > 0.5  # the scenes are enclosed rooms: most beams hit something
        np.testing.assert_allclose(got[hit], want[hit], rtol=0, atol=2e-6)


def test_one_world_and_many_worlds_give_the_same_rows() -> None:
    origins, base, segs, circs = _scenes(6, 99)
    inc = 2 * math.pi / 360
    many = cast_rays_padded(origins, base, 360, inc, segs, circs)
    for i in range(6):
        sl = slice(i, i + 1)
        one = cast_rays_padded(origins[sl], base[sl], 360, inc, segs[sl], circs[sl])
        assert np.array_equal(one[0], many[i])


def test_environment_variable_selects_the_numpy_caster(monkeypatch: pytest.MonkeyPatch) -> None:
    assert kernels.use_numba()
    monkeypatch.setenv(kernels.KERNEL_ENV, "numpy")
    assert not kernels.use_numba()


_PROBE = """
import json, math, time
import numpy as np
from mapless.sim import kernels
from mapless.sim.raycast import _beam_cos_sin
ck, sk = _beam_cos_sin(360, 2 * math.pi / 360)
segs = np.array([[[1.0, 1.0, 1.0, -1.0]]])  # free side towards the sensor
circs = np.array([[[0.0, 2.0, 0.5]]])
t0 = time.perf_counter()
out = kernels.cast_rays_compiled(
    np.zeros((1, 2)), np.zeros(1), 360, 2 * math.pi / 360, segs, circs, ck, sk
)
first_call_s = time.perf_counter() - t0
stats = kernels.cast_kernel().stats
print(json.dumps({
    "hits": sum(stats.cache_hits.values()),
    "misses": sum(stats.cache_misses.values()),
    "first_call_s": first_call_s,
    "range0": float(out[0, 0]),
    "range90": float(out[0, 90]),
}))
"""


def test_second_process_loads_the_kernel_from_the_cache(tmp_path: Path) -> None:
    """NUMBA_CACHE_DIR (what an installed, read-only package falls back to) gets the compiled
    kernel in the first process; a second process loads it without compiling."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    env.pop(kernels.KERNEL_ENV, None)
    runs = []
    for _ in range(2):
        proc = subprocess.run(
            [sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=120
        )
        assert proc.returncode == 0, proc.stderr
        runs.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    first, second = runs
    assert first["misses"] >= 1 and first["hits"] == 0  # compiled, then written to the cache
    assert second["hits"] >= 1 and second["misses"] == 0  # loaded, not compiled
    assert any((tmp_path / "numba-cache").rglob("*.nbi"))
    assert first["range0"] == pytest.approx(1.0) and second["range90"] == pytest.approx(1.5)


def test_motion_kernel_equals_the_numpy_motion_model() -> None:
    """The compiled motor model and arcs equal the array path (with per-env step jitter,
    wheels accelerating, saturating and reversing)."""
    from mapless.runtime.profiles import load_profile
    from mapless.sim.motion import Motion

    robot = load_profile("turtlebot3_burger")
    n, k = 64, 4
    motion = Motion(robot, n, odom_is_truth=True, wheel_noise=False)
    assert motion.kernel_path
    rng = np.random.default_rng(3)
    for _ in range(5):
        wheels = rng.uniform(-0.22, 0.22, (n, 2))
        wheels[:8] = 0.0
        pose = np.column_stack([rng.uniform(-3, 3, (n, 2)), rng.uniform(-math.pi, math.pi, n)])
        radps = rng.uniform(-8.0, 8.0, (n, 2))
        radps[8:16] = radps[8:16, ::-1]  # turning in place
        dt = 0.2 * (1.0 + rng.uniform(-0.1, 0.1, n))
        dts = dt / k
        t = (np.arange(k + 1, dtype=np.float64)[:, None] * dts[None, :])[..., None]
        end_k, v_k, w_k, poses_k = motion.substeps_compiled(wheels, pose, radps, dt, dts, k)
        end, poses, _odoms, _speeds, v, w, _vt, _wt = motion.substeps(
            wheels, pose, pose, radps, dt, dts, t, np.ones((n, 2)), np.zeros((n, 2))
        )
        np.testing.assert_allclose(end_k, end, rtol=0, atol=1e-12)
        np.testing.assert_allclose(v_k, v, rtol=0, atol=1e-12)
        np.testing.assert_allclose(w_k, w, rtol=0, atol=1e-12)
        np.testing.assert_allclose(poses_k, poses, rtol=0, atol=1e-12)
        assert np.abs(poses_k[-1, :, :2] - pose[:, :2]).max() > 0.01  # the robots moved


def test_wavefront_kernel_gives_the_numpy_path_lengths(monkeypatch: pytest.MonkeyPatch) -> None:
    """Same candidates, same additions: the compiled wavefront's lengths equal numpy's
    exactly, with and without a target and a cost cap."""
    from mapless.sim import sampling
    from mapless.sim.scenarios import paper_layout, procedural_layout

    rng = np.random.default_rng(0)
    for layout in (paper_layout(), procedural_layout(3), procedural_layout(11)):
        clear = sampling.coarsen(layout.clear(0.2), 2)
        cells = np.argwhere(clear)
        for _ in range(3):
            start = tuple(int(v) for v in cells[rng.integers(len(cells))])
            goal = tuple(int(v) for v in cells[rng.integers(len(cells))])
            for target, cap in ((None, 500.0), (goal, 500.0), (None, 12.0)):
                monkeypatch.setenv(kernels.KERNEL_ENV, "numpy")
                want = sampling.wavefront(clear, start, cap, target)  # type: ignore[arg-type]
                monkeypatch.setenv(kernels.KERNEL_ENV, "numba")
                got = sampling.wavefront(clear, start, cap, target)  # type: ignore[arg-type]
                assert np.array_equal(got, want)
                assert np.isfinite(want).sum() > 1


@pytest.mark.parametrize("scenario", ["paper", "map"])
def test_footprint_precheck_never_hides_a_pymunk_contact(scenario: str) -> None:
    """Where the compiled pre-check says the footprint is clear by more than
    PRECHECK_GAP_M, pymunk finds no contact; pymunk contacts all have a zero gap. Poses have
    their centre outside every obstacle, as in the simulator (a robot starts clear and stops
    at its first contact)."""
    from conftest import MAPS, require_shared

    from mapless.sim.collisions import PRECHECK_GAP_M
    from mapless.sim.env import make_env
    from mapless.sim.layout import points_in_polygons

    opts = {"map_yaml": str(require_shared(MAPS["turtlebot3_world"]))} if scenario == "map" else {}
    env = make_env(scenario, **opts)
    env.reset(seed=0)
    sim = env.sim
    world = sim.worlds[0]
    geo = sim.world
    kernel = kernels.footprint_kernel()
    lo_x, lo_y, hi_x, hi_y = world.layout.bounds
    rng = np.random.default_rng(0)
    counts = {"clear": 0, "contact": 0, "close": 0}
    for _ in range(3000):
        x, y = rng.uniform(lo_x, hi_x), rng.uniform(lo_y, hi_y)
        yaw = rng.uniform(-math.pi, math.pi)
        if scenario == "map":
            row, col = world.layout.world_to_cell(np.array([x, y]))
            if not world.layout.free[row, col]:
                continue
        elif points_in_polygons(np.array([[x, y]]), world.layout.polygons)[0]:
            continue
        gap = kernel(
            x, y, yaw, world.footprint, world.robot.footprint_radius_m, world.radius,
            geo.col_pad, geo.circ_pad, 0,
        )  # fmt: skip
        world.body.position = (x, y)
        world.body.angle = yaw
        contact = bool(world.space.shape_query(world.shape))
        if gap > PRECHECK_GAP_M:
            assert not contact, (x, y, yaw, gap)
            counts["clear"] += 1
        elif contact:
            assert gap == 0.0
            counts["contact"] += 1
        else:
            counts["close"] += 1
    assert counts["clear"] > 300 and counts["contact"] > 20, counts


@pytest.mark.parametrize("scenario", ["paper", "procedural"])
def test_compiled_and_numpy_simulators_give_the_same_episode(
    scenario: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """End to end (scan, motion, broad phase, pre-check, flags, wavefront): the simulator
    with its kernels follows the numpy simulator's episode (to float round-off)."""
    from mapless.sim.env import make_env

    actions = np.random.default_rng(4).uniform(0.2, 1.0, (80, 2)).astype(np.float32)

    def episode(kernel: str) -> np.ndarray:
        monkeypatch.setenv(kernels.KERNEL_ENV, kernel)
        env = make_env(scenario, sensor="lds01")
        obs, _ = env.reset(seed=5)
        out = [obs]
        for a in actions:
            obs, reward, term, trunc, _info = env.step(a)
            out.append(np.append(obs, [reward, term, trunc]))
            if term or trunc:
                break
        return np.array([np.resize(o, 17) for o in out])

    numpy_run = episode("numpy")
    compiled_run = episode("numba")
    assert compiled_run.shape == numpy_run.shape and len(numpy_run) > 10
    np.testing.assert_allclose(compiled_run, numpy_run, rtol=0, atol=1e-5)
