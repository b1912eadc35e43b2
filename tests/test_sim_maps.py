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
    (tmp_path / "rot.yaml").write_text("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0.5]\n")
    with pytest.raises(SimError, match="yaw"):
        load_map_yaml(tmp_path / "rot.yaml")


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
