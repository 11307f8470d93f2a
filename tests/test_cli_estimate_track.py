"""`handcli estimate` and `handcli track` through typer's CliRunner.

Checks the documented JSON (issue 4), the exit codes (0 converged, 3 the log ran out,
2 bad input with ONE line on stderr), the estimate file handed from estimate to track,
and the numbers against the ground truth stored in the sample log.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.logs.reader import read_log

REPO = Path(__file__).resolve().parents[1]
MODEL_O_LOG = REPO / "sample_logs" / "model_o_C.mcap"
T42_LOG = REPO / "sample_logs" / "t42_MC.mcap"

runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, [str(a) for a in args])


def one_error_line(res, code: int = 2) -> str:
    assert res.exit_code == code, (res.exit_code, res.stdout, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("handcli: error: ")
    assert res.stdout == ""
    return lines[0]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("est")


@pytest.fixture(scope="module")
def converged(workdir):
    out = workdir / "est.npz"
    res = run("estimate", MODEL_O_LOG, "--particles", 2000, "--json", "-o", out)
    return res, out


@pytest.fixture(scope="module")
def t42_estimate(workdir):
    out = workdir / "t42.npz"
    res = run("estimate", T42_LOG, "--particles", 300, "--max-steps", 3, "--json", "-q",
              "-o", out)
    assert res.exit_code in (0, 3), res.stderr
    assert out.is_file()
    return out


# --------------------------------------------------------------------------- estimate


def test_estimate_json_on_the_sample_log(converged):
    res, out = converged
    assert res.exit_code == 0, res.stderr
    assert res.stdout.count("\n") == 1                     # one JSON object on stdout
    js = json.loads(res.stdout)
    for key in ("converged", "iterations", "joints", "std", "max_abs_error_rad", "particles",
                "elapsed_s", "per_iteration", "crlb_std"):
        assert key in js, key
    assert js["converged"] is True and js["particles"] == 2000
    assert isinstance(js["iterations"], int) and 1 <= js["iterations"] <= 30
    assert js["elapsed_s"] > 0
    names = ["right_proximal", "right_distal", "left_proximal", "left_distal",
             "thumb_proximal", "thumb_distal"]
    for key in ("joints", "std", "crlb_std"):
        assert list(js[key]) == names
        assert all(isinstance(v, float) and np.isfinite(v) for v in js[key].values())
    # converged on the filter's std; the reported std carries the hand's parameters
    assert max(js["std_filter"].values()) < 0.01
    assert all(js["std"][n] >= js["std_filter"][n] - 1e-15 for n in names)
    assert js["status"] == "converged"
    assert len(js["per_iteration"]) == js["iterations"]
    for k, rec in enumerate(js["per_iteration"], start=1):
        assert set(rec) >= {"iteration", "ess", "max_std", "max_abs_error_rad"}
        assert rec["iteration"] == k
        assert 0 < rec["ess"] <= 2000
        assert rec["max_std"] > 0 and rec["max_abs_error_rad"] >= 0
    assert js["per_iteration"][-1]["max_std"] == pytest.approx(max(js["std_filter"].values()))
    # the error is against the log's ground truth at the last step used
    truth = read_log(MODEL_O_LOG).steps()[js["iterations"] - 1].truth
    est = np.array([js["joints"][n] for n in names])
    assert js["max_abs_error_rad"] == pytest.approx(float(np.max(np.abs(est - truth))))
    assert js["max_abs_error_rad"] < 0.06
    # the per-iteration table went to stderr
    assert "ESS" in res.stderr and "max std" in res.stderr
    assert out.is_file()


def test_estimate_truncated_log_exits_3(workdir):
    res = run("estimate", MODEL_O_LOG, "--particles", 2000, "--max-steps", 2, "--json")
    assert res.exit_code == 3, res.stderr
    js = json.loads(res.stdout)
    assert js["converged"] is False and js["iterations"] == 2
    assert len(js["per_iteration"]) == 2
    last = res.stderr.strip().splitlines()[-1]
    assert "ran out before convergence" in last and "after 2 iterations" in last


def test_estimate_human_output_then_track_the_rest(workdir):
    """Estimate from the first 4 steps (the file is written whether or not it
    converged), then track the remaining 26 steps of the same log from it."""
    import re

    out = workdir / "est4.npz"
    res = run("estimate", MODEL_O_LOG, "--particles", 2000, "--max-steps", 4, "-o", out)
    assert res.exit_code in (0, 3), res.stderr
    m = re.match(r"(NOT )?converged after (\d+) iterations", res.stdout)
    assert m, res.stdout
    assert (m.group(1) is None) == (res.exit_code == 0)
    n = int(m.group(2))
    assert 1 <= n <= 4
    for name in ("right_proximal", "thumb_distal", "max |error|", "bound", "truth"):
        assert name in res.stdout
    assert out.is_file()
    res = run("track", MODEL_O_LOG, "--estimate", out, "--json", "-q")
    assert res.exit_code == 0, res.stderr
    js = json.loads(res.stdout)
    assert js["steps"] == 30 - n and js["particles"] == 100
    for key in ("latency_ms_median", "latency_ms_p95", "latency_ms_max",
                "max_abs_error_rad_median", "max_abs_error_rad_max", "joints", "per_step"):
        assert key in js, key
    assert 0 < js["latency_ms_median"] <= js["latency_ms_max"]
    assert len(js["per_step"]) == 30 - n
    # tracking error against the log's truth: recompute one step's from the joints
    assert js["max_abs_error_rad_max"] < 0.15
    assert js["max_abs_error_rad_median"] < 0.06
    errs = [r["max_abs_error_rad"] for r in js["per_step"]]
    assert max(errs) == pytest.approx(js["max_abs_error_rad_max"])
    truth = read_log(MODEL_O_LOG).steps()[-1].truth
    final = np.array(list(js["joints"].values()))
    assert errs[-1] == pytest.approx(float(np.max(np.abs(final - truth))))


def test_track_after_a_converged_estimate(converged):
    res, out = converged
    iterations = json.loads(res.stdout)["iterations"]
    res = run("track", MODEL_O_LOG, "--estimate", out, "--json", "-q")
    assert res.exit_code == 0, res.stderr
    js = json.loads(res.stdout)
    assert js["steps"] == 30 - iterations               # the steps after the estimate's
    assert js["max_abs_error_rad_median"] < 0.06
    res = run("track", MODEL_O_LOG, "--estimate", out, "--start", 25)
    assert res.exit_code == 0, res.stderr
    assert res.stdout.startswith("tracked 5 of 5 moves with 100 particles: latency median")
    assert "tracking error" in res.stdout
    assert res.stderr.count("move ") == 5


def test_estimate_online_sim(workdir):
    log = workdir / "online.mcap"
    res = run("estimate", "--sim", "--hand", "model_o", "--object", "C", "--particles", 2000,
              "--no-mismatch", "--max-steps", 8, "--seed", 3, "--log", log, "--json", "-q")
    assert res.exit_code in (0, 3), res.stderr
    js = json.loads(res.stdout)
    assert 1 <= js["iterations"] <= 8 and js["max_abs_error_rad"] < 0.06
    assert len(read_log(log).steps()) == js["iterations"]


def _moves(log: Path) -> np.ndarray:
    """(T, F) finger-motor moves between consecutive commands of an online log, rad."""
    steps = read_log(log).steps()
    u = np.array([st.u for st in steps if st.u is not None])
    return np.diff(u, axis=0)


def test_estimate_late_amplitude(workdir):
    """Active twiddles on the T42 with the large cuboid: with --late-amplitude 0 no move
    exceeds --amplitude; by default some reach up to twice it, once the particles agree,
    and the log records the setting. (Seed 0: 6 against 14 iterations, measured.)"""
    out = {}
    for name, extra in (("default", []), ("off", ["--late-amplitude", "0"])):
        log = workdir / f"late_{name}.mcap"
        # the world the seed's iteration counts were measured in
        res = run("estimate", "--sim", "--hand", "t42", "--object", "LC", "--seed", 0,
                  "--log", log, "--json", "-q", "--config",
                  Path(__file__).parent / "idealised_world.yaml", *extra)
        assert res.exit_code in (0, 3, 6), res.stderr     # converged, not, mismatch
        big = float(np.max(np.abs(_moves(log))))
        meta = read_log(log).metadata["run"]["late_amplitude_rad"]
        out[name] = (json.loads(res.stdout)["iterations"], big, float(meta))
    assert out["off"][1] <= 0.3 + 1e-6 and out["off"][2] == 0.0
    assert 0.3 + 1e-6 < out["default"][1] <= 0.6 + 1e-6 and out["default"][2] == 0.6
    assert out["default"][0] < out["off"][0], out


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("args,word", [
    (["--particles", "0"], "--particles"),
    (["--particles", "1"], "--particles"),
    (["--prior", "bogus"], "--prior"),
    (["--frames", "bogus"], "--frames"),
    (["--resampling", "bogus"], "--resampling"),
    (["--max-steps", "0"], "--max-steps"),
    (["--hand", "no_such_hand"], "no_such_hand"),
    (["--sigma-pos", "0"], "--sigma-pos"),
    (["--sigma-rot", "-1"], "--sigma-rot"),
])
def test_estimate_bad_options_exit_2(args, word):
    line = one_error_line(run("estimate", MODEL_O_LOG, *args))
    assert word in line


def test_estimate_with_the_wrong_hand_exit_2():
    """--hand t42 on a Model O log: exit 2 with one error line naming the motors (a
    warning that the log was recorded with another hand may come first)."""
    res = run("estimate", MODEL_O_LOG, "--hand", "t42")
    assert res.exit_code == 2 and res.stdout == ""
    lines = res.stderr.strip().splitlines()
    errors = [ln for ln in lines if ln.startswith("handcli: error: ")]
    assert len(errors) == 1 and "wrong --hand" in errors[0] and "'a'" in errors[0]
    assert len(lines) <= 2 and all(ln.startswith("handcli: ") for ln in lines)


def test_estimate_missing_log_exit_2(tmp_path):
    missing = tmp_path / "nope.mcap"
    line = one_error_line(run("estimate", missing, "--particles", 2000))
    assert "nope.mcap" in line


def test_estimate_not_an_mcap_file(tmp_path):
    bad = tmp_path / "log.mcap"
    bad.write_text("hello, not a log")
    assert "not an MCAP file" in one_error_line(run("estimate", bad))


@pytest.mark.parametrize("args,word", [
    (["--object", "bogus"], "bogus"),
    (["--twiddle", "bogus"], "--twiddle"),
    (["--amplitude", "0"], "--amplitude"),
    (["--late-amplitude", "-0.1"], "--late-amplitude"),
    (["--late-amplitude", "1.5"], "--late-amplitude"),
    (["--hand", "t42", "--object", "C"], "t42"),
])
def test_estimate_sim_bad_options_exit_2(args, word):
    assert word in one_error_line(run("estimate", "--sim", "--particles", 300, *args))


@pytest.mark.parametrize("command", ["estimate", "track"])
def test_negative_seed_exit_2(command, tmp_path):
    extra = ["--estimate", tmp_path / "e.npz"] if command == "track" else []
    line = one_error_line(run(command, MODEL_O_LOG, "--seed", -1, "--particles", 2000,
                              *extra))
    assert "--seed" in line


@pytest.mark.parametrize("where", ["missing_dir", "directory"])
def test_estimate_output_path_unwritable_exit_2(where, tmp_path):
    out = tmp_path / "no" / "such" / "est.npz" if where == "missing_dir" else tmp_path
    line = one_error_line(run("estimate", MODEL_O_LOG, "--particles", 2000, "-q",
                              "--overwrite", "-o", out))
    assert "-o" in line


def test_estimate_on_a_crash_truncated_log(tmp_path):
    """A log cut off by a crash: the complete chunks are recovered (said on stderr) and
    estimated from."""
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(MODEL_O_LOG.read_bytes()[:90_000])
    res = run("estimate", cut, "--particles", 2000, "--json")
    assert res.exit_code in (0, 3), res.stderr
    assert "recovered" in res.stderr
    js = json.loads(res.stdout)
    n_steps = len(read_log(cut).steps())
    assert 0 < n_steps < 30 and 1 <= js["iterations"] <= n_steps


def test_estimate_log_and_sim_conflicts():
    assert "--sim" in one_error_line(run("estimate"))
    assert "not both" in one_error_line(run("estimate", MODEL_O_LOG, "--sim"))


def test_estimate_refuses_to_overwrite(tmp_path):
    out = tmp_path / "est.npz"
    out.write_bytes(b"keep me")
    line = one_error_line(run("estimate", MODEL_O_LOG, "--particles", 2000, "-o", out))
    assert "--overwrite" in line and out.read_bytes() == b"keep me"


def test_track_with_the_wrong_hands_estimate_exit_2(t42_estimate):
    line = one_error_line(run("track", MODEL_O_LOG, "--estimate", t42_estimate))
    assert "t42" in line and "model_o" in line


@pytest.mark.parametrize("extra,word", [
    ([], "--estimate"),
    (["--estimate", "/nonexistent/est.npz"], "no such estimate file"),
    (["--particles", "1", "--estimate", "x.npz"], "--particles"),
    (["--sim"], "either a LOG"),
])
def test_track_bad_inputs_exit_2(extra, word):
    line = one_error_line(run("track", MODEL_O_LOG, *extra))
    assert word in line


@pytest.mark.parametrize("extra,word", [
    (["--start", "30"], "0..29"), (["--start", "-1"], "--start: expected a step in 0.."),
    (["--frames", "bogus"], "--frames"), (["--hand", "t42"], "'t42'"),
])
def test_track_bad_options_with_an_estimate(converged, extra, word):
    _, out = converged
    line = one_error_line(run("track", MODEL_O_LOG, "--estimate", out, *extra))
    assert word in line


def test_track_garbage_estimate_file(tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_text("hello")
    line = one_error_line(run("track", MODEL_O_LOG, "--estimate", junk))
    assert "not a handcli estimate file" in line


@pytest.mark.parametrize("cmd", [
    ["track", "--sim", "--steps", "2"],
    ["write", "I", "--sim", "--hand", "t42", "--object", "MC", "--seed", "1"],
])
def test_track_and_write_hand_late_amplitude_to_the_estimation(monkeypatch, cmd):
    """`track` and `write` estimate online first: their --late-amplitude reaches it (0
    turns the larger moves off), and without it the default (None: twice the
    amplitude) does."""
    import importlib

    # both estimate through their pipeline (run.track, run.write)
    cli_module = importlib.import_module(f"handcli.run.{cmd[0]}")
    seen = []
    real = cli_module.estimate_online

    def spy(*args, **kwargs):
        seen.append(kwargs["twiddle"].late_amplitude)
        return real(*args, **kwargs)

    monkeypatch.setattr(cli_module, "estimate_online", spy)
    for extra, want in ((["--late-amplitude", "0"], 0.0), ([], None)):
        res = run(*cmd, "--json", "-q", *extra)
        assert res.exit_code == 0, res.stderr
        assert seen[-1] == want, seen
    assert len(seen) == 2
