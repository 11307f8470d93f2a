"""The output convention: -o is a command's main product, --log FILE the MCAP
recording (twiddle -o and write -o still work for one version, with a note), a
recording run says where; the shipped samples by name; write's and track's words."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.cli.samples import SAMPLES
from handcli.logs.reader import read_log

runner = CliRunner()
REPO = Path(__file__).resolve().parents[1]
TWIDDLE = ["twiddle", "--sim", "--steps", "2", "--seed", "1"]


@pytest.mark.parametrize("spelling", ["--log", "-o", "--output"])
def test_twiddle_records_with_either_spelling(tmp_path: Path, spelling: str) -> None:
    out = tmp_path / "run.mcap"
    res = runner.invoke(app, [*TWIDDLE, spelling, str(out), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["log"] == str(out)
    assert len(read_log(out).motor_command_t) >= 1
    lines = res.stderr.strip().splitlines()
    assert f"handcli: recording the run to {out}" in lines
    deprecated = [ln for ln in lines if "deprecated" in ln]
    if spelling == "--log":
        assert deprecated == []
    else:
        assert deprecated == ["handcli: note: 'twiddle -o FILE' is deprecated and will be "
                              "removed in the next version; write 'twiddle --log FILE' "
                              "(the MCAP recording)"]


def test_twiddle_needs_a_log_and_refuses_both_spellings(tmp_path: Path) -> None:
    res = runner.invoke(app, TWIDDLE)
    assert res.exit_code == 2 and "--log: expected the MCAP file" in res.stderr
    res = runner.invoke(app, [*TWIDDLE, "-o", str(tmp_path / "a.mcap"), "--log",
                              str(tmp_path / "b.mcap")])
    assert res.exit_code == 2 and "give only --log" in res.stderr
    assert not (tmp_path / "a.mcap").exists() and not (tmp_path / "b.mcap").exists()


def test_a_bad_option_with_the_old_spelling_fails_in_one_line(tmp_path: Path) -> None:
    res = runner.invoke(app, [*TWIDDLE, "--object", "banana", "-o", str(tmp_path / "x.mcap")])
    assert res.exit_code == 2
    assert len(res.stderr.strip().splitlines()) == 1


def test_estimate_from_a_log_records_nothing(tmp_path: Path) -> None:
    res = runner.invoke(app, ["estimate", "--sample", "t42_MC", "--log",
                              str(tmp_path / "x.mcap")])
    assert res.exit_code == 2 and "only an online run" in res.stderr


def test_samples_by_name_equal_the_repository_files() -> None:
    for s in SAMPLES.values():
        for p in s.paths():
            assert p.is_file() and p.resolve().is_relative_to(REPO.resolve())
    res = runner.invoke(app, ["log", "info", "--sample", "t42_MC", "--json"])
    assert res.exit_code == 0, res.output
    assert Path(json.loads(res.stdout)["path"]).resolve() == (
        REPO / "sample_logs" / "t42_MC.mcap").resolve()
    # the repository path keeps working and says the same
    by_path = runner.invoke(app, ["log", "info", str(REPO / "sample_logs" / "t42_MC.mcap"),
                                  "--json"])
    assert json.loads(by_path.stdout)["steps"] == json.loads(res.stdout)["steps"]


@pytest.mark.parametrize("args, message", [
    (["estimate", "--sample", "nope"], "--sample nope: expected a shipped log sample"),
    (["estimate", "--sample", "tags_model_o"], "expected a shipped log sample"),
    (["log", "info", "x.mcap", "--sample", "t42_MC"], "give either a LOG or --sample"),
    (["tags", "--sample", "model_o_C"], "expected a shipped tag image sample"),
    (["view"], "LOG: expected a handcli MCAP log"),
    (["samples", "copy", "t42_MC", "/no/such/dir"], "DIR /no/such/dir: expected an existing"),
])
def test_sample_errors_are_one_line(args: list[str], message: str) -> None:
    res = runner.invoke(app, args)
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], lines


def test_samples_copy_refuses_to_overwrite(tmp_path: Path) -> None:
    assert runner.invoke(app, ["samples", "copy", "tags_model_o", str(tmp_path)]).exit_code == 0
    png = tmp_path / "tags_model_o.png"
    assert png.read_bytes() == (REPO / "samples" / "tags_model_o.png").read_bytes()
    again = runner.invoke(app, ["samples", "copy", "tags_model_o", str(tmp_path)])
    assert again.exit_code == 2 and "pass --overwrite" in again.stderr
    assert runner.invoke(app, ["samples", "copy", "tags_model_o", str(tmp_path),
                               "--overwrite"]).exit_code == 0


def test_sample_tag_image_finds_the_rendered_tags() -> None:
    """samples/make_sample_tags.py's poses, found again by handcli tags."""
    import importlib.util

    import numpy as np

    from handcli.devices.render import look_at_pose
    from handcli.model.se3 import pose_error, pose_from_pq

    spec = importlib.util.spec_from_file_location("mk", REPO / "samples" / "make_sample_tags.py")
    mk = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mk)
    for tag_id, size, pos, roll, tilt in mk.TAGS:
        res = runner.invoke(app, ["tags", "--sample", "tags_model_o", "--id", str(tag_id),
                                  "--tag-size", str(size), "--json"])
        assert res.exit_code == 0, res.output
        (t,) = json.loads(res.stdout)["images"][0]["tags"]
        dp, da = pose_error(pose_from_pq(t["position"], t["quaternion_xyzw"]),
                            look_at_pose(pos, roll=roll, tilt_x=tilt))
        assert dp < 1e-3 and np.degrees(da) < 1.0


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory):
    d = tmp_path_factory.mktemp("write")
    log = d / "w.mcap"
    res = runner.invoke(app, ["write", "I", "--sim", "--seed", "0", "-o", str(log),
                              "--json"])
    text = runner.invoke(app, ["write", "I", "--sim", "--seed", "0"])
    return res, text, log


