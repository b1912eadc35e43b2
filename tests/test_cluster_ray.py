"""The Ray paths against a real 2-node Ray cluster on localhost (see tests/cluster_support.py).

One cluster for the whole module (head + worker, 1 CPU each, token auth). Each test drives
it with real ``mapless`` commands and compares with the local path on the same machine.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.cluster_support import MAPLESS, LocalCluster, require_ray, start_cluster

REPO = Path(__file__).resolve().parent.parent
SHARED_MAP = REPO.parent / "shared" / "data" / "maps" / "turtlebot3_world" / "map.yaml"
TOY = [
    "--scenario", "toy", "--eval-episodes", "8", "--final-eval-episodes", "0",
    "--num-envs", "8", "--num-steps", "32", "--no-progress", "--no-tensorboard",
]  # fmt: skip
pytestmark = pytest.mark.timeout(600)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalCluster]:
    require_ray()
    c = start_cluster(tmp_path_factory.mktemp("cluster"))
    try:
        yield c
    finally:
        c.stop()
        assert not c.leftovers(), "cluster processes left running"


def _ok(done: subprocess.CompletedProcess[str]) -> str:
    assert done.returncode == 0, (
        f"exit {done.returncode}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    )
    return done.stdout


def test_missing_extra_is_one_line_exit_2(tmp_path: Path) -> None:
    """Without ray every --ray path and `mapless sweep` exit 2 with one line naming the extra."""
    code = (
        "import sys; sys.modules['ray'] = None; from mapless.cli import main; "
        "sys.exit(main(sys.argv[1:]))"
    )
    for args in (["sweep", str(REPO / "examples" / "sweep.toml")],):
        done = subprocess.run(
            [sys.executable, "-c", code, *args], capture_output=True, text=True, check=False
        )
        assert done.returncode == 2, done.stderr
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and "'cluster' extra" in lines[0], done.stderr


def test_wrong_token_is_refused(cluster: LocalCluster, tmp_path: Path) -> None:
    """A client whose token differs from the cluster's is refused (the right token works in
    every other test here)."""
    wrong = tmp_path / "wrong_token"
    wrong.write_text("0" * 64)
    bad = cluster.run(
        ["eval", str(REPO / "train" / "pretrained" / "policy.pt"), "--ray", cluster.address],
        env={"RAY_AUTH_TOKEN_PATH": str(wrong), "RAY_NUM_REDIS_GET_RETRIES": "3"},  # ~3 s, not 20
        timeout=180,
    )
    assert bad.returncode == 2, bad.stderr[-2000:]
    last = bad.stderr.strip().splitlines()[-1]
    assert last.startswith("mapless eval: error: cannot start or join Ray at"), last
    assert "token" in last  # the one line points at the token
    assert "InvalidAuthToken" in bad.stderr  # refused by the cluster's token check, not the network


def _rows(path: Path, drop: tuple[str, ...] = ()) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(fh)]


def test_experiment_paper_same_report_with_and_without_ray(
    cluster: LocalCluster, tmp_path: Path
) -> None:
    config = tmp_path / "toy.json"
    config.write_text(
        json.dumps(
            {
                "scenario": "toy",
                "eval_episodes": 8,
                "final_eval_episodes": 0,
                "ppo": {"num_envs": 8, "num_steps": 32},
            }
        )
    )
    reports = {}
    for mode in ("local", "ray"):
        root = tmp_path / mode
        args = [
            "experiment", "paper", "--scenario", "toy", "--seeds", "1", "--archs", "vanilla",
            "--total-steps", "768", "--time-budget", "0", "--eval-every", "1",
            "--config", str(config), "--out-dir", str(root / "runs"),
            "--docs", str(root / "docs" / "results.md"), "--figures", str(root / "docs" / "fig"),
        ]  # fmt: skip
        _ok(cluster.run(args + (["--ray", cluster.address] if mode == "ray" else [])))
        reports[mode] = root
    local, ray = reports["local"], reports["ray"]
    for name in ("fig5_reward.png", "fig6_accuracy.png"):
        assert (local / "docs" / "fig" / name).read_bytes() == (
            ray / "docs" / "fig" / name
        ).read_bytes(), name

    def section(root: Path) -> list[str]:
        # the generation date and the wall-clock column differ between any two runs
        lines = (root / "docs" / "results.md").read_text().splitlines()
        return [
            line.rsplit("|", 3)[0] if line.startswith("| **") else line
            for line in lines
            if "Generated" not in line
        ]

    assert section(local) == section(ray)
    run = Path("runs") / "vanilla-s1"
    assert (local / run / "episodes.csv").read_bytes() == (ray / run / "episodes.csv").read_bytes()
    assert _rows(local / run / "evals.csv", ("wall_time_s",)) == _rows(
        ray / run / "evals.csv", ("wall_time_s",)
    )


@pytest.fixture(scope="module")
def local_toy_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run_dir = tmp_path_factory.mktemp("local-toy") / "run"
    from mapless.cli import main

    assert main(["train", *TOY, "--total-steps", "1024", "--run-dir", str(run_dir)]) == 0
    return run_dir


def test_one_rollout_worker_repeats_the_local_run(
    cluster: LocalCluster, local_toy_run: Path, tmp_path: Path
) -> None:
    run_dir = tmp_path / "ray1"
    _ok(
        cluster.run(
            [
                "train",
                *TOY,
                "--total-steps",
                "1024",
                "--run-dir",
                str(run_dir),
                "--rollout-workers",
                "1",
                "--ray",
                cluster.address,
            ]
        )
    )
    assert (run_dir / "episodes.csv").read_bytes() == (local_toy_run / "episodes.csv").read_bytes()
    assert _rows(run_dir / "evals.csv", ("wall_time_s",)) == _rows(
        local_toy_run / "evals.csv", ("wall_time_s",)
    )
    drop = ("sps", "rollout_s", "update_s")
    assert _rows(run_dir / "metrics.csv", drop) == _rows(local_toy_run / "metrics.csv", drop)


def test_killed_rollout_worker_is_restarted(cluster: LocalCluster, tmp_path: Path) -> None:
    """kill -9 of a rollout actor's process mid-run: Ray restarts it, the run finishes."""
    run_dir = tmp_path / "killed"
    args = ["train", *TOY, "--total-steps", "4096", "--eval-every", "4", "--run-dir", str(run_dir)]
    proc = subprocess.Popen(
        [str(MAPLESS), *args, "--rollout-workers", "2", "--ray", cluster.address],
        env=cluster.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    killed = 0
    try:
        deadline = time.monotonic() + 180
        log = run_dir / "rollout_workers.jsonl"
        while not killed and proc.poll() is None and time.monotonic() < deadline:
            if log.exists() and (run_dir / "metrics.csv").exists():
                killed = json.loads(log.read_text().splitlines()[0])["pids"][1]
                os.kill(killed, 9)
            time.sleep(0.05)
        out, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert killed and proc.returncode == 0, out[-4000:]
    events = [json.loads(line) for line in (run_dir / "rollout_workers.jsonl").open()]
    assert events[-1]["event"] == "restarted" and killed not in events[-1]["pids"], events
    assert json.loads((run_dir / "summary.json").read_text())["updates"] == 16


def test_sharded_eval_same_numbers_as_local(
    cluster: LocalCluster, local_toy_run: Path, tmp_path: Path
) -> None:
    if SHARED_MAP.exists():  # the map files travel to the tasks through the object store
        pretrained = str(REPO / "train" / "pretrained" / "policy.pt")
        cases = [[pretrained, "--map", str(SHARED_MAP), "--episodes", "5", "--batch", "2"]]
    else:  # episodes only (the map case needs ../shared/data)
        cases = [["--scenario", "toy", "--episodes", "25", "--batch", "4"]]
    from mapless.cli import main

    for i, case in enumerate(cases):
        args = case if case[0].endswith(".pt") else [str(local_toy_run / "best.pt"), *case]
        local, ray = tmp_path / f"local{i}.json", tmp_path / f"ray{i}.json"
        assert main(["eval", *args, "--out", str(local)]) == 0
        _ok(cluster.run(["eval", *args, "--out", str(ray), "--ray", cluster.address]))
        assert json.loads(local.read_text()) == json.loads(ray.read_text())


LISTENING = """
import json, os
from pathlib import Path
from mapless.train.distributed.cluster import ray_session

def descendants(root):
    kids = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except OSError:
                continue
            kids.setdefault(ppid, []).append(int(d.name))
    out, stack = set(), [root]
    while stack:
        pid = stack.pop()
        out.add(pid)
        stack += kids.get(pid, [])
    return out

def listening(pids):
    inodes = set()
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                link = os.readlink(fd)
                if link.startswith("socket:["):
                    inodes.add(link[8:-1])
        except OSError:
            pass
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:
                found.append(f[1])
    return found

with ray_session(None, num_cpus=1):
    print(json.dumps(listening(descendants(os.getpid()))))
"""
LOOPBACK = ("0100007F", "00000000000000000000000001000000", "0000000000000000FFFF00000100007F")


def test_embedded_ray_listens_on_loopback_only(tmp_path: Path) -> None:
    """`--ray` without an address: every socket the embedded Ray listens on is loopback."""
    require_ray()
    (tmp_path / "token").write_text("1" * 64)
    env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(tmp_path / "token")}
    done = subprocess.run(
        [sys.executable, "-c", LISTENING], env=env, capture_output=True, text=True, timeout=180
    )
    sockets = json.loads(_ok(done).strip().splitlines()[-1])
    assert len(sockets) >= 3, sockets  # GCS, raylet, object manager, ... were found
    wide = [s for s in sockets if s.split(":")[0] not in LOOPBACK]
    assert not wide, f"listening beyond loopback: {wide}"


