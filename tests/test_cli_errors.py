"""Every command, given a corrupt or foreign file, exits 2 with one line naming the file and the
problem, and leaves no partial output.

The matrix: command × input kind × corruption. Inputs are made here: small bags of each storage
kind (rosbag2 sqlite3 .db3, rosbag2 MCAP, ROS 1 .bag), the shipped ONNX policy and checkpoint,
and a small map_server map (YAML + PGM). Corruptions: truncated to half its size, 512 garbage
bytes in the middle, and a foreign file (valid data of another kind under the expected name).
Calls ``mapless.cli.main`` in-process.
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from replay_support import simple_bag_messages, typestore, write_ros1_bag, write_ros2_bag

from mapless.cli import main
from mapless.runtime.assets import example_bag, policy_onnx

REPO = Path(__file__).resolve().parent.parent
CHECKPOINT = REPO / "train" / "pretrained" / "policy.pt"
LOG_LINE = re.compile(r"^\d\d:\d\d:\d\d (DEBUG|INFO|WARNING) ")


# --------------------------------------------------------------------------- inputs


@pytest.fixture(scope="module")
def pristine(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One good file of each kind."""
    root = tmp_path_factory.mktemp("pristine")
    msgs = simple_bag_messages(typestore(), n_scans=40)
    mapdir = root / "map"
    mapdir.mkdir()
    image = np.full((60, 80), 254, dtype=np.uint8)
    image[:, :3] = image[:, -3:] = image[:3, :] = image[-3:, :] = 0
    (mapdir / "map.pgm").write_bytes(b"P5\n80 60\n255\n" + image.tobytes())
    (mapdir / "map.yaml").write_text(
        "image: map.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    return {
        "db3": write_ros2_bag(root / "bag_db3", msgs, storage="sqlite3"),
        "mcap": write_ros2_bag(root / "bag_mcap", msgs, storage="mcap"),
        "ros1": write_ros1_bag(root / "bag.bag", msgs),
        "onnx": policy_onnx(),
        "ckpt": CHECKPOINT,
        "map_yaml": mapdir / "map.yaml",
    }


def _payload(path: Path) -> Path:
    """The file of an input that holds its data (a rosbag2 folder's storage file)."""
    if path.is_dir():
        (data,) = [p for p in path.iterdir() if p.suffix in (".db3", ".mcap")]
        return data
    return path


