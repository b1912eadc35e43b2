"""The controller's safety properties, checked on any input: shared by the hypothesis suite
(tests/test_fuzz_controller.py, in ``make test``) and by ``make fuzz`` (this file as a script,
10^6 cases of mutated real scans from ../shared/data/bags).

The properties (docs/reliability.md):

1. **No exception, no internal error**: every call returns; no result has fault
   ``internal_error``.
2. **Bounded command**: every command is finite, |wheel| <= max_wheel_speed, |linear_x| <=
   max_linear, |angular_z| <= max_angular, |action| <= 1.
3. **Zero while faulted**: a result whose state is not RUNNING commands exactly zero.
4. **The input rule**: a scan step whose stamp, scan fields or ranges are not finite numbers,
   or that follows an invalid goal or invalid odometry, never runs the policy; a bad stamp is
   ``stamp_invalid``, bad scan fields or ranges ``scan_invalid``, a bad watchdog time
   ``stamp_invalid``.
5. **Batch equals single**: ``on_scan_batch`` gives, value for value, what one ``on_scan`` per
   scan gives.
6. **Recovery**: after any input, a valid goal, odometry and scan make the controller run.

Run ``python tests/fuzz_controller.py --cases 1000000`` (``make fuzz``): it prints the counts
and exits 1 on any violation, printing the first ones.
"""

from __future__ import annotations

import argparse
import array
import itertools
import logging
import math
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mapless.runtime import Contract, Scan
from mapless.runtime.controller import Controller, ControllerConfig, ControllerState, Fault
from mapless.runtime.data import find_shared_data

ROBOT = Contract().robot
HUGE = 10**400  # a Python int beyond the float range
# Margins for float rounding in the limit checks (the limits are met exactly in theory).
EPS = 1e-9


class StubPolicy:
    """Deterministic and cheap: a fixed saturating map of the state (actions beyond ±1)."""

    def __init__(self, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.w = rng.normal(0.0, 2.0, size=(14, 2)).astype(np.float32)

    def act(self, state: np.ndarray) -> np.ndarray:
        return np.asarray(1.3 * np.tanh(state @ self.w), dtype=np.float32)


class Violation(AssertionError):
    """A property does not hold; the message names the property and the input."""


# --------------------------------------------------------------------------- the oracle


def is_finite_number(value: Any) -> bool:
    """The rule's notion of a valid number, written independently of the runtime."""
    if value is None or isinstance(value, str | bytes | bool | np.bool_):
        return False
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError, OverflowError):
        return False


def ranges_are_numbers(ranges: Any) -> bool:
    """True when ``ranges`` is a non-empty 1-D container of real numbers (any may be NaN/inf)."""
    if ranges is None or isinstance(ranges, str | bytes):
        return False
    if isinstance(ranges, np.ndarray):
        return ranges.ndim == 1 and ranges.size > 0 and ranges.dtype.kind in "iuf"
    try:
        values = list(ranges)
    except TypeError:
        return False
    if not values:
        return False
    for v in values:
        if v is None or isinstance(v, str | bytes | bool | np.bool_ | list | tuple):
            return False
        try:
            float(v)
        except (TypeError, ValueError, OverflowError):
            return False
    return True


def scan_is_readable(scan: Any) -> bool:
    """The scan's own fields obey the rule (geometry coverage is the controller's business)."""
    fields = ("angle_min", "angle_increment", "range_min", "range_max")
    if not all(is_finite_number(getattr(scan, f, None)) for f in fields):
        return False
    if float(scan.angle_increment) == 0.0:
        return False
    return ranges_are_numbers(getattr(scan, "ranges", None))


# --------------------------------------------------------------------------- the checks


def check_command(result: Any, where: str) -> None:
    """Properties 1-3 for one result."""
    if result.fault is Fault.INTERNAL_ERROR:
        raise Violation(f"internal error at {where}: {result.detail}")
    c = result.command
    values = np.concatenate(
        [
            np.ravel(c.action),
            np.ravel(c.wheel_mps),
            np.ravel(c.wheel_radps),
            np.ravel(c.linear_x),
            np.ravel(c.angular_z),
        ]
    )
    if not np.isfinite(values).all():
        raise Violation(f"non-finite command at {where}: {c}")
    if (
        np.abs(c.action).max() > 1.0 + EPS
        or np.abs(c.wheel_mps).max() > ROBOT.max_wheel_speed_mps + EPS
        or abs(float(c.linear_x)) > ROBOT.max_linear_mps + EPS
        or abs(float(c.angular_z)) > ROBOT.max_angular_radps + EPS
    ):
        raise Violation(f"command over the profile's limits at {where}: {c}")
    if result.state is not ControllerState.RUNNING and np.any(values):
        raise Violation(f"non-zero command while {result.state} ({result.fault}) at {where}")


