"""``mapless eval ... --ray [ADDRESS]``: evaluation episodes sharded over Ray tasks.

The local evaluation runs ``episodes`` episodes from ``seed`` in batches of
``n = min(batch, episodes)`` envs (batch ``b`` resets with seed ``seed + b·n``). Here the
batches are dealt out, whole and in order, to contiguous shards ``[start, start + count)``;
shard ``k`` runs :func:`~mapless.train.evaluate.run_episodes` on an env of the same ``n``
envs with seed ``seed + start`` in a Ray task (1 CPU). Every batch is then computed exactly as
locally (the same envs, the same policy calls on the same ``(n, 14)`` arrays: a batch of
another size may round differently in the matrix products), so the merged per-episode lists,
in episode order, are the local evaluation's and so are the figures (tested). Parallelism is
at most the number of batches: pass a smaller ``--batch`` for more shards. Each env of the
held-out evaluation (procedural split, each shared map) is sharded in turn. The policy file
and map files travel with the tasks (through Ray's object store), so worker nodes need
mapless installed but not the files.
"""

from __future__ import annotations

import logging
import math
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mapless.train.distributed.cluster import ray_session
from mapless.train.evaluate import EnvEvaluator, EvalResult, Policy, local_evaluator

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Files:
    """Files shipped to a task: name -> content; written side by side into a temp dir."""

    files: dict[str, bytes]

    @classmethod
    def read(cls, *paths: Path) -> Files:
        return cls({p.name: p.read_bytes() for p in paths})

    def write(self, directory: Path) -> None:
        for name, data in self.files.items():
            (directory / name).write_bytes(data)


def map_files(map_yaml: str | Path) -> Files:
    """A map_server YAML and the image it names."""
    import yaml

    path = Path(map_yaml)
    image = yaml.safe_load(path.read_text()).get("image", "")
    paths = [path]
    if image and not Path(image).is_absolute():
        paths.append(path.parent / image)
    return Files.read(*paths)


def shard_ranges(episodes: int, batch: int, shards: int) -> list[tuple[int, int]]:
    """Contiguous (start, count) ranges covering ``range(episodes)`` made of whole batches of
    ``batch`` episodes (the last batch may be short), at most ``shards`` of them, with batch
    counts within 1 of each other."""
    batches = math.ceil(episodes / batch)
    shards = max(1, min(shards, batches))
    base, extra = divmod(batches, shards)
    ranges, start = [], 0
    for k in range(shards):
        count = min((base + (k < extra)) * batch, episodes - start)
        ranges.append((start, count))
        start += count
    return ranges


def evaluate_shard(
    policy_file: Files,
    policy_name: str,
    env_name: str,
    kwargs: dict[str, Any],
    count: int,
    seed: int,
    num_envs: int,
    map_file: Files | None = None,
) -> tuple[list[int], list[float], list[int]]:
    """One shard (runs in a Ray task): per-episode (outcomes, returns, lengths) of ``count``
    episodes from ``seed`` in batches of ``num_envs``."""
    from mapless.runtime.contract import Contract
    from mapless.runtime.policy_loader import load_policy
    from mapless.runtime.variants import contract_variant
    from mapless.train.envs import make_vec_env
    from mapless.train.evaluate import run_episodes

    with tempfile.TemporaryDirectory(prefix="mapless-eval-") as tmp:
        policy_file.write(Path(tmp))
        # as mapless eval: the default contract with the envs' variants (docs/contract.md)
        variant = contract_variant(*(kwargs.get("clearance_cap") or (0.0, 0.0)))
        variant.update(contract_variant(history=int(kwargs.get("history", 1))))
        policy = load_policy(Path(tmp) / policy_name, Contract(**variant)).act
        if map_file is not None:
            map_file.write(Path(tmp))
            kwargs = {**kwargs, "map_yaml": str(Path(tmp) / Path(kwargs["map_yaml"]).name)}
        env = make_vec_env(env_name, num_envs, seed, **kwargs)
        try:
            episodes: tuple[list[int], list[float], list[int]] = run_episodes(
                env, policy, count, seed
            )
            return episodes
        finally:
            env.close()


def ray_evaluator(ray: Any, policy_path: str | Path, shards: int = 0) -> EnvEvaluator:
    """An :data:`~mapless.train.evaluate.EnvEvaluator` that shards over Ray tasks (default:
    one shard per batch, the batches dealt out to at most ``shards`` tasks when given)."""
    path = Path(policy_path)
    policy_ref = ray.put(Files.read(path))
    task = ray.remote(num_cpus=1, max_retries=3)(evaluate_shard)

    def run(
        name: str, kwargs: dict[str, Any], episodes: int, seed: int, batch: int, label: str
    ) -> EvalResult:
        num_envs = max(1, min(batch, episodes))  # the local evaluation's env size
        ranges = shard_ranges(episodes, num_envs, shards or episodes)
        map_ref = ray.put(map_files(kwargs["map_yaml"])) if "map_yaml" in kwargs else None
        refs = [
            task.remote(policy_ref, path.name, name, kwargs, n, seed + start, num_envs, map_ref)
            for start, n in ranges
        ]
        log.info("%s: %d episodes in %d Ray tasks", label, episodes, len(refs))
        outcomes: list[int] = []
        returns: list[float] = []
        lengths: list[int] = []
        for o, r, n in ray.get(refs):
            outcomes += o
            returns += r
            lengths += n
        return EvalResult.from_episodes(outcomes, returns, lengths, seed, label)

    return run


@contextmanager
def evaluator_for(
    policy: Policy, policy_path: str | Path, address: str | None
) -> Iterator[EnvEvaluator]:
    """The local evaluator when ``address`` is None, else a Ray session's sharded one."""
    if address is None:
        yield local_evaluator(policy)
        return
    with ray_session(address) as ray:
        yield ray_evaluator(ray, policy_path)


__all__ = ["evaluate_shard", "evaluator_for", "ray_evaluator", "shard_ranges"]