def _truncate(target: Path) -> None:
    data = target.read_bytes()
    target.write_bytes(data[: len(data) // 2])


def _garble(target: Path) -> None:
    """512 garbage bytes in the middle; in a PGM's header (a PGM has no checksum: garbage in
    its pixels is a valid, different map)."""
    data = bytearray(target.read_bytes())
    mid = 0 if target.suffix == ".pgm" else len(data) // 2
    data[mid : mid + 512] = np.random.default_rng(0).integers(0, 256, 512, np.uint8).tobytes()
    target.write_bytes(bytes(data))


def _foreign(target: Path) -> None:
    """Another kind of valid file under this name (a PNG where a bag/model/map should be)."""
    png = b"\x89PNG\r\n\x1a\n" + b"\x00\x00\x00\rIHDR" + bytes(range(64))
    target.write_bytes(png if target.suffix != ".yaml" else b"just: [a, yaml, list]\n")


CORRUPTIONS: dict[str, Callable[[Path], None]] = {
    "truncated": _truncate,
    "garbled": _garble,
    "foreign": _foreign,
}


def corrupt_copy(pristine: dict[str, Path], kind: str, how: str, where: Path) -> tuple[Path, Path]:
    """A corrupted copy of input ``kind`` under ``where``: (path to pass, file corrupted)."""
    src = pristine["map_yaml" if kind == "map_image" else kind]
    dst = where / "input" / (src.parent.name if kind.startswith("map") else src.name)
    if kind.startswith("map"):
        shutil.copytree(src.parent, dst)
        path = dst / src.name
        target = path if kind == "map_yaml" else dst / "map.pgm"
    elif src.is_dir():
        shutil.copytree(src, dst)
        path, target = dst, _payload(dst)
    else:
        dst.parent.mkdir(parents=True)
        shutil.copy(src, dst)
        path = target = dst
    CORRUPTIONS[how](target)
    return path, target


# --------------------------------------------------------------------------- commands

BAGS = ("db3", "mcap", "ros1")
#: command name -> (input kinds it reads, argv builder(input, out) , outputs it must not leave)
COMMANDS: dict[str, tuple[tuple[str, ...], Callable[[Path, Path], list[str]]]] = {
    "contract --bag": (BAGS, lambda p, out: ["contract", "--bag", str(p)]),
    "replay bag": (
        BAGS,
        lambda p, out: ["replay", str(p), "--model", str(policy_onnx()), "--out", str(out)],
    ),
    "replay model": (
        ("onnx",),
        lambda p, out: ["replay", str(example_bag()), "--model", str(p), "--out", str(out)],
    ),
    "inspect": (("onnx",), lambda p, out: ["inspect", str(p)]),
    "eval": (
        ("onnx", "ckpt"),
        lambda p, out: ["eval", str(p), "--episodes", "2", "--batch", "2", "--out", str(out)],
    ),
    "export": (("ckpt",), lambda p, out: ["export", str(p), "-o", f"{out}.onnx"]),
    "sim --policy": (
        ("onnx", "ckpt"),
        lambda p, out: ["sim", "--policy", str(p), "--steps", "5", "--out", f"{out}.png"],
    ),
    "sim --map-yaml": (
        ("map_yaml", "map_image"),
        lambda p, out: ["sim", "--map-yaml", str(p), "--steps", "5", "--out", f"{out}.png"],
    ),
    "eval --map": (
        ("map_yaml", "map_image"),
        lambda p, out: [
            "eval",
            str(policy_onnx()),
            "--map",
            str(p),
            "--episodes",
            "2",
            "--batch",
            "2",
        ],
    ),
    "bench latency": (
        ("onnx",),
        lambda p, out: ["bench", "latency", "--quick", "--model", str(p), "--out", str(out)],
    ),
}

#: Cases not run here (issue 14). Garbled weights pass every format check; only an integrity
#: hash can refuse them (ONNX files: runtime/integrity.py; checkpoints: their tensor digest).
#: Garbage inside an MCAP chunk is refused by the chunk's CRC (the MCAP bags here carry CRCs,
#: as `ros2 bag record` writes them: runtime/replay/mcap_crc.py). ROS 1 chunks have no CRC.
PENDING = {
    ("garbled", "ros1"): (
        "ROS 1 chunks have no checksum: garbage inside a ROS 1 chunk that keeps the record "
        "structure cannot be detected"
    ),
}


def _case(cmd: str, kind: str, how: str) -> object:
    pending = PENDING.get((how, kind))
    marks = [pytest.mark.xfail(reason=pending, run=False)] if pending else []
    return pytest.param(cmd, kind, how, id=f"{cmd.replace(' ', '_')}-{kind}-{how}", marks=marks)


CASES = [
    _case(cmd, kind, how)
    for cmd, (kinds, _) in COMMANDS.items()
    for kind in kinds
    for how in CORRUPTIONS
]


@pytest.mark.timeout(120)
@pytest.mark.parametrize(("command", "kind", "how"), CASES)
def test_corrupt_input_is_one_line_exit_2_without_output(
    pristine: dict[str, Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    command: str,
    kind: str,
    how: str,
) -> None:
    path, target = corrupt_copy(pristine, kind, how, tmp_path)
    out = tmp_path / "out"
    argv = COMMANDS[command][1](path, out)
    code = main(argv)
    err = capsys.readouterr().err
    problems = [line for line in err.splitlines() if line.strip() and not LOG_LINE.match(line)]
    assert code == 2, f"exit {code}; stderr:\n{err}"
    assert "Traceback" not in err, err
    assert len(problems) == 1, f"expected one error line, got:\n{err}"
    line = problems[0]
    assert line.startswith(f"mapless {argv[0]}"), line
    assert target.name in line or path.name in line, f"does not name the file: {line}"
    leftovers = sorted(p.name for p in tmp_path.iterdir() if p.name != "input")
    assert leftovers == [], f"partial output left behind: {leftovers}"


def test_pristine_inputs_work(
    pristine: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    """The uncorrupted inputs pass, so the failures above are the corruption's."""
    for kind in BAGS:
        assert main(["contract", "--bag", str(pristine[kind])]) == 0, kind
        assert "40 scans" in capsys.readouterr().out, kind
    assert main(["inspect", str(pristine["onnx"])]) == 0
