"""Golden fixtures for the scan → sectors contract, with expected values worked out by hand.

Every fixture is described in degrees: beam i of a scan that starts at ``first_deg`` with step
``step_deg`` has bearing ``first_deg + i * step_deg`` (plus the mount yaw), and sector k covers
[−90 + 20k, −70 + 20k) degrees, sector 8 also +90. Unlisted beams read NaN (invalid), so a
sector whose listed beams are all outside it is blind. The expected tables below were computed
by hand from those two rules, not by calling the code under test.
"""

from __future__ import annotations

import array
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from mapless.runtime import (
    MaplessRuntimeError,
    Scan,
    SectorSpec,
    check_scan_geometry,
    compute_sectors,
    compute_sectors_batch,
    scan_to_sectors,
)
from mapless.runtime.contract import finite_float, sector_layout, sectors_from_ranges

NAN = float("nan")
INF = float("inf")
MAX_RANGE = 3.5


def f32(x: float) -> float:
    """What a value looks like after a trip through a float32 LaserScan field."""
    return float(np.float32(x))


def make_scan(
    first_deg: float,
    step_deg: float,
    n: int,
    readings: dict[int, float],
    *,
    fill: float = NAN,
    range_min: float = 0.02,
    range_max: float = 10.0,
    as_float32: bool = False,
) -> Scan:
    ranges = [fill] * n
    for i, r in readings.items():
        ranges[i] = r
    angle_min, step = math.radians(first_deg), math.radians(step_deg)
    if as_float32:  # what rclpy / rosbags hand us: float32 message fields
        angle_min, step = f32(angle_min), f32(step)
    return Scan(angle_min, step, range_min, range_max, np.asarray(ranges, dtype=np.float32))


def expect(values: list[float | None]) -> tuple[np.ndarray, np.ndarray]:
    """Expected (distances, blind) from a per-sector list; None = blind (reads max range)."""
    dist = np.array([MAX_RANGE if v is None else v for v in values], dtype=np.float32)
    blind = np.array([v is None for v in values])
    return dist, blind


@dataclass(frozen=True)
class Golden:
    first_deg: float
    step_deg: float
    n: int
    readings: dict[int, float]
    expected: list[float | None]
    mount_yaw_deg: float = 0.0


