"""The paper's sensor profile ``paper30``: 30 beams equally over the frontal 180°."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("mapless.sim.env")

from mapless.runtime.contract import N_SECTORS, check_scan_geometry
from mapless.sim.env import make_env
from mapless.sim.sensors import PAPER30, get_sensor


def test_paper30_geometry_covers_every_sector() -> None:
    s = get_sensor("paper30")
    assert s is PAPER30 and s.n_beams == 30
    assert s.angle_min_rad == pytest.approx(-math.pi / 2)
    assert s.angle_max_rad == pytest.approx(math.pi / 2)  # both ends of the 180° included
    np.testing.assert_allclose(np.diff(s.beam_angles()), math.pi / 29)
    layout = check_scan_geometry(s.angle_min_rad, s.angle_increment_rad, s.n_beams)
    counts = np.bincount(layout.sector_of_beam[layout.sector_of_beam >= 0], minlength=N_SECTORS)
    assert counts.sum() == 30 and set(counts.tolist()) <= {3, 4}, counts


def test_paper30_env_scans_30_beams_and_sees_no_closer_than_dense() -> None:
    sparse = make_env("paper", sensor="paper30")
    dense = make_env("paper", sensor="lds01_frontal")
    obs_s, _ = sparse.reset(seed=3)
    obs_d, _ = dense.reset(seed=3)
    assert sparse.sim.ranges.shape == (1, 30)
    # Same world and pose for the same seed. The sparse scan looks in fewer directions, so a
    # sector's minimum is not below the dense one (1° apart) by more than what falls between
    # two dense beams (a few mm here), and it is often above it (it misses the nearest point).
    np.testing.assert_array_equal(sparse.sim.pose, dense.sim.pose)
    assert np.all(sparse.sim.sectors[0] >= dense.sim.sectors[0] - 0.02)
    assert np.any(sparse.sim.sectors[0] > dense.sim.sectors[0] + 0.01)
    assert np.isfinite(obs_s).all() and obs_s.shape == obs_d.shape
