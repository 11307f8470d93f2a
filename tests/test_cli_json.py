"""`--json` prints exactly one JSON object on stdout, on success and on failure (then
with ``error``, ``input`` and ``exit_code``, beside the usual line on stderr)."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from handcli.cli.app import app

REPO = Path(__file__).resolve().parents[1]
LOG = str(REPO / "sample_logs" / "model_o_C.mcap")
runner = CliRunner()


@pytest.mark.parametrize("args", [
    ["hands"], ["hands", "list"], ["hands", "show", "t42"], ["config", "show"],
    ["log", "info", LOG],
])
def test_success_is_one_object(one_object, args: list[str]) -> None:
    res = runner.invoke(app, [*args, "--json"])
    assert res.exit_code == 0, res.output
    one_object(res)


@pytest.mark.parametrize("args, code, named", [
    (["hands", "check", "/no/such/hand.yaml"], 2, "/no/such/hand.yaml"),
    (["hands", "show", "bogus_hand"], 2, "bogus_hand"),
    (["estimate", "/no/such/log.mcap"], 2, "/no/such/log.mcap"),
    (["estimate", "--sim", "--amplitude", "0"], 2, "--amplitude"),
    (["twiddle", "--sim", "--steps", "0", "-o", "/tmp/never-written.mcap"], 2, "--steps"),
    (["write", "", "--sim"], 2, "TEXT"),
    (["config", "show", "--config", "/no/such/config.yaml"], 2, "/no/such/config.yaml"),
])
def test_failure_is_one_object_naming_the_input(one_object, args: list[str], code: int,
                                               named: str | None) -> None:
    res = runner.invoke(app, [*args, "--json"])
    assert res.exit_code == code, res.output
    obj = one_object(res)
    assert set(obj) == {"error", "input", "exit_code"}
    assert obj["exit_code"] == code
    if named is not None:
        assert obj["input"] == named, obj
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0] == f"handcli: error: {obj['error']}"


@pytest.mark.parametrize("args, named", [
    (["estimate", LOG, "-o", LOG], "-o"),
    (["estimate", "--sim", "--log", "/tmp/same.mcap", "-o", "/tmp/same.mcap"], "-o"),
    (["estimate", "--sim", "--log", "/tmp/same2.mcap", "--plot", "/tmp/same2.mcap"],
     "--plot"),
    (["write", "I", "--sim", "-o", "/tmp/same3.mcap", "--plot", "/tmp/same3.mcap"],
     "--plot"),
    (["track", LOG, "--estimate", "/tmp/e.npz", "--log", LOG], "--log"),
])
def test_no_output_names_an_input_or_another_output(one_object, args: list[str],
                                                    named: str) -> None:
    """An output that would overwrite an input of the same run, or another of its
    outputs, is refused before any work (one line, exit 2, nothing written)."""
    before = Path(LOG).read_bytes()
    res = runner.invoke(app, [*args, "--overwrite", "--json"] if args[0] != "track"
                        else [*args, "--json"])
    assert res.exit_code == 2, res.output
    obj = one_object(res)
    assert obj["input"].startswith(named) or named in obj["error"], obj
    assert "same file" in obj["error"]
    assert Path(LOG).read_bytes() == before
