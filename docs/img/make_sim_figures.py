"""Regenerate the simulator figures in docs/img (run from the repository root).

    .venv/bin/python docs/img/make_sim_figures.py

Needs the shared maps (mapless.runtime.data) for the map figures (skipped without them).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from mapless.runtime.data import SHARED_MAPS, existing_shared
from mapless.sim.env import make_env
from mapless.sim.policies import policy_from_spec
from mapless.sim.render import render_world

OUT = Path("docs/img")
MAPS = existing_shared(SHARED_MAPS)  # the real maps on this machine, by name
#: The shipped trained policy (mapless.train + mapless export); the heuristic if it is missing.
PRETRAINED = Path("train/pretrained/policy.onnx")
POLICY = str(PRETRAINED) if PRETRAINED.exists() else "heuristic"


def frame_after(
    scenario: str, seed: int, steps: int, size: int = 300, **config: object
) -> np.ndarray:
    env = make_env(scenario, render_mode="rgb_array", **config)
    obs, _ = env.reset(seed=seed)
    policy = policy_from_spec(POLICY)
    for _ in range(steps):
        obs, _r, term, trunc, _i = env.step(policy(obs))
        if term or trunc:
            break
    return render_world(env.sim, 0, size=size)


def scenarios_png() -> None:
    panels = [
        ("paper", frame_after("paper", 1, 25)),
        ("easy", frame_after("easy", 2, 10)),
        ("procedural (train)", frame_after("procedural", 3, 30)),
        ("procedural (test)", frame_after("procedural", 4, 30, split="test")),
    ]
    shown = (("turtlebot3_world", "turtlebot3_world", 0), ("depot", "nav2 depot", 1))
    for name, title, seed in shown:
        if name in MAPS:
            frame = frame_after("map", seed, 40, map_yaml=str(MAPS[name]))
            panels.append((f"map: {title}", frame))
    size = panels[0][1].shape[0]
    cols = 3
    rows = (len(panels) + cols - 1) // cols
    sheet = Image.new("RGB", (cols * size, rows * (size + 18)), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for k, (title, img) in enumerate(panels):
        x, y = (k % cols) * size, (k // cols) * (size + 18)
        draw.text((x + 6, y + 3), title, fill=(0, 0, 0))
        sheet.paste(Image.fromarray(img), (x, y + 18))
    sheet.save(OUT / "sim_scenarios.png", optimize=True)


def gifs() -> None:
    runs = [
        [
            "--scenario",
            "procedural",
            "--split",
            "test",
            "--seed",
            "5",
            "--out",
            str(OUT / "sim_procedural.gif"),
        ],
    ]
    maps = (("turtlebot3_world", "3", []), ("willow_garage", "7", ["--frame-stride", "3"]))
    for name, seed, extra in maps:
        if name in MAPS:
            out = str(OUT / f"sim_map_{name}.gif")
            map_args = ["--scenario", "map", "--map-yaml", str(MAPS[name]), "--seed", seed]
            runs.append([*map_args, *extra, "--out", out])
    for args in runs:
        subprocess.run(
            [
                sys.executable,
                "-m",
                "mapless.cli",
                "sim",
                "--policy",
                POLICY,
                "--size",
                "360",
                *args,
            ],
            check=True,
        )


if __name__ == "__main__":
    scenarios_png()
    gifs()
