"""``mapless sim``: roll out a policy in the simulator and write a PNG (last frame) or GIF."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from mapless.sim.errors import SimError
from mapless.sim.outcomes import Outcome
from mapless.sim.scenarios import SCENARIOS

log = logging.getLogger(__name__)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="paper", choices=SCENARIOS)
    parser.add_argument("--map-yaml", default=None, help="map_server YAML (scenario 'map')")
    parser.add_argument(
        "--policy",
        default="heuristic",
        help="random | heuristic | CHECKPOINT.pt | POLICY.onnx (default: heuristic)",
    )
    parser.add_argument("--out", default="run.gif", help="output .gif (episode) or .png")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=300, help="maximum steps to roll out")
    parser.add_argument("--split", default="train", choices=("train", "test"))
    parser.add_argument("--layout-seed", type=int, default=None)
    parser.add_argument("--sensor", default="lds01")
    parser.add_argument("--reward", default="shaped")
    parser.add_argument("--randomization", default="off", help="off | training")
    parser.add_argument("--moving-obstacles", type=int, default=0)
    parser.add_argument("--size", type=int, default=360, help="image size in pixels")
    parser.add_argument("--frame-stride", type=int, default=2, help="keep every Nth frame")


def render_episode(
    out: str | Path,
    scenario: str = "procedural",
    policy: str = "heuristic",
    seed: int = 0,
    steps: int = 300,
    size: int = 360,
    frame_stride: int = 2,
    **config: Any,
) -> dict[str, Any]:
    """Roll out one episode and write it as a GIF (or its last frame as a PNG).

    ``policy``: random, heuristic, a checkpoint .pt or an .onnx file. ``config``: simulator
    options (:class:`~mapless.sim.config.SimConfig` fields, e.g. ``map_yaml``). Returns a
    summary: out, scenario, policy, outcome, steps, return, frames. This is what
    ``mapless sim`` runs (and what a demo can call).
    """
    from mapless.sim.env import make_env
    from mapless.sim.policies import policy_from_spec
    from mapless.sim.render import render_world

    out = Path(out)
    if out.suffix.lower() not in (".gif", ".png"):
        raise SimError(f"output must end in .gif or .png, got {str(out)!r}")
    env = make_env(scenario, render_mode="rgb_array", **config)
    act = policy_from_spec(policy, seed, contract=env.sim.contract)
    obs, info = env.reset(seed=seed)
    frames = [render_world(env.sim, 0, size=size)]
    total = 0.0
    for t in range(steps):
        action = np.asarray(act(obs), dtype=np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        if (t + 1) % max(frame_stride, 1) == 0 or terminated or truncated:
            frames.append(render_world(env.sim, 0, size=size))
        if terminated or truncated:
            break
    out.parent.mkdir(parents=True, exist_ok=True)
    write_frames(frames, out)
    return {
        "out": str(out),
        "scenario": scenario,
        "policy": policy,
        "outcome": Outcome.label_of(info["episode_outcome"]),
        "steps": int(info["episode_length"]),
        "return": round(float(total), 3),
        "frames": len(frames),
    }


def run(args: argparse.Namespace) -> int:
    config: dict[str, Any] = {
        "split": args.split,
        "sensor": args.sensor,
        "reward": args.reward,
        "randomization": args.randomization,
        "moving_obstacles": args.moving_obstacles,
    }
    if args.layout_seed is not None:
        config["layout_seed"] = args.layout_seed
    if args.scenario == "map" or args.map_yaml:
        if not args.map_yaml:
            raise SimError("--scenario map needs --map-yaml PATH")
        config["map_yaml"] = args.map_yaml
        scenario = "map"
    else:
        scenario = args.scenario
    summary = render_episode(
        args.out,
        scenario,
        args.policy,
        seed=args.seed,
        steps=args.steps,
        size=args.size,
        frame_stride=args.frame_stride,
        **config,
    )
    print(json.dumps(summary))
    return 0


def write_frames(frames: list[np.ndarray], out: Path, fps: float = 10.0) -> None:
    """A PNG of the last frame, or an optimized looping GIF of all frames."""
    from PIL import Image

    if out.suffix.lower() == ".png":
        Image.fromarray(frames[-1]).save(out)
        return
    images = [
        Image.fromarray(f).quantize(colors=32, method=Image.Quantize.MEDIANCUT) for f in frames
    ]
    images += [images[-1]] * 5  # linger on the outcome
    images[0].save(
        out,
        save_all=True,
        append_images=images[1:],
        duration=int(1000 / fps),
        loop=0,
        optimize=True,
    )
