"""PyTorch side of ``mapless bench latency``: eager inference timing and synthetic policies.

``mapless.bench.latency`` never imports torch (it is runtime code), so everything that
needs torch runs here, in a subprocess the benchmark starts:

* ``python -m mapless.bench.torch_latency synth --arch residual -o FILE.onnx`` writes a
  policy of the real architecture (``ActorCritic(...).policy_module()``, the graph that
  ``mapless export`` produces) with random weights and the contract metadata, so latency can
  be measured before (or without) a trained policy. Inference time of these small MLPs does
  not depend on the weights' values.
* ``python -m mapless.bench.torch_latency eager --onnx FILE.onnx [--checkpoint FILE.pt]``
  times PyTorch eager inference of the checkpoint's deterministic policy and onnxruntime
  inference of the ONNX file, alternating blocks in the same process on the same states, and
  prints one JSON object (the ratio is eager / onnxruntime). Without a checkpoint it builds a
  random model of the ONNX file's architecture, exports it and compares the two.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mapless.runtime import onnx_policy as op
from mapless.runtime.contract import ACTION_DIM, CONTRACT_VERSION, STATE_DIM, Contract
from mapless.runtime.stats import percentiles
from mapless.train.models import ActorCritic, ModelConfig

logger = logging.getLogger(__name__)

#: What synthetic policies say they are, in their metadata and in benchmark reports.
SYNTHETIC_NOTE = "synthetic: real architecture, random weights (for latency measurement only)"


#: The percentiles reported for both runtimes.
US_QUANTILES = (50.0, 90.0, 99.0, 99.9)


def _to_onnx_bytes(module: torch.nn.Module, arch: str) -> tuple[bytes, str]:
    """Serialize ``module`` with the exporter ``mapless export`` uses (fallback: TorchScript)."""
    import onnx

    try:
        from mapless.export.exporter import module_to_onnx

        model = module_to_onnx(module)
        exporter = "mapless.export.exporter.module_to_onnx (dynamo)"
    except ImportError:
        buffer = tempfile.NamedTemporaryFile(suffix=".onnx", delete=False)
        buffer.close()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                module,
                (torch.zeros(1, STATE_DIM),),
                buffer.name,
                input_names=[op.INPUT_NAME],
                output_names=[op.OUTPUT_NAME],
                dynamic_axes={op.INPUT_NAME: {0: "batch"}, op.OUTPUT_NAME: {0: "batch"}},
                opset_version=18,
                dynamo=False,
            )
        model = onnx.load(buffer.name)
        os.unlink(buffer.name)
        exporter = "torch.onnx.export (TorchScript)"
    meta = {p.key: p.value for p in model.metadata_props}
    contract = Contract()
    meta.update(
        {
            op.KEY_FORMAT: op.FORMAT,
            op.KEY_FORMAT_VERSION: op.FORMAT_VERSION,
            op.KEY_CONTRACT_VERSION: CONTRACT_VERSION,
            op.KEY_CONTRACT_FINGERPRINT: contract.fingerprint,
            op.KEY_CONTRACT: json.dumps(contract.to_dict(), sort_keys=True, separators=(",", ":")),
            op.KEY_OBS_DIM: str(STATE_DIM),
            op.KEY_ACTION_DIM: str(ACTION_DIM),
            op.KEY_EXPORTER: exporter,
            op.KEY_CHECKPOINT: SYNTHETIC_NOTE,
            op.KEY_ARCHITECTURE: json.dumps(
                {"module": type(module).__name__, "model_config": ModelConfig(arch=arch).to_dict()},
                sort_keys=True,
                separators=(",", ":"),
            ),
        }
    )
    del model.metadata_props[:]
    for key, value in sorted(meta.items()):
        prop = model.metadata_props.add()
        prop.key, prop.value = key, value
    from mapless.export.metadata import stamp_integrity

    return stamp_integrity(model), exporter


def synthetic_model(arch: str = "residual", seed: int = 0) -> ActorCritic:
    """An ActorCritic of ``arch`` with random weights and a non-trivial observation normalizer."""
    torch.manual_seed(seed)
    model = ActorCritic(ModelConfig(arch=arch))
    rng = np.random.default_rng(seed)
    with torch.no_grad():
        model.obs_normalizer.mean.copy_(torch.as_tensor(rng.uniform(0.0, 0.5, STATE_DIM)))
        model.obs_normalizer.var.copy_(torch.as_tensor(rng.uniform(0.05, 0.5, STATE_DIM)))
    return model.eval()


def write_synthetic_policy(
    path: str | os.PathLike[str], arch: str = "residual", seed: int = 0
) -> Path:
    """Write a synthetic policy ONNX of ``arch`` (see :data:`SYNTHETIC_NOTE`) to ``path``."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    data, _ = _to_onnx_bytes(synthetic_model(arch, seed).policy_module().eval(), arch)
    target.write_bytes(data)
    return target


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def eager_vs_onnx(
    onnx_path: str | os.PathLike[str],
    checkpoint: str | os.PathLike[str] | None = None,
    iterations: int = 10_000,
    warmup: int = 1_000,
    threads: int = 1,
    seed: int = 0,
) -> dict[str, Any]:
    """Time PyTorch eager and onnxruntime inference of the same policy at batch 1.

    Both run in this process on the same states with ``threads`` intra-op threads, in
    alternating blocks of 500 calls, so background noise hits both alike.
    """
    torch.set_num_threads(threads)
    torch.set_num_interop_threads(1)
    onnx_file = Path(onnx_path)
    source: dict[str, Any]
    tmpdir: tempfile.TemporaryDirectory[str] | None = None
    if checkpoint is not None and Path(checkpoint).is_file():
        from mapless.train.checkpoint import load_checkpoint

        model, _ = load_checkpoint(checkpoint)
        ckpt_sha = _sha256(Path(checkpoint))
        policy = op.OnnxPolicy(onnx_file, intra_op_threads=threads)
        same = policy.metadata.get(op.KEY_CHECKPOINT_SHA256) == ckpt_sha
        source = {
            "checkpoint": str(checkpoint),
            "onnx": str(onnx_file),
            "onnx_exported_from_this_checkpoint": same,
        }
    else:
        policy_probe = op.OnnxPolicy(onnx_file, intra_op_threads=threads)
        arch = _arch_of(policy_probe.metadata)
        model = synthetic_model(arch, seed)
        tmpdir = tempfile.TemporaryDirectory(prefix="mapless-eager-")
        onnx_file = write_synthetic_policy(Path(tmpdir.name) / f"{arch}.onnx", arch, seed)
        policy = op.OnnxPolicy(onnx_file, intra_op_threads=threads)
        source = {
            "checkpoint": None,
            "onnx": f"{SYNTHETIC_NOTE}; arch {arch} (as in {onnx_path})",
            "onnx_exported_from_this_checkpoint": True,
        }
    module = model.policy_module().eval()
    rng = np.random.default_rng(seed)
    low, high = Contract().state_bounds()
    states = rng.uniform(low, high, size=(256, STATE_DIM)).astype(np.float32)
    tensors = [torch.from_numpy(s.reshape(1, -1)) for s in states]
    torch_ns = np.empty(iterations, dtype=np.int64)
    onnx_ns = np.empty(iterations, dtype=np.int64)
    clock = time.perf_counter_ns
    max_diff = 0.0
    with torch.inference_mode():
        for i in range(warmup):
            module(tensors[i % 256])
            policy.act(states[i % 256])
        for i in range(256):
            diff = np.abs(module(tensors[i]).numpy()[0] - policy.act(states[i])).max()
            max_diff = max(max_diff, float(diff))
        block = 500
        done = 0
        while done < iterations:
            n = min(block, iterations - done)
            for j in range(done, done + n):
                x = tensors[j % 256]
                t0 = clock()
                module(x)
                torch_ns[j] = clock() - t0
            for j in range(done, done + n):
                s = states[j % 256]
                t0 = clock()
                policy.act(s)
                onnx_ns[j] = clock() - t0
            done += n
    if tmpdir is not None:
        tmpdir.cleanup()
    torch_stats = percentiles(torch_ns, US_QUANTILES, scale=1e-3)  # ns -> µs
    onnx_stats = percentiles(onnx_ns, US_QUANTILES, scale=1e-3)
    return {
        "source": source,
        "arch": _arch_of(policy.metadata) if checkpoint is None else model.arch,
        "threads": threads,
        "torch_version": str(torch.__version__),
        "torch_mode": "eager, torch.inference_mode(), batch 1, torch.set_num_threads(threads)",
        "torch_us": torch_stats,
        "onnxruntime_us": onnx_stats,
        "ratio_p50": torch_stats["p50"] / onnx_stats["p50"],
        "ratio_p99": torch_stats["p99"] / onnx_stats["p99"],
        "max_abs_action_diff": max_diff,
    }


