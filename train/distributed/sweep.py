"""``mapless sweep SWEEP.toml [--ray ADDRESS]``: a hyperparameter sweep on Ray Tune.

The sweep file (an example: ``examples/sweep.toml``) has

* top-level settings: ``name``, ``out_dir``, ``samples`` (trials; each grid value is
  crossed with them), ``seed`` (of the search), ``heldout_episodes`` (held-out episodes at
  each report; 0 uses the test trial's success), ``max_failures`` (restarts of a trial
  whose process or node died);
* ``[base]``: a training config (the keys of a run's ``config.json``; ``run_dir`` is set per
  trial to ``<out_dir>/trials/<trial name>``);
* ``[space]``: dotted config keys (``"ppo.learning_rate"``, ``"model.arch"``, ``"reward"``,
  ``"sensor"``, ...) mapped to one distribution each: ``{ choice = [...] }``,
  ``{ grid = [...] }``, ``{ uniform = [lo, hi] }``, ``{ loguniform = [lo, hi] }``,
  ``{ randint = [lo, hi] }`` (hi exclusive), ``{ quniform = [lo, hi, q] }``;
* ``[scheduler]``: ``kind = "asha"`` (default) or ``"fifo"``, with ``grace_period``,
  ``reduction_factor`` and ``max_t`` counted in reports (one report per test trial, every
  ``eval_every`` PPO updates).

ASHA stops the trials whose held-out success (``heldout_success``) is in the lower part of
their rung. Each trial writes the usual run dir and checkpoints; Tune's status table is the
terminal progress. The sweep's ``out_dir`` receives ``results.csv``, ``results.md`` and
``success_vs_time.png`` (held-out success of each trial against its training time).
"""

from __future__ import annotations

import argparse
import csv
import logging
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mapless.train.config import TrainConfig
from mapless.train.distributed.cluster import add_ray_argument, ray_session
from mapless.train.distributed.trials import HELDOUT_SUCCESS, read_attempts, trial_config
from mapless.train.errors import TrainError

log = logging.getLogger(__name__)

DISTRIBUTIONS = ("choice", "grid", "uniform", "loguniform", "randint", "quniform")
RESULTS_CSV = "results.csv"
RESULTS_MD = "results.md"
FIGURE = "success_vs_time.png"


