"""Pictures of the failed episodes of an evaluation (``mapless eval ... --failures DIR``).

Each failed episode (collision or timeout) is replayed alone in a rendering
:class:`~mapless.sim.env.NavEnv` seeded like the evaluation's episode (episode ``i`` of an
evaluation with seed ``s`` is ``reset(seed=s + i)``; the batched and the single simulator give
the same trajectory for the same seed and actions). The replay writes:

* ``<place>/ep<i>_<outcome>.png``: the layout, the path driven, the LiDAR beams and the nine
  sectors at the failure (drawn by :func:`mapless.sim.render.render_world`), with a panel of
  the sector distances, the outcome, the seed and the step count;
* ``<place>/ep<i>_<outcome>.gif`` with ``gif=True``: the whole episode;
* ``index.json``: one entry per failed episode (place, episode, seed, outcome, steps, final
  pose, goal, files; ``sectors_m``: the nine sector distances the policy saw when it chose its
  last action, ``sectors_after_m``: those after the failing step; ``category``, one of
  :data:`CATEGORIES`) and the counts per place, outcome and category.

The policy runs on single observations in the replay, the evaluation ran batches; a float
difference in the policy's arithmetic can in rare cases change an episode, so each entry also
records ``replayed_outcome`` and ``replay_matches``.
"""

from __future__ import annotations

import logging
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from mapless.sim.outcomes import Outcome
from mapless.train.errors import TrainError
from mapless.train.evaluate import Place, Policy, write_json

log = logging.getLogger(__name__)

#: Most frames one GIF keeps (longer episodes are subsampled evenly; the last frame is kept).
GIF_MAX_FRAMES = 120
PANEL_W = 220
OUTCOME_COLOR = {"collision": (200, 30, 30), "timeout": (200, 130, 0), "goal": (20, 140, 50)}


#: Failure categories (``category`` in index.json): what a user fixes differs for each.
CATEGORIES = (
    "collision_at_start",  # within EARLY_STEPS of the start: a start pose next to something
    "collision_seen_ahead",  # a sector read < NEAR_M before the last step: the policy saw it
    "collision_unseen",  # no sector that close: contact beside or behind the frontal 180°
    "timeout_near_goal",  # ended within NEAR_GOAL_M of the goal
    "timeout_stuck",  # ended farther away: trapped (dead end, goal behind a wall, oscillation)
)
EARLY_STEPS, NEAR_M, NEAR_GOAL_M = 5, 0.3, 1.0


def failure_category(
    outcome: str, steps: int, sectors_m: list[float], goal_distance_m: float
) -> str:
    """The category of one failed episode (see :data:`CATEGORIES`)."""
    if outcome == "collision":
        if steps <= EARLY_STEPS:
            return "collision_at_start"
        return "collision_seen_ahead" if min(sectors_m) < NEAR_M else "collision_unseen"
    return "timeout_near_goal" if goal_distance_m <= NEAR_GOAL_M else "timeout_stuck"


def _label(outcome: int) -> str:
    return Outcome.label_of(outcome)


def _panel(
    frame: npt.NDArray[np.uint8],
    sectors: npt.NDArray[np.float32],
    max_range_m: float,
    lines: list[str],
    outcome: str,
) -> npt.NDArray[np.uint8]:
    """``frame`` with a side panel: the outcome and the nine sector distances as bars."""
    from PIL import Image, ImageDraw

    h = frame.shape[0]
    img = Image.new("RGB", (frame.shape[1] + PANEL_W, h), (255, 255, 255))
    img.paste(Image.fromarray(frame), (0, 0))
    draw = ImageDraw.Draw(img)
    x0 = frame.shape[1] + 10
    draw.text((x0, 8), outcome.upper(), fill=OUTCOME_COLOR.get(outcome, (0, 0, 0)))
    for k, text in enumerate(lines):
        draw.text((x0, 26 + 14 * k), text, fill=(0, 0, 0))
    top = 40 + 14 * len(lines)
    draw.text((x0, top), "sectors seen at the last step", fill=(0, 0, 0))
    draw.text((x0, top + 12), "(m, left to right):", fill=(0, 0, 0))
    top += 12
    bar_h = max(8, (h - top - 30) // max(len(sectors), 1) - 4)
    width = PANEL_W - 70
    # the contract's sector 0 is the rightmost; list them left (index 8) to right (index 0)
    for row, k in enumerate(range(len(sectors) - 1, -1, -1)):
        d = float(sectors[k])
        y = top + 18 + row * (bar_h + 4)
        frac = min(max(d / max_range_m, 0.0), 1.0) if np.isfinite(d) else 1.0
        color = (200, 40, 40) if d < 0.3 else (60, 170, 90)
        draw.rectangle([x0, y, x0 + int(width * frac), y + bar_h], fill=color)
        draw.text((x0 + width + 6, y), f"{d:4.2f}", fill=(0, 0, 0))
    return np.asarray(img, dtype=np.uint8)


def replay_episode(
    policy: Policy, place: Place, seed: int, gif: bool
) -> tuple[
    dict[str, Any],
    npt.NDArray[np.uint8],
    list[tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32]]],
]:
    """Replay one episode alone; returns its facts, the final frame and (``gif``) every
    earlier frame with its sector distances."""
    from mapless.sim.env import make_env

    env = make_env(place.scenario, render_mode="rgb_array", **place.env_kwargs)
    obs, _ = env.reset(seed=seed)
    reset_hidden = getattr(policy, "reset_hidden", None)
    if reset_hidden is not None:  # a recurrent policy starts the episode from zeros
        reset_hidden()
    frames: list[tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32]]] = []
    info: dict[str, Any] = {}
    steps = 0
    seen = env.sim.sectors[0].copy()
    for steps in range(1, 100_000):  # noqa: B007 (the count is used after the loop)
        if gif:
            frame = env.render()
            assert frame is not None
            frames.append((frame, env.sim.sectors[0].copy()))
        seen = env.sim.sectors[0].copy()  # what the policy decides on
        action = np.clip(np.asarray(policy(obs[None].astype(np.float32)))[0], -1.0, 1.0)
        obs, _, terminated, truncated, info = env.step(action.astype(np.float32))
        if terminated or truncated:
            break
    else:
        raise TrainError(f"replayed episode (seed {seed}) did not finish")
    final = env.render()
    assert final is not None
    sim = env.sim
    facts = {
        "replayed_outcome": _label(int(info.get("episode_outcome", 0))),
        "steps": steps,
        "final_pose": [round(float(v), 4) for v in sim.pose[0]],
        "goal": [round(float(v), 4) for v in sim.goal[0]],
        "sectors_m": [round(float(v), 4) for v in seen],
        "sectors_after_m": [round(float(v), 4) for v in sim.sectors[0]],
        "max_range_m": float(sim.contract.max_range_m),
        "layout": sim.worlds[0].layout.name if sim.worlds[0] is not None else "",
    }
    env.close()
    return facts, final, frames


