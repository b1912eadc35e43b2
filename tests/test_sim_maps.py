"""map_server loader: pixel → occupancy rules (negate, thresholds, trinary/scale/raw), unknown
space, geometry, and the shared real maps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import MAPS, require_shared
from PIL import Image

from mapless.sim.errors import SimError
from mapless.sim.maps import grid_edges, load_map_yaml, map_layout

PIXELS = np.array([[0, 50, 100, 128, 205, 240, 254, 255]], dtype=np.uint8)


def write_map(tmp_path: Path, pixels: np.ndarray, **fields: object) -> Path:
    Image.fromarray(pixels).save(tmp_path / "m.pgm")
    meta = {
        "image": "m.pgm",
        "resolution": 0.1,
        "origin": [1.0, -2.0, 0.0],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
        **fields,
    }
    lines = [f"{k}: {v}" for k, v in meta.items()]
    (tmp_path / "m.yaml").write_text("\n".join(lines) + "\n")
    return tmp_path / "m.yaml"


def test_trinary_default(tmp_path: Path) -> None:
    m = load_map_yaml(write_map(tmp_path, PIXELS))
    # p = (255 - v) / 255: 1.0, .80, .61, .50, .196, .059, .004, 0
    assert m.occupancy[0].tolist() == [100, 100, -1, -1, -1, 0, 0, 0]
    assert m.traversable[0].tolist() == [False] * 5 + [True] * 3
    assert m.mode == "trinary" and m.resolution == 0.1 and m.origin == (1.0, -2.0, 0.0)


def test_negate_flips_the_probability(tmp_path: Path) -> None:
    m = load_map_yaml(write_map(tmp_path, PIXELS, negate=1))
    # p = v / 255: 0, .196, .39, .50, .80, .94, .996, 1
    assert m.occupancy[0].tolist() == [0, -1, -1, -1, 100, 100, 100, 100]


def test_thresholds_are_read(tmp_path: Path) -> None:
    m = load_map_yaml(write_map(tmp_path, PIXELS, occupied_thresh=0.9, free_thresh=0.45))
    assert m.occupancy[0].tolist() == [100, -1, -1, -1, 0, 0, 0, 0]


def test_scale_mode_keeps_intermediate_probabilities(tmp_path: Path) -> None:
    m = load_map_yaml(write_map(tmp_path, PIXELS, mode="scale"))
    p = (255 - 128) / 255
    expected_mid = round(99 * (p - 0.196) / (0.65 - 0.196))
    assert m.occupancy[0, 3] == expected_mid and 1 <= expected_mid <= 99
    assert m.occupancy[0, 0] == 100 and m.occupancy[0, 7] == 0
    assert not m.traversable[0, 3]  # an uncertain cell is not free space


def test_raw_mode_uses_pixel_values(tmp_path: Path) -> None:
    pixels = np.array([[0, 10, 19, 20, 100, 101, 255]], dtype=np.uint8)
    m = load_map_yaml(write_map(tmp_path, pixels, mode="raw"))
    assert m.occupancy[0].tolist() == [0, 10, 19, 20, 100, -1, -1]
    assert m.traversable[0].tolist() == [True, True, True, False, False, False, False]


def test_rows_are_flipped_so_row_zero_is_the_bottom(tmp_path: Path) -> None:
    pixels = np.full((3, 2), 254, dtype=np.uint8)
    pixels[0, 0] = 0  # top-left pixel of the image is occupied
    m = load_map_yaml(write_map(tmp_path, pixels))
    assert m.occupancy[2, 0] == 100 and m.occupancy[0, 0] == 0


def test_errors_name_the_problem(tmp_path: Path) -> None:
    with pytest.raises(SimError, match="does not exist"):
        load_map_yaml(tmp_path / "none.yaml")
    p = write_map(tmp_path, PIXELS, mode="fancy")
    with pytest.raises(SimError, match="mode"):
        load_map_yaml(p)
    (tmp_path / "bad.yaml").write_text("image: nothere.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n")
    with pytest.raises(SimError, match=r"nothere\.pgm"):
        load_map_yaml(tmp_path / "bad.yaml")


@pytest.mark.parametrize(
    ("yaml_text", "field"),
    [
        ("image: m.pgm\nresolution: abc\norigin: [0, 0, 0]\n", "resolution"),
        ("image: m.pgm\nresolution: -0.1\norigin: [0, 0, 0]\n", "resolution"),
        ("image: m.pgm\norigin: [0, 0, 0]\n", "resolution"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0]\n", "origin"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, zero, 0]\n", "origin"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: 2\n", "negate"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nfree_thresh: 0.9\n", "free_thresh"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nmode: bright\n", "mode"),
        ("resolution: 0.1\norigin: [0, 0, 0]\n", "image"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0\n", "not valid YAML"),
        ("image: notes.png\nresolution: 0.1\norigin: [0, 0, 0]\n", "cannot be read"),
    ],
)
def test_bad_yaml_and_images_give_one_line_naming_file_and_field(
    tmp_path: Path, yaml_text: str, field: str
) -> None:
    write_map(tmp_path, PIXELS)
    (tmp_path / "notes.png").write_text("not an image")
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml_text)
    with pytest.raises(SimError, match=field) as err:
        load_map_yaml(bad)
    message = str(err.value)
    assert "\n" not in message and ("bad.yaml" in message or "notes.png" in message)


def _picture() -> np.ndarray:
    """An 8-bit picture with every kind of pixel: free, occupied, unknown, in between."""
    rng = np.random.default_rng(0)
    return rng.choice(np.array([0, 30, 100, 128, 205, 230, 254, 255], np.uint8), size=(9, 13))


@pytest.mark.parametrize("mode", ["trinary", "scale", "raw"])
def test_png_pgm_8_and_16_bit_and_rgb_images_give_the_same_map(tmp_path: Path, mode: str) -> None:
    pic = _picture()
    if mode == "raw":
        pic = np.minimum(pic, 120)  # raw values are percentages (above 100: unknown)
    reference = load_map_yaml(write_map(tmp_path, pic, mode=mode)).occupancy
    variants = {
        "m8.png": Image.fromarray(pic),
        "m16.png": Image.fromarray(pic.astype(np.uint16) * 257),  # 16-bit, same brightness
        "m16.pgm": Image.fromarray(pic.astype(np.uint16) * 257),
        "rgb.png": Image.fromarray(np.repeat(pic[..., None], 3, axis=2)),
        "palette.png": Image.fromarray(pic).convert("P"),
    }
    for name, img in variants.items():
        img.save(tmp_path / name)
        yaml = write_map(tmp_path, pic, mode=mode, image=name)
        m = load_map_yaml(yaml)
        assert np.array_equal(m.occupancy, reference), name
    assert (reference == 0).any() and (reference == 100).any()
    between = ((reference > 0) & (reference < 100)).any()
    assert (reference == -1).any() if mode == "trinary" else between


def test_negate_of_the_negated_picture_is_the_same_map(tmp_path: Path) -> None:
    pic = _picture()
    plain = load_map_yaml(write_map(tmp_path, pic)).occupancy
    Image.fromarray(255 - pic).save(tmp_path / "neg.png")
    flipped = load_map_yaml(write_map(tmp_path, pic, image="neg.png", negate=1)).occupancy
    assert np.array_equal(plain, flipped)


def test_scale_mode_alpha_marks_unknown(tmp_path: Path) -> None:
    pic = np.full((4, 4), 254, np.uint8)
    rgba = np.dstack([pic, pic, pic, np.full_like(pic, 255)])
    rgba[0, 0, 3] = 0  # a transparent pixel
    Image.fromarray(rgba, "RGBA").save(tmp_path / "a.png")
    m = load_map_yaml(write_map(tmp_path, pic, image="a.png", mode="scale"))
    assert m.occupancy[3, 0] == -1 and (m.occupancy[m.occupancy != -1] == 0).all()


def _building(h: int = 60, w: int = 80, frame: int = 0) -> np.ndarray:
    """A 4 x 3 m building (0.05 m pixels) with an inner wall and a door, ``frame`` pixels of
    unknown around it."""
    img = np.full((h + 2 * frame, w + 2 * frame), 205, np.uint8)
    b = np.zeros((h, w), np.uint8)
    b[2:-2, 2:-2] = 254
    b[2:-2, 40:42] = 0  # inner wall along y ...
    b[25:37, 40:42] = 254  # ... with a 0.6 m door
    img[frame : frame + h, frame : frame + w] = b
    return img


def _episodes_hold(env: object, seeds: range) -> list[tuple[np.ndarray, np.ndarray]]:
    """Reset env for each seed; check start and goal are clear and the goal reachable."""
    out = []
    for seed in seeds:
        env.reset(seed=seed)  # type: ignore[attr-defined]
        sim = env.sim  # type: ignore[attr-defined]
        sampler = sim.worlds[0].sampler
        start, goal = sim.pose[0].copy(), sim.goal[0].copy()
        assert sampler.is_clear(start[:2]) and sampler.is_clear(goal)
        assert sampler.path_bound_ok(start[:2], goal)
        out.append((start, goal))
    return out


@pytest.mark.parametrize("yaw", [3.14, 0.5])
def test_origin_yaw_loads_samples_reachable_goals_and_sees_the_same_geometry(
    tmp_path: Path, yaw: float
) -> None:
    from mapless.sim.env import make_env

    pic = _building()
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    flat = write_map(tmp_path / "a", pic, resolution=0.05, origin=[1.0, -2.0, 0.0])
    rotated = write_map(tmp_path / "b", pic, resolution=0.05, origin=[1.0, -2.0, yaw])
    m = load_map_yaml(rotated)
    assert m.origin[2] == yaw
    layout = map_layout(m)
    assert layout.map_frame == (1.0, -2.0, yaw)
    opts = {"min_goal_distance_m": 1.0, "max_goal_distance_m": 3.0}
    env_r = make_env("map", map_yaml=str(rotated), **opts)
    env_f = make_env("map", map_yaml=str(flat), **opts)
    # same seeds, same relative geometry: the same episodes and observations
    got_r = _episodes_hold(env_r, range(6))
    got_f = _episodes_hold(env_f, range(6))
    for (s_r, g_r), (s_f, g_f) in zip(got_r, got_f, strict=True):
        assert np.array_equal(s_r, s_f) and np.array_equal(g_r, g_f)
    # a start and goal given in the map frame: the image frame rotated by yaw about the origin
    start_img, goal_img = (1.0 + 0.5, -2.0 + 1.5, 0.3), (1.0 + 3.5, -2.0 + 1.5)
    start_map = layout.to_map_frame(*start_img)
    goal_map = layout.to_map_frame(*goal_img)[:2]
    c, s = np.cos(yaw), np.sin(yaw)
    assert start_map[0] == pytest.approx(1.0 + c * 0.5 - s * 1.5)
    assert start_map[1] == pytest.approx(-2.0 + s * 0.5 + c * 1.5)
    env_r = make_env("map", map_yaml=str(rotated), start=start_map, goal=goal_map, **opts)
    env_f = make_env("map", map_yaml=str(flat), start=start_img, goal=goal_img, **opts)
    obs_r, _ = env_r.reset(seed=0)
    obs_f, _ = env_f.reset(seed=0)
    np.testing.assert_allclose(env_r.sim.ranges, env_f.sim.ranges, atol=1e-5)
    np.testing.assert_allclose(obs_r, obs_f, atol=1e-5)
    for _ in range(10):
        a = np.array([0.8, 1.0], np.float32)
        obs_r, *_ = env_r.step(a)
        obs_f, *_ = env_f.step(a)
    np.testing.assert_allclose(obs_r, obs_f, atol=1e-4)


def test_large_unknown_area_outside_the_building(tmp_path: Path) -> None:
    """A 4 x 3 m building in a 64 x 63 m image of unknown: the grid is cropped to the
    building, the geometry is the building's, and episodes happen inside it."""
    from mapless.sim.env import make_env

    frame = 600
    yaml = write_map(tmp_path, _building(frame=frame), resolution=0.05, origin=[-10.0, 5.0, 0.0])
    m = load_map_yaml(yaml)
    assert m.occupancy.shape == (60 + 2 * frame, 80 + 2 * frame)
    layout = map_layout(m)
    assert layout.free.shape[0] <= 60 and layout.free.shape[1] <= 80
    lo_x, lo_y = -10.0 + frame * 0.05, 5.0 + frame * 0.05
    assert layout.bounds[0] >= lo_x - 1e-9 and layout.bounds[2] <= lo_x + 4.0 + 1e-9
    assert layout.edges[:, [0, 2]].min() >= lo_x and layout.edges[:, [1, 3]].max() <= lo_y + 3.0
    env = make_env("map", map_yaml=str(yaml), min_goal_distance_m=1.0, max_goal_distance_m=3.0)
    for start, goal in _episodes_hold(env, range(5)):
        for x, y in (start[:2], goal):
            assert lo_x < x < lo_x + 4.0 and lo_y < y < lo_y + 3.0
    env.step(np.ones(2, np.float32))
    assert np.isfinite(env.sim.ranges).any()