GOLDENS = {
    # TurtleBot3 LDS: 360 beams, 0..2π, beam i at i°. Rear beams wrap to negative bearings.
    "tb3_360_0_to_2pi": Golden(
        0.0,
        1.0,
        360,
        {
            0: 1.0,  # 0° -> s4 [-10, 10)
            10: 0.5,  # 10° exactly on the s4/s5 boundary -> upper sector s5
            29: 2.1,  # 29° -> s5 (0.5 is smaller)
            30: 2.0,  # 30° boundary -> s6
            90: 0.7,  # +90° -> s8 (closed end)
            91: 0.05,  # 91° outside the frontal field
            180: 0.1,  # behind
            269: 0.06,  # -91° outside
            270: 0.8,  # -90° -> s0
            349: 1.6,  # -11° -> s3
            350: 1.5,  # -10° boundary -> s4 (1.0 is smaller)
        },
        [0.8, None, None, 1.6, 1.0, 0.5, 2.0, None, 0.7],
    ),
    # Neato: 361 beams, -π..π at 1°: beam i at -180 + i°; both ends are behind the robot.
    "neato_361_pi_to_pi": Golden(
        -180.0,
        1.0,
        361,
        {
            0: 0.3,  # -180° behind
            90: 0.9,  # -90° -> s0
            109: 1.3,  # -71° -> s0 (0.9 smaller)
            110: 1.2,  # -70° boundary -> s1
            180: 1.1,  # 0° -> s4
            249: 2.6,  # 69° -> s7
            250: 2.5,  # 70° boundary -> s8 (0.4 smaller)
            270: 0.4,  # +90° -> s8
            360: 0.2,  # +180° behind
        },
        [0.9, 1.2, None, None, 1.1, None, None, 2.6, 0.4],
    ),
    # Clockwise scanner: 360 beams starting at +180° with step -1°: beam i at 180 - i°.
    "clockwise_360": Golden(
        180.0,
        -1.0,
        360,
        {
            0: 0.1,  # 180° behind
            90: 0.6,  # 90° -> s8
            100: 2.2,  # 80° -> s8 (0.6 smaller)
            111: 2.4,  # 69° -> s7
            170: 1.9,  # 10° boundary -> s5
            180: 1.4,  # 0° -> s4
            190: 1.0,  # -10° boundary -> s4 (1.0 smaller)
            270: 0.7,  # -90° -> s0
            359: 0.1,  # -179° behind
        },
        [0.7, None, None, None, 1.0, 1.9, None, 2.4, 0.6],
    ),
    # Hokuyo: 512 beams over 180°, step 360/1024° = 0.3515625°: beam i at -90 + 0.3515625 i.
    # Sector of beam i = floor(0.3515625 i / 20): beam 56 -> 19.69° (s0), 57 -> 20.04° (s1),
    # 455 -> 159.96° (s7), 456 -> 160.31° (s8), 511 -> 179.65° (s8).
    "hokuyo_512_180deg": Golden(
        -90.0,
        360.0 / 1024.0,
        512,
        {0: 0.25, 56: 0.3, 57: 0.35, 256: 1.0, 455: 0.45, 456: 0.5, 511: 0.55},
        [0.25, 0.35, None, None, 1.0, None, None, 0.45, 0.5],
    ),
    # 726 beams over 242°, step 1/3°, from -121°: beam i at -121 + i/3.
    "wide_726_242deg": Golden(
        -121.0,
        1.0 / 3.0,
        726,
        {
            0: 0.05,  # -121° outside
            92: 0.1,  # -90.33° outside
            93: 0.2,  # -90° -> s0
            363: 1.0,  # 0° -> s4
            572: 0.65,  # 69.67° -> s7
            573: 0.7,  # 70° boundary -> s8
            633: 0.6,  # 90° -> s8
            634: 0.05,  # 90.33° outside
            725: 0.05,  # 120.67° outside
        },
        [0.2, None, None, None, 1.0, None, None, 0.65, 0.6],
    ),
    # Lopsided 255° field: -75°..+180° at 0.5° (511 beams): beam i at -75 + i/2.
    "lopsided_255deg": Golden(
        -75.0,
        0.5,
        511,
        {
            0: 0.3,  # -75° -> s0
            9: 0.35,  # -70.5° -> s0
            10: 0.4,  # -70° boundary -> s1
            330: 0.9,  # 90° -> s8
            331: 0.01,  # 90.5° outside
            510: 0.03,  # 180° wraps to -180°: outside
        },
        [0.3, 0.4, None, None, None, None, None, None, 0.9],
    ),
    # LiDAR mounted backwards (mount yaw 180°) on the TB3 scan: base bearing = i° + 180°.
    "tb3_360_mounted_backwards": Golden(
        0.0,
        1.0,
        360,
        {
            0: 0.2,  # lidar 0° -> base 180°: behind
            90: 0.8,  # lidar 90° -> base 270° = -90° -> s0
            180: 1.0,  # lidar 180° -> base 0° -> s4
            190: 1.7,  # lidar 190° -> base 10° -> s5
            270: 0.7,  # lidar 270° -> base 90° -> s8
        },
        [0.8, None, None, None, 1.0, 1.7, None, None, 0.7],
        mount_yaw_deg=180.0,
    ),
}


def _golden_scan(g: Golden, as_float32: bool) -> tuple[Scan, SectorSpec]:
    scan = make_scan(g.first_deg, g.step_deg, g.n, g.readings, as_float32=as_float32)
    return scan, SectorSpec(MAX_RANGE, math.radians(g.mount_yaw_deg))


@pytest.mark.parametrize("as_float32", [False, True], ids=["float64_angles", "float32_angles"])
@pytest.mark.parametrize("name", sorted(GOLDENS))
def test_golden_geometry(name: str, as_float32: bool) -> None:
    g = GOLDENS[name]
    scan, spec = _golden_scan(g, as_float32)
    dist, blind = expect(g.expected)
    result = compute_sectors(scan, spec)
    np.testing.assert_array_equal(result.distances, dist)
    np.testing.assert_array_equal(result.blind, blind)
    assert result.fault is False
    assert result.distances.dtype == np.float32 and result.distances.shape == (9,)


@pytest.mark.parametrize("name", sorted(GOLDENS))
def test_golden_batch_matches_single(name: str) -> None:
    g = GOLDENS[name]
    scan, spec = _golden_scan(g, False)
    ranges = np.stack([scan.ranges, np.full(g.n, np.inf, dtype=np.float32)])
    batch = compute_sectors_batch(
        ranges, scan.angle_min, scan.angle_increment, scan.range_min, scan.range_max, spec
    )
    dist, blind = expect(g.expected)
    np.testing.assert_array_equal(batch.distances[0], dist)
    np.testing.assert_array_equal(batch.blind[0], blind)
    # The all-+inf row: every covered sector sees "no return" = max range, none blind here
    # because each of these geometries covers all 9 sectors.
    np.testing.assert_array_equal(batch.distances[1], np.full(9, MAX_RANGE, np.float32))
    assert not batch.blind[1].any()
    assert batch.fault.tolist() == [False, False]