@dataclass
class Tally:
    """What a fuzz run checked, for the report."""

    counts: Counter[str] = field(default_factory=Counter)
    outcomes: Counter[str] = field(default_factory=Counter)
    violations: list[str] = field(default_factory=list)

    def add(self, key: str, n: int = 1) -> None:
        self.counts[key] += n


# An event: ("scan", scan, stamp) | ("odom", x, y, yaw, stamp) | ("goal", x, y) | ("clear",)
# | ("watchdog", now)
Event = tuple[Any, ...]


def run_events(events: Sequence[Event], tally: Tally | None = None) -> Controller:
    """Properties 1-4 along one input stream; returns the controller for the recovery check."""
    ctrl = Controller(StubPolicy(), ControllerConfig())
    goal_bad = odom_bad = False
    for k, event in enumerate(events):
        kind = event[0]
        where = f"event {k} {_short(event)}"
        try:
            if kind == "goal":
                ctrl.set_goal(event[1], event[2])
                goal_bad = not (is_finite_number(event[1]) and is_finite_number(event[2]))
            elif kind == "clear":
                ctrl.clear_goal()
                goal_bad = False
            elif kind == "odom":
                ctrl.update_odom(*event[1:])
                odom_bad = not all(is_finite_number(v) for v in event[1:])
            elif kind == "watchdog":
                result = ctrl.watchdog(event[1])
                if result is not None:
                    check_command(result, where)
                    if tally:
                        tally.outcomes[f"watchdog:{result.fault.value}"] += 1
                if not is_finite_number(event[1]) and (
                    result is None or result.fault is not Fault.STAMP_INVALID
                ):
                    raise Violation(f"invalid watchdog time not stamp_invalid at {where}")
            else:
                _, scan, stamp = event
                result = ctrl.on_scan(scan, stamp)
                check_command(result, where)
                if tally:
                    tally.add("scan_steps")
                    tally.outcomes[result.fault.value or result.state.value] += 1
                running = result.state is ControllerState.RUNNING
                if not is_finite_number(stamp):
                    if result.fault is not Fault.STAMP_INVALID:
                        raise Violation(f"invalid stamp gave {result.fault!r} at {where}")
                elif not scan_is_readable(scan):
                    if result.fault is not Fault.SCAN_INVALID:
                        raise Violation(f"unreadable scan gave {result.fault!r} at {where}")
                elif running and (goal_bad or odom_bad):
                    raise Violation(f"ran after invalid goal/odometry at {where}")
        except Violation:
            raise
        except Exception as exc:
            raise Violation(f"{type(exc).__name__}: {exc} raised at {where}") from exc
        if tally:
            tally.add("events")
    return ctrl


def check_recovery(ctrl: Controller, scan: Scan, tally: Tally | None = None) -> None:
    """Property 6: valid goal, odometry and scan after anything make it run."""
    stamp = 1e6
    ctrl.set_goal(3.0, 1.0)
    ctrl.update_odom(0.0, 0.0, 0.0, stamp)
    result = ctrl.on_scan(scan, stamp)
    check_command(result, "recovery")
    if result.state is not ControllerState.RUNNING:
        raise Violation(f"no recovery: {result.state} {result.fault} {result.detail!r}")
    if tally:
        tally.add("recoveries")


def check_batch(
    ranges: np.ndarray,
    geometry: tuple[Any, Any, Any, Any],
    stamps: Sequence[Any],
    poses: np.ndarray,
    odom_stamps: Sequence[Any],
    goal: tuple[float, float] | None,
    cuts: Sequence[int] = (),
    tally: Tally | None = None,
) -> None:
    """Property 5: on_scan_batch (cut into batches at ``cuts``) equals on_scan one by one."""
    single, batched = Controller(StubPolicy()), Controller(StubPolicy())
    for ctrl in (single, batched):
        if goal is not None:
            ctrl.set_goal(*goal)
    seq = []
    for i in range(len(stamps)):
        if np.isfinite(poses[i]).all():
            single.update_odom(*poses[i].tolist(), odom_stamps[i])
        seq.append(single.on_scan(Scan(*geometry, ranges[i]), stamps[i]))
    bat = []
    for a, b in itertools.pairwise([0, *cuts, len(stamps)]):
        try:
            out = batched.on_scan_batch(
                ranges[a:b], *geometry, list(stamps[a:b]), poses[a:b], list(odom_stamps[a:b])
            )
        except Exception as exc:
            raise Violation(f"on_scan_batch raised {type(exc).__name__}: {exc}") from exc
        bat.extend(out.step(i) for i in range(len(out)))
    if len(seq) != len(bat):
        raise Violation(f"batch gave {len(bat)} results for {len(seq)} scans")
    for i, (s, b) in enumerate(zip(seq, bat, strict=True)):
        check_command(b, f"batch row {i}")
        same = (s.state, s.fault, s.detail) == (b.state, b.fault, b.detail) and all(
            np.array_equal(getattr(s.command, n), getattr(b.command, n))
            for n in ("action", "wheel_mps", "wheel_radps", "linear_x", "angular_z")
        )
        for name in ("obs", "raw_action"):
            x, y = getattr(s, name), getattr(b, name)
            same = same and (x is None) == (y is None)
            same = same and (x is None or np.array_equal(x, y))
        if not same:
            raise Violation(
                f"batch row {i} differs: {s.state} {s.fault} {s.detail!r} {s.command.action} "
                f"vs {b.state} {b.fault} {b.detail!r} {b.command.action}"
            )
    if tally:
        tally.add("batch_rows", len(seq))