def test_sweep_on_both_nodes_survives_a_killed_trial_and_a_killed_node(
    cluster: LocalCluster, tmp_path: Path
) -> None:
    """Last in the module: it kills the worker node. A 4-trial sweep runs on both nodes;
    one trial's process is killed, then the worker node under a running trial; every trial
    finishes its budget, the killed ones resumed from their checkpoints on what is left."""
    from mapless.train.distributed.trials import read_attempts

    sweep = tmp_path / "toy.toml"
    sweep.write_text(
        'name = "toy"\nseed = 1\nmax_failures = 3\n'
        '[base]\nscenario = "toy"\ntotal_steps = 2048\neval_every = 1\neval_episodes = 8\n'
        "stop_at_target = false\nfinal_eval_episodes = 0\ntensorboard = false\n"
        "progress = false\n[base.ppo]\nnum_envs = 8\nnum_steps = 32\n"
        '[space]\n"ppo.learning_rate" = { grid = [1e-4, 3e-4, 1e-3, 3e-3] }\n'
        '[scheduler]\nkind = "fifo"\n'
    )
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [str(MAPLESS), "sweep", str(sweep), "--out-dir", str(out), "--ray", cluster.address],
        env=cluster.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    killed_pid: dict[str, int] = {}
    killed_node: dict[str, str] = {}  # trial -> node id of the killed node
    try:
        deadline = time.monotonic() + 240
        while not killed_node and proc.poll() is None and time.monotonic() < deadline:
            running = {
                d.parent.name: read_attempts(d.parent)[-1]
                for d in sorted(out.glob("trials/*/last.pt"))
                if not (d.parent / "summary.json").exists() and read_attempts(d.parent)
            }
            if not killed_pid and running:
                name, attempt = next(iter(running.items()))
                os.kill(attempt["pid"], 9)  # the trial's process, mid-training
                killed_pid[name] = attempt["pid"]
            elif killed_pid:
                on_worker = set(cluster.processes(f"--node_manager_port={cluster.worker_base}"))
                for name, attempt in running.items():
                    if name not in killed_pid and attempt["pid"] in on_worker:
                        cluster.kill_worker_node()  # raylet, agents, workers: the whole node
                        killed_node[name] = attempt["node_id"]
                        break
            time.sleep(0.05)
        log, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert killed_pid and killed_node, f"nothing killed: {killed_pid} {killed_node}"
    assert proc.returncode == 0, log[-4000:]
    rows = _rows(out / "results.csv")
    assert len(rows) == 4 and all(r["status"] == "done" for r in rows), rows
    for r in rows:  # every trial trained its whole budget (8 updates of 256 steps)
        assert json.loads((Path(r["run_dir"]) / "summary.json").read_text())["updates"] == 8
    nodes = {a["node_id"] for r in rows for a in read_attempts(r["run_dir"])}
    assert len(nodes) == 2, f"trials ran on {nodes}, expected both nodes"
    ((name, pid),) = killed_pid.items()
    attempts = read_attempts(out / "trials" / name)
    assert attempts[0]["pid"] == pid and len({a["pid"] for a in attempts}) >= 2
    assert attempts[-1]["resumed_from_update"] >= 1  # restarted from its last checkpoint
    ((name, dead),) = killed_node.items()
    attempts = read_attempts(out / "trials" / name)
    assert attempts[-1]["node_id"] != dead and attempts[-1]["resumed_from_update"] >= 1
    assert (out / "results.md").read_text().count("| run_trial_") == 4
    assert (out / "success_vs_time.png").read_bytes()[:4] == b"\x89PNG"