def _arch_of(metadata: dict[str, str]) -> str:
    """The architecture recorded by ``mapless export`` (default ``residual`` when absent)."""
    raw = metadata.get(op.KEY_ARCHITECTURE)
    if raw:
        try:
            arch = json.loads(raw).get("model_config", {}).get("arch")
            if arch in ("residual", "vanilla"):
                return str(arch)
        except (json.JSONDecodeError, AttributeError):
            pass
    return "residual"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mapless.bench.torch_latency")
    sub = parser.add_subparsers(dest="cmd", required=True)
    synth = sub.add_parser("synth", help="write a synthetic (random-weight) policy ONNX")
    synth.add_argument("--arch", default="residual", choices=("residual", "vanilla"))
    synth.add_argument("--seed", type=int, default=0)
    synth.add_argument("-o", "--output", required=True)
    eager = sub.add_parser("eager", help="time PyTorch eager vs onnxruntime; prints JSON")
    eager.add_argument("--onnx", required=True)
    eager.add_argument("--checkpoint", default=None)
    eager.add_argument("--iterations", type=int, default=10_000)
    eager.add_argument("--warmup", type=int, default=1_000)
    eager.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if args.cmd == "synth":
        path = write_synthetic_policy(args.output, args.arch, args.seed)
        print(json.dumps({"path": str(path), "arch": args.arch, "note": SYNTHETIC_NOTE}))
        return 0
    result = eager_vs_onnx(args.onnx, args.checkpoint, args.iterations, args.warmup, args.threads)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