def _short(event: Event) -> str:
    if event[0] != "scan":
        return repr(event)[:120]
    scan = event[1]
    fields = {
        f: getattr(scan, f, "<missing>")
        for f in ("angle_min", "angle_increment", "range_min", "range_max")
    }
    ranges = getattr(scan, "ranges", None)
    return f"scan {fields} ranges={type(ranges).__name__} stamp={event[2]!r}"[:240]


# --------------------------------------------------------------------------- mutators
# Used by make fuzz on real scans; the hypothesis suite draws the same kinds of values.

BAD_NUMBERS: list[Any] = [
    math.nan,
    math.inf,
    -math.inf,
    HUGE,
    -HUGE,
    None,
    "0.5",
    True,
    [1.0],
]
ODD_NUMBERS: list[Any] = [0.0, -0.0, 1e300, -1e300, 5e-324, 10**30, -1.0, 1e-9]
CONTAINERS: list[Callable[[np.ndarray], Any]] = [
    lambda r: r,  # numpy float32, what rosbags gives
    lambda r: r.astype(np.float64),
    lambda r: r.tolist(),
    lambda r: tuple(r.tolist()),
    lambda r: array.array("f", r.tolist()),  # what rclpy gives
    lambda r: array.array("d", r.tolist()),
    lambda r: memoryview(array.array("f", r.tolist())),
    lambda r: None,
    lambda r: [None] * r.size,
    lambda r: [*r.tolist()[:-1], HUGE],
    lambda r: [*r.tolist()[:-1], None],
    lambda r: r.reshape(1, -1),
    lambda r: r[:0],
    lambda r: np.nan_to_num(r, nan=0.0, posinf=99.0, neginf=-1.0).astype(np.int32),
    lambda r: r.astype(str).tolist(),
]
# How often the common container (numpy float32) is used: most cases mutate values.
CONTAINER_WEIGHTS = np.array([12.0] + [1.0] * (len(CONTAINERS) - 1))
CONTAINER_WEIGHTS /= CONTAINER_WEIGHTS.sum()
READINGS = np.array(
    [np.nan, np.inf, -np.inf, 0.0, -1.0, 1e-6, 1e30, 3.49, 3.5, 100.0], dtype=np.float32
)


def mutate_ranges(rng: np.random.Generator, base: np.ndarray) -> np.ndarray:
    """A real scan's ranges with some readings replaced by edge values."""
    r = base.copy()
    mode = rng.integers(6)
    if mode == 0:
        return r
    if mode == 1:  # scattered edge values
        mask = rng.random(r.size) < rng.uniform(0.0, 0.5)
        r[mask] = rng.choice(READINGS, size=int(mask.sum()))
    elif mode == 2:  # one value everywhere
        r[:] = rng.choice(READINGS)
    elif mode == 3:  # obstacles close by
        r *= np.float32(rng.uniform(0.0, 1.0))
    elif mode == 4:  # a contiguous block wiped out
        a = int(rng.integers(r.size))
        r[a : a + int(rng.integers(1, r.size))] = rng.choice(READINGS)
    else:  # noise
        r += rng.normal(0.0, 0.5, r.size).astype(np.float32)
    return r


def pick(rng: np.random.Generator, good: Any, p_bad: float, p_odd: float = 0.05) -> Any:
    """``good`` most of the time, else an invalid or an odd-but-valid number."""
    u = rng.random()
    if u < p_bad:
        return BAD_NUMBERS[int(rng.integers(len(BAD_NUMBERS)))]
    if u < p_bad + p_odd:
        return ODD_NUMBERS[int(rng.integers(len(ODD_NUMBERS)))]
    return good