def _save_gif(frames: list[npt.NDArray[np.uint8]], path: Path) -> None:
    """An animated GIF of ``frames`` (at most :data:`GIF_MAX_FRAMES`, evenly subsampled).

    The renderer draws without anti-aliasing, so the frames hold few distinct colours: one
    shared palette replaces Pillow's adaptive per-frame quantization (about 70 ms a frame)."""
    from PIL import Image

    if len(frames) > GIF_MAX_FRAMES:
        keep = np.unique(np.linspace(0, len(frames) - 1, GIF_MAX_FRAMES).round().astype(int))
        frames = [frames[k] for k in keep]
    # one palette from the colours of the first and last frames (the renderer's colours)
    ends = np.concatenate([frames[0].reshape(-1, 3), frames[-1].reshape(-1, 3)]).astype(np.uint32)
    packed = np.unique((ends[:, 0] << 16) | (ends[:, 1] << 8) | ends[:, 2])[:256]
    colors = np.stack([(packed >> 16) & 255, (packed >> 8) & 255, packed & 255], axis=1)
    palette = Image.new("P", (1, 1))
    palette.putpalette(colors.astype(np.uint8).reshape(-1).tolist())
    images = [
        Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames
    ]
    images[0].save(path, save_all=True, append_images=images[1:], duration=200, loop=0)


def write_failures(
    policy: Policy,
    places: list[tuple[Place, list[int], int]],
    out_dir: str | Path,
    gif: bool = False,
) -> dict[str, Any]:
    """Replay and draw every failed episode; ``places`` holds (place, per-episode outcomes,
    first seed). Writes the pictures and ``index.json`` under ``out_dir``; returns the index."""
    from PIL import Image

    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    entries: list[dict[str, Any]] = []
    for place, outcomes, seed in places:
        failed = [i for i, o in enumerate(outcomes) if int(o) != Outcome.GOAL]
        if not failed:
            continue
        folder = root / _safe(place.name)
        folder.mkdir(parents=True, exist_ok=True)
        for i in failed:
            outcome = _label(outcomes[i])
            facts, final, frames = replay_episode(policy, place, seed + i, gif)
            stem = f"ep{i:04d}_{outcome}"
            lines = [
                f"{place.name}",
                f"episode {i}, seed {seed + i}",
                f"steps {facts['steps']}",
                f"replay: {facts['replayed_outcome']}",
            ]
            sectors = np.asarray(facts["sectors_m"], np.float32)
            png = folder / f"{stem}.png"
            Image.fromarray(_panel(final, sectors, facts["max_range_m"], lines, outcome)).save(png)
            entry: dict[str, Any] = {
                "place": place.name,
                "episode": i,
                "seed": seed + i,
                "outcome": outcome,
                **facts,
                "replay_matches": facts["replayed_outcome"] == outcome,
                "category": failure_category(
                    outcome,
                    facts["steps"],
                    facts["sectors_m"],
                    float(np.hypot(*np.subtract(facts["final_pose"][:2], facts["goal"]))),
                ),
                "png": str(png.relative_to(root)),
            }
            if gif:
                path = folder / f"{stem}.gif"
                max_m = facts["max_range_m"]
                images = [_panel(f, sec, max_m, lines[:3], "") for f, sec in frames]
                _save_gif([*images, _panel(final, sectors, max_m, lines, outcome)], path)
                entry["gif"] = str(path.relative_to(root))
            entries.append(entry)
        log.info("%s: drew %d failed episodes under %s", place.name, len(failed), folder)
    counts = Counter((e["place"], e["outcome"]) for e in entries)
    index = {
        "failures": entries,
        "counts": [
            {"place": p, "outcome": o, "episodes": n} for (p, o), n in sorted(counts.items())
        ],
        "replay_mismatches": sum(not e["replay_matches"] for e in entries),
    }
    write_json(index, root / "index.json")
    return index


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


__all__ = ["CATEGORIES", "failure_category", "replay_episode", "write_failures"]