def test_edges_surround_free_space_with_free_side_on_the_right() -> None:
    free = np.zeros((5, 6), dtype=bool)
    free[1:4, 1:5] = True  # a 4 x 3 free room, unknown/occupied around
    edges = grid_edges(free, (0.0, 0.0), 1.0)
    total = float(np.hypot(edges[:, 2] - edges[:, 0], edges[:, 3] - edges[:, 1]).sum())
    assert total == pytest.approx(2 * (4 + 3))
    # the free room's centre is on the right of every edge
    cx, cy = 3.0, 2.5
    ex, ey = edges[:, 2] - edges[:, 0], edges[:, 3] - edges[:, 1]
    cross = ex * (cy - edges[:, 1]) - ey * (cx - edges[:, 0])
    assert np.all(cross < 0)


def test_unknown_cells_block_the_lidar(tmp_path: Path) -> None:
    """A free corridor surrounded by unknown (205) reads its walls at the unknown border."""
    pixels = np.full((11, 40), 205, dtype=np.uint8)
    pixels[3:8, :] = 254  # free band of 5 rows (0.5 m), unknown above and below
    pixels[:, 0] = 0
    pixels[:, -1] = 0
    from mapless.sim.env import make_env

    env = make_env(
        "map",
        map_yaml=str(write_map(tmp_path, pixels)),
        start=(1.0 + 0.6, -2.0 + 0.55, 0.0),
        goal=(4.5, -1.45),
    )
    env.reset(seed=0)
    ranges = env.sim.ranges[0]
    assert ranges[90] == pytest.approx(0.25, abs=1e-5)  # up: unknown starts 0.25 m away
    assert ranges[270] == pytest.approx(0.25, abs=1e-5)