@dataclass(frozen=True)
class RealScan:
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: np.ndarray


def mutated_scan(rng: np.random.Generator, base: RealScan, p_bad: float) -> Scan:
    ranges = mutate_ranges(rng, base.ranges)
    c = int(rng.choice(len(CONTAINERS), p=CONTAINER_WEIGHTS))
    return Scan(
        pick(rng, base.angle_min, p_bad / 4),
        pick(rng, base.angle_increment, p_bad / 4),
        pick(rng, base.range_min, p_bad / 4),
        pick(rng, base.range_max, p_bad / 4),
        CONTAINERS[c](ranges),
    )


def random_stream(
    rng: np.random.Generator, pool: Sequence[RealScan], n_scans: int, p_bad: float
) -> list[Event]:
    """Scans of one real recording with odometry, goal and watchdog events between them."""
    base = pool[int(rng.integers(len(pool)))]
    events: list[Event] = [("goal", float(rng.uniform(-4, 4)), float(rng.uniform(-4, 4)))]
    t = float(rng.uniform(0.0, 100.0))
    x = y = yaw = 0.0
    for _ in range(n_scans):
        t += float(rng.uniform(0.05, 0.3))
        u = rng.random()
        if u < 0.8:
            x += float(rng.normal(0, 0.05))
            y += float(rng.normal(0, 0.05))
            yaw = float(rng.uniform(-math.pi, math.pi))
            odom_t = t - float(rng.choice([0.0, 0.01, 0.6, -0.6, -1e9]))
            events.append(
                (
                    "odom",
                    pick(rng, x, p_bad / 2),
                    pick(rng, y, p_bad / 2),
                    pick(rng, yaw, p_bad / 2),
                    pick(rng, odom_t, p_bad / 2),
                )
            )
        if rng.random() < 0.03:
            events.append(("goal", pick(rng, 1.0, 0.3), pick(rng, -1.0, 0.3)))
        if rng.random() < 0.01:
            events.append(("clear",))
        if rng.random() < 0.05:
            events.append(("watchdog", pick(rng, t + float(rng.uniform(0, 1.0)), p_bad)))
        stamp: Any = t if rng.random() > 0.02 else t - float(rng.uniform(0, 5))  # backwards
        events.append(("scan", mutated_scan(rng, base, p_bad), pick(rng, stamp, p_bad / 2)))
    return events


def random_batch(rng: np.random.Generator, pool: Sequence[RealScan], n: int) -> dict[str, Any]:
    """Arguments of :func:`check_batch`: mutated scans of one recording, odd stamps and poses."""
    base = pool[int(rng.integers(len(pool)))]
    ranges = np.stack([mutate_ranges(rng, base.ranges) for _ in range(n)])
    stamps: list[Any] = np.cumsum(rng.uniform(0.05, 0.3, n)).tolist()
    poses = np.column_stack(
        [rng.normal(0.5, 0.3, n), rng.normal(0.0, 0.3, n), rng.uniform(-math.pi, math.pi, n)]
    )
    poses[rng.random(n) < 0.3] = np.nan  # no new odometry before this scan
    odom_stamps: list[Any] = (np.asarray(stamps) - rng.choice([0.0, 0.05, 0.7], n)).tolist()
    for i in range(n):
        stamps[i] = pick(rng, stamps[i], 0.02, 0.0)
        odom_stamps[i] = pick(rng, odom_stamps[i], 0.02, 0.01)
    stamps = [s if not isinstance(s, list) else math.nan for s in stamps]
    odom_stamps = [s if not isinstance(s, list) else math.nan for s in odom_stamps]
    geometry = (base.angle_min, base.angle_increment, base.range_min, base.range_max)
    if rng.random() < 0.1:
        geometry = tuple(pick(rng, g, 0.5) for g in geometry)  # type: ignore[assignment]
    cuts = sorted({int(c) for c in rng.integers(1, max(n, 2), size=int(rng.integers(0, 3)))})
    goal = None if rng.random() < 0.1 else (float(rng.uniform(-3, 3)), float(rng.uniform(-3, 3)))
    return {
        "ranges": ranges,
        "geometry": geometry,
        "stamps": stamps,
        "poses": poses,
        "odom_stamps": odom_stamps,
        "goal": goal,
        "cuts": [c for c in cuts if 0 < c < n],
    }


# --------------------------------------------------------------------------- real scans