def test_write_old_spelling_records_and_notes(written) -> None:
    res, _, log = written
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["log"] == str(log) and log.is_file()
    assert "'write -o FILE' is deprecated" in res.stderr
    assert f"handcli: recording the run to {log}" in res.stderr


def test_write_reached_on_the_steered_pom_with_the_truth_beside(written) -> None:
    res, text, _ = written
    s = json.loads(res.stdout)
    tol = s["tol_mm"]
    assert s["reached_on"] == "the fused POM the controller steers by"
    over = [w["number"] for w in s["per_waypoint"] if w["true_error_mm"] > tol]
    assert s["true_error_over_tol"] == over
    for w in s["per_waypoint"]:
        assert w["reached"] == (w["perceived_error_mm"] <= tol) or not w["reachable"]
        assert w["true_error_over_tol"] == (w["true_error_mm"] > tol)
    # stdout: the table with both errors and a flag per waypoint off in truth
    assert text.exit_code == 0, text.output
    rows = [ln for ln in text.stdout.splitlines() if ln[:3].strip().isdigit()]
    assert len(rows) == s["waypoints"]
    flagged = [int(ln[:3]) for ln in rows if "true error >" in ln]
    assert flagged == over
    # stderr: progress only, never the table or its numbers again
    assert "steered mm" not in text.stderr and " mm  " not in text.stderr
    assert [ln for ln in text.stderr.splitlines() if ln.startswith("writing: waypoint")] \
        == [f"writing: waypoint {k}/{s['waypoints']} done "
            f"({w['iterations']} moves)" for k, w in enumerate(s["per_waypoint"], 1)]
    # the estimate's iterations on stderr: those after convergence are said to be so
    it = s["estimate"]["iterations"]
    if s["estimate"]["iterations_shown"] > it:
        assert f"estimate: converged at iteration {it};" in text.stderr


def test_track_counts_and_flags_every_refused_move() -> None:
    res = runner.invoke(app, ["track", "--sim", "--steps", "10", "--seed", "0", "--json"])
    assert res.exit_code == 0, res.output
    s = json.loads(res.stdout)
    assert s["moves"] == 10 and len(s["per_move"]) == 10
    refused = [m["move"] for m in s["per_move"] if m["refused"]]
    assert s["refused_moves"] == len(refused) == 10 - s["steps"]
    for k in refused:
        assert f"move {k:>4}  REFUSED (not tracked)" in res.stderr
    assert s["within_2std"] >= 0.9 and s["max_std_rad_median"] > 0.01