@pytest.mark.parametrize("name", sorted(MAPS))
def test_shared_maps_load(name: str) -> None:
    m = load_map_yaml(require_shared(MAPS[name]))
    layout = map_layout(m)
    assert m.traversable.any() and (m.occupancy == 100).any()
    w, h = m.size_m
    assert w > 5 and h > 5
    assert layout.edges.shape[0] > 10


@pytest.mark.parametrize("name", sorted(MAPS))
def test_shared_maps_sample_reachable_episodes(name: str) -> None:
    from mapless.sim.env import make_env

    env = make_env("map", map_yaml=str(require_shared(MAPS[name])))
    _episodes_hold(env, range(3))


def test_a_shared_map_served_with_origin_yaw_3_14_loads_and_evaluates(tmp_path: Path) -> None:
    from mapless.sim.env import make_env

    src = require_shared(MAPS["turtlebot3_world"])
    text = src.read_text()
    m0 = load_map_yaml(src)
    image = (src.parent / "map.pgm").resolve()
    lines = [ln for ln in text.splitlines() if not ln.startswith(("image", "origin"))]
    ox, oy, _ = m0.origin
    lines += [f"image: {image}", f"origin: [{ox}, {oy}, 3.14]"]
    rotated = tmp_path / "rotated.yaml"
    rotated.write_text("\n".join(lines) + "\n")
    m = load_map_yaml(rotated)
    assert m.origin[2] == 3.14 and np.array_equal(m.occupancy, m0.occupancy)
    env = make_env("map", map_yaml=str(rotated))
    _episodes_hold(env, range(3))
    for _ in range(5):
        env.step(np.ones(2, np.float32))