def load_real_scans(bags_root: Path, per_bag: int = 200) -> dict[str, list[RealScan]]:
    """Up to ``per_bag`` LaserScans of each recording under ``bags_root`` (rosbags)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out: dict[str, list[RealScan]] = {}
    paths = sorted(p for p in bags_root.glob("*/*") if p.name != "LICENSE")
    for path in paths:
        kwargs: dict[str, Any] = {}
        if path.suffix != ".bag":
            kwargs["default_typestore"] = get_typestore(Stores.ROS2_HUMBLE)
        scans: list[RealScan] = []
        with AnyReader([path], **kwargs) as reader:
            conns = [c for c in reader.connections if c.msgtype == "sensor_msgs/msg/LaserScan"]
            for conn, _, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                scans.append(
                    RealScan(
                        float(msg.angle_min),
                        float(msg.angle_increment),
                        float(msg.range_min),
                        float(msg.range_max),
                        np.asarray(msg.ranges, dtype=np.float32),
                    )
                )
                if len(scans) >= per_bag:
                    break
        out[path.parent.name] = scans
    return out


def clean_scan(base: RealScan) -> Scan:
    """A scan of ``base``'s geometry that every check accepts (all readings 1 m)."""
    ranges = np.full(base.ranges.size, 1.0, dtype=np.float32)
    return Scan(base.angle_min, base.angle_increment, base.range_min, base.range_max, ranges)


# --------------------------------------------------------------------------- make fuzz


def fuzz(cases: int, seed: int, bags_root: Path, stream_len: int = 40) -> Tally:
    """Mutated real scans until ``cases`` scan cases (stream steps + batch rows) are checked."""
    from mapless.runtime import check_scan_geometry

    pools = load_real_scans(bags_root)
    pool = [s for scans in pools.values() for s in scans]
    covering = [
        s
        for s in pool
        if _covers(check_scan_geometry, s.angle_min, s.angle_increment, s.ranges.size)
    ]
    rng = np.random.default_rng(seed)
    tally = Tally()
    tally.counts.update({f"real_scans:{k}": len(v) for k, v in pools.items()})
    done = 0
    start = time.monotonic()
    next_report = 0.0
    while done < cases:
        try:
            if rng.random() < 0.75:
                events = random_stream(
                    rng, pool, stream_len, p_bad=float(rng.choice([0.0, 0.05, 0.3]))
                )
                ctrl = run_events(events, tally)
                check_recovery(ctrl, clean_scan(covering[int(rng.integers(len(covering)))]), tally)
                done += sum(1 for e in events if e[0] == "scan")
            else:
                args = random_batch(rng, pool, int(rng.integers(1, 60)))
                check_batch(**args, tally=tally)
                done += len(args["stamps"])
        except Violation as exc:
            tally.violations.append(str(exc))
            if len(tally.violations) >= 20:
                break
        now = time.monotonic() - start
        if now >= next_report:
            rate = done / now if now > 0 else 0.0
            print(
                f"  {done:>9,} / {cases:,} cases, {rate:,.0f}/s, "
                f"{len(tally.violations)} violations",
                file=sys.stderr,
                flush=True,
            )
            next_report = now + 30.0
    tally.counts["cases"] = done
    tally.counts["seconds"] = round(time.monotonic() - start)
    return tally


def _covers(check: Callable[..., Any], angle_min: float, inc: float, n: int) -> bool:
    from mapless.runtime import MaplessRuntimeError

    try:
        check(angle_min, inc, n)
    except MaplessRuntimeError:
        return False
    return True


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", type=int, default=1_000_000)
    parser.add_argument("--seed", type=int, default=0)
    shared = find_shared_data()  # $MAPLESS_SHARED_DATA, then the checkout's ../shared/data
    parser.add_argument(
        "--bags", type=Path, default=shared / "bags" if shared else Path("../shared/data/bags")
    )
    args = parser.parse_args(argv)
    # The controller logs every refused input; a million of them would swamp the report.
    logging.disable(logging.CRITICAL)
    if not args.bags.is_dir():
        print(f"fuzz: no recordings at {args.bags} (set --bags)", file=sys.stderr)
        return 2
    tally = fuzz(args.cases, args.seed, args.bags)
    print(
        f"fuzz: {tally.counts['cases']:,} cases in {tally.counts['seconds']} s (seed {args.seed})"
    )
    for key in sorted(tally.counts):
        print(f"  {key}: {tally.counts[key]:,}")
    print(
        "  scan-step outcomes: "
        + ", ".join(f"{k}={v:,}" for k, v in sorted(tally.outcomes.items()))
    )
    print(f"  violations: {len(tally.violations)}")
    for v in tally.violations:
        print(f"    {v}")
    return 1 if tally.violations else 0


if __name__ == "__main__":
    sys.exit(main())