def test_reversed_clockwise_scan_equals_counter_clockwise() -> None:
    """The TB3 scan re-ordered as a clockwise scan from 359° down gives the same sectors."""
    g = GOLDENS["tb3_360_0_to_2pi"]
    ccw = make_scan(0.0, 1.0, 360, g.readings)
    cw = make_scan(359.0, -1.0, 360, {359 - i: r for i, r in g.readings.items()})
    np.testing.assert_array_equal(scan_to_sectors(ccw), scan_to_sectors(cw))
    np.testing.assert_array_equal(scan_to_sectors(ccw), expect(g.expected)[0])


# ----------------------------------------------------------------------------- readings

# One beam at the centre of each sector (-80°, -60°, ..., +80°).
READINGS_CASES = {
    "tb3_limits": (
        0.12,
        3.5,
        [INF, 1.0, -INF, NAN, 0.0, 0.05, 3.6, -1.0, 0.12],
        # +inf = no return -> max range; -inf = too close -> range_min; NaN, 0.0, below
        # range_min, above range_max and negatives are invalid -> blind; range_min inclusive.
        [3.5, 1.0, f32(0.12), None, None, None, None, None, f32(0.12)],
    ),
    "long_range_sensor": (
        0.02,
        10.0,
        [4.2, 3.5, 10.0, 10.5, 0.02, 1e-3, -INF, INF, -0.5],
        # 4.2 and 10.0 (= range_max, inclusive) are capped to max_range 3.5; 10.5 > range_max.
        [3.5, 3.5, 3.5, None, f32(0.02), None, f32(0.02), 3.5, None],
    ),
    "range_max_below_max_range": (
        0.1,
        3.0,
        [3.2, 3.0, 2.9, INF, NAN, NAN, NAN, NAN, -INF],
        [None, 3.0, 2.9, 3.5, None, None, None, None, f32(0.1)],
    ),
}


@pytest.mark.parametrize("name", sorted(READINGS_CASES))
def test_golden_readings(name: str) -> None:
    range_min, range_max, readings, expected = READINGS_CASES[name]
    scan = make_scan(
        -80.0,
        20.0,
        9,
        dict(enumerate(readings)),
        range_min=range_min,
        range_max=range_max,
    )
    dist, blind = expect(expected)
    result = compute_sectors(scan, SectorSpec(MAX_RANGE))
    np.testing.assert_array_equal(result.distances, dist)
    np.testing.assert_array_equal(result.blind, blind)


def test_neg_inf_with_range_min_above_max_range_is_capped() -> None:
    scan = make_scan(-80.0, 20.0, 9, {4: -INF}, range_min=5.0, range_max=10.0)
    result = compute_sectors(scan, SectorSpec(MAX_RANGE))
    assert result.distances[4] == np.float32(3.5) and not result.blind[4]


def test_negative_range_min_never_gives_negative_distances() -> None:
    """A driver reporting range_min < 0 must not make negative readings valid."""
    scan = make_scan(-80.0, 20.0, 9, {0: -0.5, 1: -INF, 2: 0.4}, range_min=-1.0)
    result = compute_sectors(scan)
    assert result.blind[0] and result.distances[0] == np.float32(3.5)
    assert result.distances[1] == 0.0 and not result.blind[1]
    assert result.distances[2] == np.float32(0.4)
    assert (result.distances >= 0).all()


def test_huge_float64_reading_is_invalid_not_no_return() -> None:
    """1e39 does not fit float32; it is an out-of-range reading, not +inf ("no return")."""
    scan = Scan(math.radians(-80), math.radians(20), 0.02, 10.0, [1e39] + [NAN] * 8)
    result = compute_sectors(scan)
    assert result.blind.all() and result.fault


# ----------------------------------------------------------------------------- boundaries


