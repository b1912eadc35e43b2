"""The `mapless` command line: dispatch, one-line errors, the contract subcommand."""

from __future__ import annotations

import json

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
