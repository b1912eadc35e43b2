"""``mapless bench train --profile``: where one PPO iteration's time goes.

Runs the real :class:`~mapless.train.trainer.Trainer` at the benchmark's shape (pinned to one
core, one torch thread, like the SB3 comparison) and times each phase of every iteration with
wall-clock timers wrapped around the functions the trainer calls:

* ``env_step``: the vector env's ``step`` (simulator, sensor, contract, reward);
* ``policy_rollout``: the policy and value forward passes during the rollout;
* ``rollout_other``: the rest of the rollout (buffer writes, episode bookkeeping, numpy);
* ``gae``: :func:`~mapless.train.ppo.compute_gae`;
* ``update``: :func:`~mapless.train.ppo.ppo_update` (all epochs and minibatches);
* ``logging``: the rest of the iteration (episode and metric rows, learning-rate schedule).

Optionally a cProfile of the same iterations (``--profile-top`` functions by own time). The
first iteration is a warm-up and is not counted.
"""

from __future__ import annotations

import cProfile
import io
import pstats
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

PHASES = ("env_step", "policy_rollout", "rollout_other", "gae", "update", "logging")


class PhaseTimer:
    """Accumulated wall and CPU time (``time.process_time``) per phase name.

    CPU time is the robust figure on a shared machine: other processes on the core inflate
    the wall time of a phase but not its CPU time.
    """

    def __init__(self) -> None:
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}

    def wrap(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                self.add(name, time.perf_counter() - t0, time.process_time() - c0)

        return timed

    def add(self, name: str, wall_s: float, cpu_s: float) -> None:
        self.wall[name] = self.wall.get(name, 0.0) + wall_s
        self.cpu[name] = self.cpu.get(name, 0.0) + cpu_s


def _split(totals: dict[str, float], total: float) -> dict[str, float]:
    """The phases of :data:`PHASES` from the timers' totals and the iterations' total."""
    phases = {
        "env_step": totals.get("env_step", 0.0),
        "policy_rollout": totals.get("policy_rollout", 0.0),
        "rollout_other": totals.get("rollout", 0.0)
        - totals.get("env_step", 0.0)
        - totals.get("policy_rollout", 0.0),
        "gae": totals.get("gae", 0.0),
        "update": totals.get("update", 0.0),
    }
    phases["logging"] = total - sum(phases.values())
    return phases


@contextmanager
def _patched(obj: Any, name: str, value: Any) -> Iterator[None]:
    old = getattr(obj, name)
    setattr(obj, name, value)
    try:
        yield
    finally:
        setattr(obj, name, old)


def profile_iterations(trainer: Any, updates: int, top: int = 0) -> dict[str, Any]:
    """Time ``updates`` PPO iterations of ``trainer`` phase by phase (after one warm-up)."""
    from mapless.train import ppo
    from mapless.train import trainer as trainer_module

    timer = PhaseTimer()
    in_rollout = [False]
    model = trainer.model
    sample = model.sample_action_and_value
    get_value = model.get_value

    def rollout_value(obs: Any) -> Any:
        if in_rollout[0]:
            return timer.wrap("policy_rollout", get_value)(obs)
        return get_value(obs)

    collect = trainer.collect

    def timed_collect() -> int:
        in_rollout[0] = True
        try:
            return int(timer.wrap("rollout", collect)())
        finally:
            in_rollout[0] = False

    trainer.start_segment(trainer.config.seed)
    trainer._iteration()  # warm-up: first-call costs (allocations, kernels) are not counted
    profiler = cProfile.Profile() if top else None
    with (
        _patched(trainer.env, "step", timer.wrap("env_step", trainer.env.step)),
        _patched(model, "sample_action_and_value", timer.wrap("policy_rollout", sample)),
        _patched(model, "get_value", rollout_value),
        _patched(trainer, "collect", timed_collect),
        # the trainer calls these by its own module-level names
        _patched(trainer_module, "compute_gae", timer.wrap("gae", ppo.compute_gae)),
        _patched(trainer_module, "ppo_update", timer.wrap("update", ppo.ppo_update)),
    ):
        t0, c0 = time.perf_counter(), time.process_time()
        if profiler is not None:
            profiler.enable()
        for _ in range(updates):
            trainer._iteration()
        if profiler is not None:
            profiler.disable()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    cpu_phases = _split(timer.cpu, cpu)
    wall_phases = _split(timer.wall, wall)
    batch = trainer.config.ppo.batch_size
    result = _report(updates, batch, wall, cpu, cpu_phases, wall_phases)
    if profiler is not None:
        out = io.StringIO()
        stats = pstats.Stats(profiler, stream=out)
        stats.sort_stats("tottime").print_stats(top)
        result["cprofile_tottime"] = out.getvalue().splitlines()
    return result


def profile_sb3(model: Any, updates: int, batch_size: int) -> dict[str, Any]:
    """The same split for SB3's PPO ``model`` (``learn`` for ``updates`` iterations).

    SB3's ``collect_rollouts`` is the rollout (its ``env.step_wait`` the env step, the rest is
    its policy forward and buffer); ``train`` is the update. SB3 has no separate GAE phase (it
    runs inside the rollout's end) and no logging at ``verbose=0``.
    """
    timer = PhaseTimer()
    env = model.get_env()
    with (
        _patched(env, "step_wait", timer.wrap("env_step", env.step_wait)),
        _patched(model, "collect_rollouts", timer.wrap("rollout", model.collect_rollouts)),
        _patched(model, "train", timer.wrap("update", model.train)),
    ):
        t0, c0 = time.perf_counter(), time.process_time()
        model.learn(total_timesteps=updates * batch_size)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    cpu_phases, wall_phases = _split(timer.cpu, cpu), _split(timer.wall, wall)
    # SB3's policy forward is not wrapped separately: it is in rollout_other.
    return _report(updates, batch_size, wall, cpu, cpu_phases, wall_phases)


def _report(
    updates: int,
    batch_size: int,
    wall: float,
    cpu: float,
    cpu_phases: dict[str, float],
    wall_phases: dict[str, float],
) -> dict[str, Any]:
    steps = updates * batch_size
    return {
        "updates": updates,
        "batch_size": batch_size,
        "wall_s": round(wall, 4),
        "cpu_s": round(cpu, 4),
        "env_steps_per_s": round(steps / wall, 1),
        "env_steps_per_cpu_s": round(steps / cpu, 1),
        "cpu_ms_per_iteration": {k: round(1e3 * v / updates, 3) for k, v in cpu_phases.items()},
        "wall_ms_per_iteration": {k: round(1e3 * v / updates, 3) for k, v in wall_phases.items()},
        "cpu_share": {k: round(v / cpu, 4) for k, v in cpu_phases.items()},
    }


def phase_table(profile: dict[str, Any]) -> str:
    """The phase split as a Markdown table (CPU and wall ms per iteration, CPU share)."""
    cpu, wall = profile["cpu_ms_per_iteration"], profile["wall_ms_per_iteration"]
    lines = ["| phase | CPU ms / iteration | share | wall ms |", "|---|---:|---:|---:|"]
    for name in PHASES:
        share = 100 * profile["cpu_share"][name]
        lines.append(f"| {name} | {cpu[name]:.1f} | {share:.0f} % | {wall[name]:.1f} |")
    lines.append(
        f"| **total** | **{sum(cpu.values()):.1f}** "
        f"({profile['env_steps_per_cpu_s']:,.0f} steps/CPU-s) | | {sum(wall.values()):.1f} "
        f"({profile['env_steps_per_s']:,.0f} steps/s) |"
    )
    return "\n".join(lines)


__all__ = ["PHASES", "PhaseTimer", "phase_table", "profile_iterations", "profile_sb3"]
