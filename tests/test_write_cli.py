"""`handcli write --sim`: the JSON summary, the log (waypoints, pen events, every command
inside the safe window), the plot, Ctrl-C, and one-line errors (exit 2)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.description import load_hand
from handcli.logs.reader import read_log

runner = CliRunner()
# the world these tests' seeds and figures were chosen and measured on: the model world
# before its calibration errors (Mismatch.idealised())
IDEALISED = Path(__file__).resolve().parent / "idealised_world.yaml"
FAST = ["--sim", "--particles", "2000", "-q", "--config", str(IDEALISED)]


def run(*args: str):
    return runner.invoke(app, ["write", *args])


def _write_start(log) -> tuple[int, np.ndarray, np.ndarray]:
    starts = [(t, e) for t, e in log.events if e.get("kind") == "note"
              and e.get("text") == "write: start"]
    assert len(starts) == 1
    t, e = starts[0]
    return t, np.array(e["window_lo"]), np.array(e["window_hi"])


@pytest.fixture(scope="module")
def letter_i(tmp_path_factory) -> tuple[Path, Path, dict]:
    d = tmp_path_factory.mktemp("write")
    log, png = d / "i.mcap", d / "i.png"
    res = run("I", *FAST, "--seed", "2", "--json", "-o", str(log), "--plot", str(png))
    assert res.exit_code == 0, res.output
    return log, png, json.loads(res.stdout)


def test_json_keys_and_accuracy(letter_i):
    _, _, s = letter_i
    for k in ("text", "waypoints", "reached", "mean_error_mm", "max_error_mm",
              "mean_iterations"):
        assert k in s
    assert s["text"] == "I" and s["error_source"] == "true"
    # 12 mm "I" at 6 mm spacing: 3 waypoints. Measured (seed 2, 2000 particles): the
    # first two reached at 0.27 and 0.32 mm TRUE error in 2 and 4 iterations; the third
    # move was refused by the simulated hand (its grasp would break), reported as such
    assert s["waypoints"] == 3 and len(s["per_waypoint"]) == 3
    assert s["reached"] >= 2
    reached = [w for w in s["per_waypoint"] if w["reached"]]
    assert max(w["true_error_mm"] for w in reached) < 0.8
    assert np.mean([w["iterations"] for w in reached]) <= 6
    assert all(w["reason"] for w in s["per_waypoint"] if not w["reached"])
    assert s["mean_error_mm"] <= s["max_error_mm"] and s["mean_iterations"] <= 10
    assert s["estimate"]["converged"]
    pl = s["placement"]
    assert pl["mode"] == "auto" and pl["waypoints"] == 3 and len(pl["offset_mm"]) == 2
    assert max(abs(v) for v in pl["offset_mm"]) <= 6.0 + 1e-9
    assert pl["predicted_reachable"] >= pl["predicted_reachable_centred"]


def test_a_grasp_too_cramped_for_the_letter_is_said_before_writing():
    """Seed 6 (2000 particles): the model predicts part of the R out of reach from
    this grasp at every offset; one warning line says so, with the first reason, and
    the JSON lists the reasons; those waypoints are then reported, not forced."""
    res = runner.invoke(app, ["write", "R", *FAST, "--seed", "6", "--json"])
    assert res.exit_code == 0, res.output
    s = json.loads(res.stdout)
    reasons = s["placement"]["unreachable_reasons"]
    assert reasons and all(reasons)
    warn = [ln for ln in res.stderr.splitlines() if "warning: from this grasp" in ln]
    assert len(warn) == 1 and reasons[0] in warn[0]
    assert s["unreachable"] >= 1


def test_placement_warnings_say_out_of_reach_or_too_close_to_a_limit():
    """One warning line for a placement with waypoints out of reach (the first reason),
    one for a path predicted reached but closer to a joint limit than the placement's
    margin, none for a path with room."""
    import numpy as np

    from handcli.cli.write import placement_warnings
    from handcli.control.placement import DEFAULT_MARGIN, Placement

    def pl(reasons, margin):
        return Placement(np.zeros(2), np.zeros((4, 3)), 4 - len(reasons), 4, 1, margin,
                         list(reasons))

    out = placement_warnings(pl(["model: the move passes the joint limit of x"], 0.02))
    assert len(out) == 1 and "1 of 4 waypoints out of reach" in out[0]
    assert "joint limit of x" in out[0]
    close = placement_warnings(pl([], 0.079))
    assert len(close) == 1 and "within 0.079 rad of a joint limit" in close[0]
    assert placement_warnings(pl([], DEFAULT_MARGIN)) == []


def test_place_centre_writes_centred_on_the_pom():
    res = run("I", *FAST, "--seed", "2", "--place", "centre", "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["placement"] == {"mode": "centre"}


def test_log_has_waypoints_pen_events_and_stays_in_window(letter_i):
    log_path, _, s = letter_i
    log = read_log(log_path)
    assert not log.recovered
    assert len(log.waypoints_in_hand) == s["waypoints"]
    kinds = [e["kind"] for _, e in log.events]
    # one stroke: pen up into it, pen down at its start, pen up at the end
    assert kinds.count("pen_up") == 2 and kinds.count("pen_down") == 1
    t0, lo, hi = _write_start(log)
    hand = load_hand("model_o")
    fi = [log.motor_names.index(m) for m in hand.finger_motor]
    after = log.motor_command_t >= t0
    cmds = log.motor_command[after][:, fi]
    assert len(cmds) == sum(w["iterations"] for w in s["per_waypoint"]) > 0
    assert np.all(cmds >= lo - 1e-9) and np.all(cmds <= hi + 1e-9)
    np.testing.assert_allclose(hi - lo, 2.0, atol=1e-12)       # --window 1.0 default
    # the tracker's estimate after every writing move
    assert int(np.sum(log.estimate_t >= t0)) == len(cmds)


def test_plot_written(letter_i):
    _, png, s = letter_i
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert s["plot"] == str(png)


def test_multi_stroke_text_pen_events_and_window(tmp_path):
    log_path = tmp_path / "t.mcap"
    # Hershey "T": two strokes; a small window, which the loop must never leave
    res = run("T", *FAST, "--seed", "4", "--window", "0.3", "--height", "0.01", "--json",
              "-o", str(log_path))
    assert res.exit_code == 0, res.output
    s = json.loads(res.stdout)
    pen_up = [w["pen_up"] for w in s["per_waypoint"]]
    assert sum(pen_up) == 2 and pen_up[0]
    log = read_log(log_path)
    kinds = [e["kind"] for _, e in log.events]
    assert kinds.count("pen_up") == 3 and kinds.count("pen_down") == 2
    t0, lo, hi = _write_start(log)
    hand = load_hand("model_o")
    fi = [log.motor_names.index(m) for m in hand.finger_motor]
    cmds = log.motor_command[log.motor_command_t >= t0][:, fi]
    assert np.all(cmds >= lo - 1e-9) and np.all(cmds <= hi + 1e-9)
    for w in s["per_waypoint"]:
        assert w["reached"] or w["reason"]            # never silently dropped


def test_ctrl_c_closes_the_log_and_exits_130(tmp_path, monkeypatch):
    from handcli.run import write as writing

    real = writing.WriteSession.execute
    calls = {"n": 0}

    def execute(self, du):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(self, du)

    monkeypatch.setattr(writing.WriteSession, "execute", execute)
    log_path = tmp_path / "int.mcap"
    res = run("I", *FAST, "--seed", "2", "-o", str(log_path))
    assert res.exit_code == 130
    assert "interrupted" in res.stderr
    log = read_log(log_path)
    assert not log.recovered                      # closed properly (summary + footer)
    texts = [e.get("text") for _, e in log.events if e["kind"] == "note"]
    assert "write: interrupted" in texts


@pytest.mark.parametrize("args,needle", [
    (["", "--sim"], "TEXT"),
    (["   ", "--sim"], "TEXT"),
    (["I", "--sim", "--controller", "pid"], "--controller"),
    (["I", "--sim", "--max-iter", "0"], "--max-iter"),
    (["I", "--sim", "--spacing", "0"], "--spacing"),
    (["I", "--sim", "--spacing", "-0.006"], "--spacing"),
    (["I", "--sim", "--height", "0"], "--height"),
    (["I", "--sim", "--window", "0"], "--window"),
    (["I", "--sim", "--estimate", "est.npz"], "--estimate"),
    (["I", "--sim", "--port", "virtual", "--camera", "virtual"], "--sim"),
    (["I", "--sim", "--place", "left"], "--place"),
])
def test_bad_input_exit_2_one_line(args, needle):
    res = run(*args)
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("handcli: error:") and needle in lines[0]


def test_existing_output_refused(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"")
    res = run("I", "--sim", "-o", str(p))
    assert res.exit_code == 2 and "exists" in res.stderr