@dataclass
class SweepSpec:
    """A parsed sweep file."""

    path: Path
    name: str
    out_dir: Path
    base: dict[str, Any]
    space: dict[str, dict[str, list[Any]]]
    samples: int = 1
    seed: int = 0
    heldout_episodes: int = 0
    max_failures: int = 3
    scheduler: dict[str, Any] = field(default_factory=dict)


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and check a sweep file; errors name the file and the offending key."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except OSError as exc:
        raise TrainError(f"cannot read sweep file {p}: {exc.strerror or exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise TrainError(f"sweep file {p} is not valid TOML: {exc}") from exc
    known = {
        "name", "out_dir", "samples", "seed", "heldout_episodes", "max_failures",
        "base", "space", "scheduler",
    }  # fmt: skip
    unknown = sorted(set(data) - known)
    if unknown:
        raise TrainError(
            f"sweep file {p}: unknown keys {unknown}; expected some of {sorted(known)}"
        )
    base = dict(data.get("base", {}))
    try:
        TrainConfig.from_dict(base)
    except (TrainError, TypeError) as exc:
        raise TrainError(f"sweep file {p} [base]: {exc}") from exc
    space: dict[str, dict[str, list[Any]]] = {}
    for key, dist in dict(data.get("space", {})).items():
        if not isinstance(dist, dict) or len(dist) != 1 or next(iter(dist)) not in DISTRIBUTIONS:
            raise TrainError(
                f"sweep file {p} [space] {key!r}: expected one of "
                f"{{ {' | '.join(DISTRIBUTIONS)} = [...] }}, got {dist!r}"
            )
        _check_key(p, base, key)
        space[key] = {k: list(v) for k, v in dist.items()}
    if not space:
        raise TrainError(f"sweep file {p}: [space] is empty; name at least one setting to vary")
    scheduler = dict(data.get("scheduler", {}))
    if scheduler.get("kind", "asha") not in ("asha", "fifo"):
        raise TrainError(f"sweep file {p} [scheduler] kind: 'asha' or 'fifo', got {scheduler}")
    name = str(data.get("name", p.stem))
    return SweepSpec(
        path=p,
        name=name,
        out_dir=Path(data.get("out_dir", f"runs/sweep-{name}")),
        base=base,
        space=space,
        samples=int(data.get("samples", 1)),
        seed=int(data.get("seed", 0)),
        heldout_episodes=int(data.get("heldout_episodes", 0)),
        max_failures=int(data.get("max_failures", 3)),
        scheduler=scheduler,
    )


def _check_key(path: Path, base: dict[str, Any], key: str) -> None:
    """A dotted key must name a field of TrainConfig, ModelConfig or PPOConfig."""
    defaults = TrainConfig().to_dict()
    parts = key.split(".")
    node: Any = defaults
    for part in parts:
        if not isinstance(node, dict) or part not in node:
            raise TrainError(
                f"sweep file {path} [space] {key!r}: not a training config key (e.g. "
                "'ppo.learning_rate', 'model.arch', 'reward')"
            )
        node = node[part]
    if parts[0] in ("run_dir", "model", "ppo") and len(parts) == 1:
        raise TrainError(f"sweep file {path} [space] {key!r}: name a single setting")


def _distribution(key: str, dist: dict[str, list[Any]]) -> Any:
    from ray import tune

    kind, values = next(iter(dist.items()))
    if kind == "choice":
        return tune.choice(values)
    if kind == "grid":
        return tune.grid_search(values)
    makers: dict[str, Any] = {
        "uniform": tune.uniform,
        "loguniform": tune.loguniform,
        "randint": tune.randint,
        "quniform": tune.quniform,
    }
    try:
        return makers[kind](*values)
    except (TypeError, ValueError) as exc:
        raise TrainError(f"[space] {key!r}: bad {kind} arguments {values}: {exc}") from exc


def param_space(spec: SweepSpec) -> dict[str, Any]:
    """The Tune param space: ``[base]`` with each ``[space]`` key replaced by its distribution."""
    train = TrainConfig.from_dict(spec.base).to_dict()
    for key, dist in spec.space.items():
        *parents, leaf = key.split(".")
        node = train
        for part in parents:
            node = node[part]
        node[leaf] = _distribution(key, dist)
    runs_root = str((spec.out_dir / "trials").resolve())
    space: dict[str, Any] = trial_config(train, spec.heldout_episodes, runs_root)
    return space


def make_scheduler(spec: SweepSpec) -> Any:
    settings = dict(spec.scheduler)
    if settings.pop("kind", "asha") == "fifo":
        return None
    from ray.tune.schedulers import ASHAScheduler

    return ASHAScheduler(
        time_attr="training_iteration",
        metric=HELDOUT_SUCCESS,
        mode="max",
        max_t=int(settings.get("max_t", 100)),
        grace_period=int(settings.get("grace_period", 2)),
        reduction_factor=float(settings.get("reduction_factor", 2)),
    )


# --------------------------------------------------------------------------- results


def _lookup(config: dict[str, Any], key: str) -> Any:
    node: Any = config.get("train", config)
    for part in key.split("."):
        node = node[part]
    return node


def result_rows(spec: SweepSpec, grid: Any) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """One row per trial, and per trial its (time, held-out success) series."""
    rows: list[dict[str, Any]] = []
    series: dict[str, Any] = {}
    for result in grid:
        config = result.config
        metrics = result.metrics or {}
        run_dir = Path(metrics.get("run_dir", config["runs_root"]))
        frame = result.metrics_dataframe
        heldout: list[float] = []
        times: list[float] = []
        if frame is not None and HELDOUT_SUCCESS in frame:
            heldout = [float(v) for v in frame[HELDOUT_SUCCESS]]
            # the run's own training wall time (resumes included), not Tune's process time
            clock = "wall_time_s" if "wall_time_s" in frame else "time_total_s"
            times = [float(v) for v in frame[clock]]
        attempts = read_attempts(run_dir)
        row = {
            "trial": run_dir.name,
            **{key: _lookup(config, key) for key in spec.space},
            "reports": len(heldout),
            "heldout_success": heldout[-1] if heldout else math.nan,
            "best_heldout_success": max(heldout) if heldout else math.nan,
            "test_success": metrics.get("test_success", math.nan),
            "global_step": metrics.get("global_step", 0),
            "time_s": round(times[-1], 1) if times else math.nan,
            "status": "error" if result.error is not None else "done",
            "attempts": len(attempts),
            "node_ids": " ".join(sorted({a["node_id"][:8] for a in attempts})),
            "run_dir": str(run_dir),
        }
        rows.append(row)
        series[row["trial"]] = (times, heldout)
        log.debug("trial %s: %s", row["trial"], row)
    rows.sort(key=lambda r: (-_nan_low(r["best_heldout_success"]), r["trial"]))
    return rows, series


def _nan_low(x: Any) -> float:
    return -1.0 if x is None or (isinstance(x, float) and math.isnan(x)) else float(x)


def _cell(v: Any) -> str:
    if isinstance(v, float):
        return "—" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def write_results(spec: SweepSpec, rows: list[dict[str, Any]], series: dict[str, Any]) -> None:
    """``results.csv``, ``results.md`` and ``success_vs_time.png`` into the sweep's out_dir."""
    out = spec.out_dir
    out.mkdir(parents=True, exist_ok=True)
    columns = list(rows[0]) if rows else ["trial"]
    with (out / RESULTS_CSV).open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    shown = [c for c in columns if c != "run_dir"]
    lines = [
        f"# Sweep `{spec.name}`",
        "",
        f"From `{spec.path}`: {len(rows)} trials, metric `{HELDOUT_SUCCESS}` "
        f"({spec.heldout_episodes or 'the test trial'} episodes per report), scheduler "
        f"{spec.scheduler.get('kind', 'asha')}. Best first. Run dirs: `{out / 'trials'}`.",
        "",
        "| " + " | ".join(shown) + " |",
        "|" + "---|" * len(shown),
    ]
    lines += ["| " + " | ".join(_cell(r[c]) for c in shown) + " |" for r in rows]
    lines += ["", f"![held-out success against trial time]({FIGURE})", ""]
    (out / RESULTS_MD).write_text("\n".join(lines))
    _plot(series, out / FIGURE, spec.name)


def _plot(series: dict[str, Any], path: Path, name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    for trial, (times, success) in sorted(series.items()):
        if times:
            ax.plot(times, [s * 100 for s in success], marker="o", markersize=3, label=trial)
    ax.set_xlabel("trial training time (s)")
    ax.set_ylabel("held-out success (%)")
    ax.set_ylim(-2, 102)
    ax.set_title(f"Sweep {name}: held-out success against trial time")
    ax.grid(alpha=0.3)
    if series:
        ax.legend(loc="best", fontsize=6)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# --------------------------------------------------------------------------- CLI


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sweep", help="sweep file (TOML; example: examples/sweep.toml)")
    parser.add_argument("--out-dir", help="override the sweep file's out_dir")
    parser.add_argument("--samples", type=int, help="override the sweep file's samples")
    parser.add_argument(
        "--max-concurrent", type=int, default=0, help="trials at a time (default: as CPUs allow)"
    )
    add_ray_argument(parser, "the sweep (default: an embedded local Ray)")


def run(args: argparse.Namespace) -> int:
    spec = load_sweep(args.sweep)
    if args.out_dir:
        spec.out_dir = Path(args.out_dir)
    if args.samples:
        spec.samples = args.samples
    with ray_session(args.ray):  # first: Ray reads its environment at import
        from mapless.train.distributed.trials import run_tuner

        grid = run_tuner(
            param_space(spec),
            spec.out_dir / "tune",
            spec.name,
            num_samples=spec.samples,
            scheduler=make_scheduler(spec),
            max_concurrent=args.max_concurrent,
            max_failures=spec.max_failures,
            search_seed=spec.seed,
        )
    rows, series = result_rows(spec, grid)
    write_results(spec, rows, series)
    best = rows[0] if rows else None
    print(f"sweep {spec.name}: {len(rows)} trials; results in {spec.out_dir / RESULTS_MD}")
    if best is not None:
        print(f"best: {best['trial']} held-out success {_cell(best['best_heldout_success'])}")
    failed = [r for r in rows if r["status"] == "error"]
    if failed:
        raise TrainError(
            f"{len(failed)} of {len(rows)} trials failed ({', '.join(r['trial'] for r in failed)})"
        )
    return 0


__all__ = ["SweepSpec", "configure", "load_sweep", "param_space", "run", "write_results"]