@pytest.mark.parametrize("as_float32", [False, True], ids=["float64_angles", "float32_angles"])
def test_beams_exactly_on_every_boundary_go_to_the_upper_sector(as_float32: bool) -> None:
    """10 beams at -90°, -70°, ..., +90°: beam k -> sector k, and +90° -> sector 8."""
    readings = {k: round(1.0 - 0.1 * k, 2) for k in range(10)}  # 1.0, 0.9, ..., 0.1
    scan = make_scan(-90.0, 20.0, 10, readings, as_float32=as_float32)
    # If boundary beams went to the lower sector, beam 0 would drop out and each value would
    # shift one sector right; with upper-sector assignment sector k holds beam k.
    dist, blind = expect([1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.1])
    result = compute_sectors(scan)
    np.testing.assert_array_equal(result.distances, dist)
    np.testing.assert_array_equal(result.blind, blind)


def test_plus_half_pi_alone_is_sector_8() -> None:
    scan = Scan(math.pi / 2, 0.1, 0.0, 10.0, [0.5])
    result = compute_sectors(scan)
    assert result.distances[8] == np.float32(0.5)
    assert result.blind.tolist() == [True] * 8 + [False]


@pytest.mark.parametrize(
    ("bearing_deg", "sector"),
    [(-90.06, None), (-70.06, 0), (-69.94, 1), (-0.06, 4), (9.94, 4), (10.06, 5), (90.06, None)],
)
def test_beam_just_off_a_boundary(bearing_deg: float, sector: int | None) -> None:
    """0.06° (1e-3 rad) off a boundary is far outside the float32 tolerance: no snapping."""
    scan = Scan(math.radians(bearing_deg), 0.1, 0.0, 10.0, [0.5])
    blind = compute_sectors(scan).blind
    expected = [True] * 9
    if sector is not None:
        expected[sector] = False
    assert blind.tolist() == expected


# ----------------------------------------------------------------------------- input types

RANGE_TYPES: dict[str, Any] = {
    "list": list,
    "tuple": tuple,
    "array_f": lambda xs: array.array("f", xs),  # what rclpy gives
    "array_d": lambda xs: array.array("d", xs),
    "numpy_f32": lambda xs: np.asarray(xs, dtype=np.float32),  # what rosbags gives
    "numpy_f64": lambda xs: np.asarray(xs, dtype=np.float64),
}


@pytest.mark.parametrize("kind", sorted(RANGE_TYPES))
def test_ranges_container_types(kind: str) -> None:
    g = GOLDENS["tb3_360_0_to_2pi"]
    base = make_scan(0.0, 1.0, 360, g.readings)
    ranges = RANGE_TYPES[kind]([float(x) for x in base.ranges])
    scan = Scan(base.angle_min, base.angle_increment, base.range_min, base.range_max, ranges)
    dist, blind = expect(g.expected)
    result = compute_sectors(scan)
    np.testing.assert_array_equal(result.distances, dist)
    np.testing.assert_array_equal(result.blind, blind)


def test_any_object_with_laserscan_fields_works() -> None:
    class Msg:  # e.g. a rclpy or rosbags message: only the fields matter
        angle_min = math.radians(-80)
        angle_increment = math.radians(20)
        range_min = 0.1
        range_max = 5.0
        ranges = array.array("f", [1.0] * 9)
        angle_max = 123.0  # not trusted: the beam count comes from len(ranges)

    np.testing.assert_array_equal(scan_to_sectors(Msg()), np.ones(9, np.float32))


# ----------------------------------------------------------------------------- blind / fault


def test_fault_when_no_valid_frontal_beam() -> None:
    """Valid beams only behind the robot, NaN / 0.0 in front: every sector blind, fault."""
    readings = {i: 1.0 for i in range(91, 270)}  # all rear beams valid
    readings.update({0: 0.0, 45: NAN, 300: 0.01})
    scan = make_scan(0.0, 1.0, 360, readings, fill=NAN)
    result = compute_sectors(scan)
    assert result.fault is True
    assert result.blind.all()
    np.testing.assert_array_equal(result.distances, np.full(9, MAX_RANGE, np.float32))


def test_one_valid_beam_is_not_a_fault() -> None:
    scan = make_scan(0.0, 1.0, 360, {45: INF}, fill=NAN)
    result = compute_sectors(scan)
    assert result.fault is False
    assert result.blind.tolist() == [True] * 6 + [False] + [True] * 2  # 45° -> s6


