"""The `mapless` command line: dispatch, one-line errors, the contract subcommand."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import BAGS, require_shared

from mapless.cli import BENCHES, COMMANDS, main
from mapless.runtime.contract import Contract


def test_contract_json_matches_runtime(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["contract", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["fingerprint"] == Contract().fingerprint
    assert data["robot"]["name"] == "turtlebot3_burger"


def test_contract_for_other_profile_has_other_fingerprint(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["contract", "--json", "--profile", "turtlebot3_waffle_pi"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["fingerprint"] != Contract().fingerprint


def test_errors_are_one_line_not_tracebacks(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["contract", "--bag", "/nonexistent/bag"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mapless contract: error:") and "does not exist" in err
    assert "Traceback" not in err
    assert main(["contract", "--profile", "no_such_robot"]) == 2
    assert "shipped profiles are" in capsys.readouterr().err


def test_contract_on_real_bag(capsys: pytest.CaptureFixture[str]) -> None:
    bag = require_shared(BAGS["tb3"])
    assert main(["contract", "--bag", str(bag), "--show", "1"]) == 0
    out = capsys.readouterr().out
    assert "78 scans on /scan" in out


def test_every_registered_module_defines_configure_and_run() -> None:
    import importlib

    for module, _ in [*COMMANDS.values(), *BENCHES.values()]:
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:  # pragma: no cover - reported clearly
            pytest.fail(f"subcommand module {module} is missing: {exc}")
        assert callable(mod.configure) and callable(mod.run), module


def test_missing_extra_names_an_extra_that_installs_the_module() -> None:
    """cli's module -> extra table agrees with pyproject.toml's extras."""
    import tomllib
    from pathlib import Path

    from mapless.cli import COMMAND_EXTRAS, MODULE_EXTRAS, _extra_closure

    project = tomllib.loads((Path(__file__).parent.parent / "pyproject.toml").read_text())
    extras = project["project"]["optional-dependencies"]
    dist = {"PIL": "pillow", "rclpy": "ros-jazzy-rclpy", "ray": "ray"}
    for module, extra in MODULE_EXTRAS.items():
        if extra not in extras:  # e.g. the cluster extra lands with its own branch
            continue
        name = dist.get(module, module).lower()
        reqs = [r.lower() for r in extras[extra]]
        assert any(r.startswith(name) for r in reqs), f"{module}: not in [{extra}]: {reqs}"
    for command, extra in COMMAND_EXTRAS.items():
        assert _extra_closure(extra) <= {*extras, "cluster"}, command
        assert command.split()[0] in COMMANDS or command.startswith("bench "), command


def test_unexpected_exception_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """An exception that is no MaplessError (a library's parser refusing a file, or a bug) is
    one line naming the input file, exit 2; -v adds the traceback."""
    import mapless.runtime.contract_cli as contract_cli

    bag = tmp_path / "junk.bag"
    bag.write_bytes(b"not a bag")

    def broken(args: object) -> int:
        raise ValueError("unpack requires a buffer of 4 bytes")

    monkeypatch.setattr(contract_cli, "run", broken)
    assert main(["contract", "--bag", str(bag)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"mapless contract: error: {bag}: ValueError: unpack requires")
    assert err[0].endswith("(-v shows the traceback)")
    assert main(["-v", "contract", "--bag", str(bag)]) == 2
    assert "Traceback" in capsys.readouterr().err