def test_sectors_without_beams_are_blind() -> None:
    """180° lopsided field -45°..+135°: sectors 0 and 1 have no beam at all."""
    scan = make_scan(-45.0, 1.0, 181, {}, fill=1.0)
    result = compute_sectors(scan)
    dist, blind = expect([None, None, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    np.testing.assert_array_equal(result.distances, dist)
    np.testing.assert_array_equal(result.blind, blind)
    assert result.fault is False


def test_batch_fault_per_row() -> None:
    ranges = np.full((3, 9), np.nan, dtype=np.float32)
    ranges[1, 4] = 2.0
    ranges[2] = np.inf
    out = compute_sectors_batch(ranges, math.radians(-80), math.radians(20), 0.1, 5.0)
    assert out.fault.tolist() == [True, False, False]
    assert out.blind.sum(axis=1).tolist() == [9, 8, 0]
    assert out.distances[1, 4] == np.float32(2.0)


# ----------------------------------------------------------------------------- geometry check


def test_check_scan_geometry_accepts_full_coverage() -> None:
    for g in GOLDENS.values():
        spec = SectorSpec(MAX_RANGE, math.radians(g.mount_yaw_deg))
        layout = check_scan_geometry(math.radians(g.first_deg), math.radians(g.step_deg), g.n, spec)
        assert layout.uncovered == []


@pytest.mark.parametrize(
    ("first_deg", "step_deg", "n", "yaw_deg", "uncovered"),
    [
        (-45.0, 1.0, 181, 0.0, [0, 1]),  # 180° lopsided to the left
        (-90.0, 60.0, 4, 0.0, [1, 2, 4, 5, 7]),  # sparse: -90, -30, 30, 90
        (-90.0, 1.0, 181, -90.0, [5, 6, 7, 8]),  # 180° scanner mounted looking right
        (100.0, 1.0, 100, 0.0, list(range(9))),  # looks backwards only
    ],
)
def test_check_scan_geometry_names_uncovered_sectors(
    first_deg: float, step_deg: float, n: int, yaw_deg: float, uncovered: list[int]
) -> None:
    spec = SectorSpec(MAX_RANGE, math.radians(yaw_deg))
    with pytest.raises(MaplessRuntimeError) as info:
        check_scan_geometry(math.radians(first_deg), math.radians(step_deg), n, spec)
    message = str(info.value)
    for k in range(9):
        assert (f"sector {k} [" in message) == (k in uncovered), (k, message)
    assert "frontal 180" in message and f"{n} beams" in message


def test_check_scan_geometry_message_gives_bearing_ranges() -> None:
    with pytest.raises(MaplessRuntimeError, match=r"sector 0 \[-90°, -70°\)"):
        check_scan_geometry(math.radians(-45.0), math.radians(1.0), 181)


# ----------------------------------------------------------------------------- errors


class _Missing:
    def __init__(self, **fields: Any) -> None:
        self.__dict__.update(fields)


_GOOD = {
    "angle_min": -1.5,
    "angle_increment": 0.1,
    "range_min": 0.1,
    "range_max": 5.0,
    "ranges": [1.0] * 31,
}


def _with(**changes: Any) -> _Missing:
    return _Missing(**{**_GOOD, **changes})


def _without(name: str) -> _Missing:
    return _Missing(**{k: v for k, v in _GOOD.items() if k != name})


@pytest.mark.parametrize(
    ("scan", "pattern"),
    [
        (_with(ranges=[]), r"no beams.*'ranges'.*got 0"),
        (_with(ranges=np.zeros(0, np.float32)), r"no beams"),
        (_with(ranges=array.array("f")), r"no beams"),
        (_with(angle_increment=0.0), r"angle_increment.*non-zero.*0\.0"),
        (_with(angle_increment=NAN), r"angle_increment.*nan"),
        (_with(angle_increment=INF), r"angle_increment.*inf"),
        (_with(angle_min=NAN), r"angle_min.*finite.*nan"),
        (_with(angle_min="0.5"), r"angle_min.*number.*str"),
        (_with(angle_increment=None), r"angle_increment.*number.*NoneType"),
        (_with(range_min=NAN), r"range_min/range_max"),
        # Issue 14 defect 1: range_min=+inf read as 0, so the policy drove on every reading.
        (_with(range_min=INF), r"range_min/range_max.*finite.*inf"),
        (_with(range_min=-INF), r"range_min/range_max.*finite.*-inf"),
        (_with(range_max=INF), r"range_min/range_max.*finite.*inf"),
        # defect 3: Python ints beyond the float range raised OverflowError
        (_with(range_max=10**400), r"range_max.*too large"),
        (_with(angle_min=-(10**400)), r"angle_min.*too large"),
        (_with(ranges=[10**400] * 31), r"'ranges'.*too large"),
        # defect 4: None readings became NaN ("no valid frontal beam" instead of invalid)
        (_with(ranges=[None] * 31), r"'ranges'.*NoneType"),
        (_with(ranges=[1.0] * 30 + [None]), r"'ranges'.*NoneType"),
        (_with(ranges=["1.0"] * 31), r"'ranges'.*dtype"),
        (_with(ranges=np.ones(31, dtype=np.bool_)), r"'ranges'.*dtype bool"),
        (_with(ranges=np.ones(31, dtype=np.complex128)), r"'ranges'.*dtype complex"),
        (_with(range_max=[1.0]), r"range_max.*number.*list"),
        (_with(ranges="1.0 2.0"), r"'ranges'.*sequence of numbers.*str"),
        (_with(ranges=["a", "b"]), r"'ranges'.*does not convert"),
        (_with(ranges=[[1.0, 2.0]]), r"'ranges'.*one-dimensional.*\(1, 2\)"),
        (_with(ranges=None), r"'ranges'.*one-dimensional"),
        (_with(ranges=3.0), r"'ranges'.*one-dimensional"),
        (_without("angle_min"), r"field 'angle_min'"),
        (_without("angle_increment"), r"field 'angle_increment'"),
        (_without("range_min"), r"field 'range_min'"),
        (_without("range_max"), r"field 'range_max'"),
        (_without("ranges"), r"field 'ranges'"),
        (None, r"LaserScan-like.*NoneType"),
        ({"angle_min": 0.0}, r"LaserScan-like.*dict"),
    ],
)
def test_bad_scans_raise_named_errors(scan: Any, pattern: str) -> None:
    with pytest.raises(MaplessRuntimeError, match=pattern):
        compute_sectors(scan)
    with pytest.raises(MaplessRuntimeError):
        scan_to_sectors(scan)


def test_batch_errors() -> None:
    with pytest.raises(MaplessRuntimeError, match=r"\(N, beams\)"):
        compute_sectors_batch(np.ones(9), 0.0, 0.1, 0.1, 5.0)
    with pytest.raises(MaplessRuntimeError, match="no beams"):
        compute_sectors_batch(np.ones((2, 0)), 0.0, 0.1, 0.1, 5.0)
    with pytest.raises(MaplessRuntimeError, match="angle_increment"):
        compute_sectors_batch(np.ones((2, 9)), 0.0, 0.0, 0.1, 5.0)


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"max_range_m": 0.0}, "max_range_m"),
        ({"max_range_m": NAN}, "max_range_m"),
        ({"max_range_m": -1.0}, "max_range_m"),
        ({"mount_yaw_rad": INF}, "mount_yaw_rad"),
    ],
)
def test_bad_spec(kwargs: dict[str, float], pattern: str) -> None:
    with pytest.raises(MaplessRuntimeError, match=pattern):
        SectorSpec(**kwargs)


def test_geometry_check_rejects_empty_and_zero_step() -> None:
    with pytest.raises(MaplessRuntimeError, match="no beams"):
        check_scan_geometry(0.0, 0.1, 0)
    with pytest.raises(MaplessRuntimeError, match="angle_increment"):
        check_scan_geometry(0.0, NAN, 360)


def test_range_min_plus_inf_leaves_no_finite_reading_valid() -> None:
    """The reading rules with range_min=+inf (reached only through sectors_from_ranges, since
    compute_sectors refuses the scan): every finite reading is invalid, -inf reads max_range."""
    layout = sector_layout(math.radians(-80), math.radians(20), 9)
    ranges = np.array([1.0, 2.0, -INF, 3.0, 0.5, 1.0, 1.0, 1.0, 1.0], dtype=np.float32)
    result = sectors_from_ranges(ranges, layout, INF, 5.0, MAX_RANGE)
    assert result.blind.tolist() == [True, True, False] + [True] * 6
    assert result.distances[2] == np.float32(MAX_RANGE)
    both = sectors_from_ranges(np.stack([ranges, ranges]), layout, INF, 5.0, MAX_RANGE)
    np.testing.assert_array_equal(both.blind[1], result.blind)


@pytest.mark.parametrize("value", [NAN, INF, -INF, 10**400, "1.0", None, True, [1.0]])
def test_finite_float_refuses_with_the_name(value: Any) -> None:
    with pytest.raises(MaplessRuntimeError, match="goal x must be a finite number"):
        finite_float(value, "goal x")


def test_finite_float_accepts_numbers() -> None:
    assert finite_float(3, "x") == 3.0 and finite_float(np.float32(0.5), "x") == 0.5
    assert finite_float(10**300, "x") == 1e300
