"""The live 3-D view (handcli.run.view, --view, handcli view LOG): a WebSocket client of
the Foxglove protocol subscribes to every advertised channel and decodes each message
with the schema its channel advertised; the run's result is the same with the view, and
a viewer that leaves does not stop it; bad input is one line."""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from handcli.description import load_hand
from handcli.errors import InputError
from handcli.estimation.filter import FilterSettings
from handcli.logs import schema as S
from handcli.model import se3
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.kinematics import contacts
from handcli.run.online import estimate_online
from handcli.run.policy import TwiddleSettings
from handcli.run.recorder import NullRecorder
from handcli.run.view import (
    CANDIDATES,
    ITERATION,
    ITERATION_SCHEMA,
    PARTICLES,
    TRUTH_PREFIX,
    LiveView,
    TeeRecorder,
    live_view,
)
from handcli.sim.world import SimWorld
from handcli.viz.urdf import hand_urdf

pytest.importorskip("foxglove")
pytest.importorskip("websockets")
pytest.importorskip("google.protobuf")
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _foxglove_client import Client

pytestmark = pytest.mark.long

REPO = Path(__file__).resolve().parents[1]
T42_LOG = REPO / "sample_logs" / "t42_MC.mcap"


def _pose(tr) -> np.ndarray:
    t, r = tr.transform.translation, tr.transform.rotation
    return se3.pose_from_pq([t.x, t.y, t.z], [r.x, r.y, r.z, r.w])


def _run(hand, recorder, seed: int = 4, steps: int = 3):
    world = SimWorld(hand, "MC", seed=seed)
    return estimate_online(world, FilterSettings(n_particles=300), np.random.default_rng(seed),
                           recorder, twiddle=TwiddleSettings(max_steps=steps),
                           stop_at_convergence=False)


def test_a_run_streams_hands_particles_candidates_and_the_table() -> None:
    """In process: every channel that the run advertised gets messages that decode with
    its advertised schema; the last estimate's /tf composes into the kinematics'
    contacts; the particle cloud is G_i inv(G(mean)) pom (float32); the table rows
    follow the JSON schema; the result is bit for bit the one without a view."""
    import jsonschema

    hand = load_hand("t42")
    plain = _run(hand, NullRecorder())
    view = LiveView(hand, 0)
    client = Client(view.port)
    assert client.connected.wait(20)
    view.wait_for_viewer(10, settle=0.3)
    captured: dict = {}

    class Spy(TeeRecorder):      # keeps what the view was given, to check its output
        def filter_state(self, t_ns, pf, mean, rec, status, phase="estimate"):
            captured["particles"] = (pf.smc.state["G"].copy(), pf.weights.copy(),
                                     np.array(mean))
            super().filter_state(t_ns, pf, mean, rec, status, phase)

        def pom_tag(self, t_ns, pose):
            captured["pom"] = np.array(pose)
            super().pom_tag(t_ns, pose)

    with view:
        res = _run(hand, Spy(NullRecorder(), view))
        view.drain()
        time.sleep(0.3)
    got = client.close()
    assert not got.errors and view.broken is None
    np.testing.assert_array_equal(res.mean, plain.mean)
    np.testing.assert_array_equal(res.std, plain.std)
    assert res.iterations == plain.iterations
    topics = {ch["topic"] for ch in got.channels.values()}
    assert {"/robot_description", "/tf", "/tf_static", "/handcli/pom_tag", PARTICLES,
            CANDIDATES, ITERATION, "/handcli/robot_description_truth"} <= topics
    for topic in topics:
        assert got.messages.get(topic), f"no message on {topic}"
    assert got.messages["/robot_description"][-1][1].data == hand_urdf(hand)
    assert got.times and got.times == sorted(got.times)
    # the last estimate's joint frames, with the fixed ones, give the contacts
    static = {tr.child_frame_id: (tr.header.frame_id, _pose(tr))
              for _, m in got.messages["/tf_static"] for tr in m.transforms}
    est_tf = [m for _, m in got.messages["/tf"]
              if not m.transforms[0].child_frame_id.startswith("truth/")]
    frames = {**static, **{tr.child_frame_id: (tr.header.frame_id, _pose(tr))
                           for tr in est_tf[-1].transforms}}

    def in_hand(frame: str) -> np.ndarray:
        T = np.eye(4)
        while frame != "hand":
            parent, X = frames[frame]
            T, frame = X @ T, parent
        return T

    p = contacts(hand, res.mean[None])[0]
    got_p = np.array([in_hand(f"contact_{n + 1}")[:3, 3] for n in range(hand.n_contacts)])
    np.testing.assert_allclose(got_p, p, rtol=0, atol=1e-9)
    cam = static["camera"][1]
    # the particle cloud of the last step (at most MAX_POINTS of them: all 300 here)
    G, w, mean = captured["particles"]
    pom = cam @ captured["pom"]
    G_mean = grasp_frames_of(hand, mean[None])[0]
    expect = (G @ np.linalg.inv(G_mean) @ pom)[:, :3, 3]
    cloud = got.messages[PARTICLES][-1][1]
    assert cloud.frame_id == "hand" and [f.name for f in cloud.fields] == \
        ["x", "y", "z", "weight"]
    pts = np.frombuffer(cloud.data, dtype="<f4").reshape(-1, 4)
    np.testing.assert_allclose(pts[:, :3], expect, rtol=0, atol=1e-6)
    np.testing.assert_allclose(pts[:, 3], w / w.max(), rtol=1e-6, atol=1e-7)
    spheres = got.messages[CANDIDATES][-1][1].entities[0].spheres
    assert len(spheres) >= 2
    rows = [m for _, m in got.messages[ITERATION]]
    for m in rows:
        jsonschema.validate(m, ITERATION_SCHEMA)
    assert [r["iteration"] for r in rows[-1]["rows"]] == [1, 2, 3]
    assert rows[-1]["max_std_rad"] == pytest.approx(res.per_iteration[-1].max_std)


def test_a_viewer_that_leaves_does_not_stop_the_run() -> None:
    hand = load_hand("t42")
    plain = _run(hand, NullRecorder(), seed=5, steps=2)
    with live_view(True, hand, 0, quiet=True) as view:
        client = Client(view.port, stop_after=3)
        assert client.connected.wait(20)
        view.wait_for_viewer(10, settle=0.2)
        res = _run(hand, TeeRecorder(NullRecorder(), view), seed=5, steps=2)
        client.thread.join(10)
        assert not client.thread.is_alive()           # it left after 3 messages
        assert view.broken is None
    np.testing.assert_array_equal(res.mean, plain.mean)


def test_a_viewer_that_connects_after_the_last_step_gets_the_hand_where_it_is() -> None:
    """Every frame of the run is posted before any client exists; a client that then
    subscribes receives the latest estimate's and truth's /tf (not only the latched
    URDF), and closing the view waits for that resend."""
    hand = load_hand("t42")
    c_est = np.full(hand.d_c, 0.3)
    c_true = c_est + 0.05
    view = LiveView(hand, 0)
    with view:
        view.camera_in_hand(1, np.eye(4))
        view.joint_truth(5, hand.joint_names, c_true - 0.1)     # superseded
        view.joint_truth(10, hand.joint_names, c_true)
        view.joint_estimate(10, hand.joint_names, c_est, np.full_like(c_est, 0.01))
        view.flush()
        assert view.drain()
        assert not view.published.get(S.TF)                      # nobody listened
        client = Client(view.port)
        assert client.connected.wait(20)
        assert view.wait_for_viewer(20, settle=0.0)
        deadline = time.monotonic() + 20
        while len(client.got.messages.get("/tf", [])) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
    got = client.close()
    assert not got.errors
    tf = got.messages["/tf"]
    truth = [m for _, m in tf if m.transforms[0].child_frame_id.startswith("truth/")]
    est = [m for _, m in tf if not m.transforms[0].child_frame_id.startswith("truth/")]
    assert len(truth) == 1 and len(est) == 1
    want_truth = view.frames.all(c_true, None, TRUTH_PREFIX)
    got_truth = {tr.child_frame_id: _pose(tr) for tr in truth[0].transforms}
    for _, child, p, q in want_truth:
        np.testing.assert_allclose(got_truth[child], se3.pose_from_pq(p, q), atol=1e-12)
    assert all(tr.header.stamp.sec * 10**9 + tr.header.stamp.nanosec == 10
               for tr in est[0].transforms)


def test_missing_sdk_is_one_line_naming_the_package(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "foxglove", None)     # import foxglove -> ImportError
    hand = load_hand("t42")
    with pytest.raises(InputError) as err:
        LiveView(hand, 0)
    msg = str(err.value)
    assert "foxglove-sdk" in msg and "\n" not in msg
    # through the command line: exit 2 before anything runs
    from typer.testing import CliRunner

    from handcli.cli.app import app

    r = CliRunner().invoke(app, ["estimate", "--sim", "--hand", "t42", "--view",
                                 "--view-port", "0", "--max-steps", "1"])
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "foxglove-sdk" in lines[0]


def _cli(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "handcli", *args], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _port_from_stderr(proc: subprocess.Popen, lines: list[str]) -> int:
    """Read stderr until the 'live view on ws://127.0.0.1:PORT' line (rest in a thread)."""
    for line in proc.stderr:
        lines.append(line)
        m = re.search(r"live view on ws://127\.0\.0\.1:(\d+)", line)
        if m:
            threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True).start()
            return int(m.group(1))
    raise AssertionError("no live view line on stderr: " + "".join(lines))


def test_estimate_sim_view_in_a_subprocess_exits_0_with_the_same_result() -> None:
    """``estimate --sim --view --view-port 0 --view-wait``: the run waits for the client,
    which then receives and decodes messages on every advertised channel (however late
    it connects); the command exits 0 and prints the same estimate as the same command
    without --view."""
    args = ["estimate", "--sim", "--hand", "t42", "--object", "MC", "--seed", "2",
            "--max-steps", "12", "--json", "-q"]
    proc = _cli(*args, "--view", "--view-port", "0", "--view-wait")
    err: list[str] = []
    port = _port_from_stderr(proc, err)
    client = Client(port)
    out, _ = proc.communicate(timeout=600)
    got = client.close()
    assert proc.returncode == 0, "".join(err)
    assert not got.errors
    for ch in got.channels.values():
        assert got.messages.get(ch["topic"]), f"no message on {ch['topic']}"
    plain = subprocess.run([sys.executable, "-m", "handcli", *args], cwd=REPO,
                           capture_output=True, text=True, timeout=600)
    assert plain.returncode == 0, plain.stderr
    a, b = json.loads(out), json.loads(plain.stdout)
    for d in (a, b):
        d.pop("elapsed_s")
    assert a == b


def test_view_replays_every_step_of_a_sample_log() -> None:
    """``handcli view LOG --speed 0``: once the viewer subscribes, one estimate /tf per
    recorded step and one table row per estimate reach it; the command exits 0."""
    proc = _cli("view", str(T42_LOG), "--speed", "0", "--view-port", "0", "--json")
    err: list[str] = []
    port = _port_from_stderr(proc, err)
    client = Client(port)
    out, _ = proc.communicate(timeout=300)
    got = client.close()
    assert proc.returncode == 0, "".join(err)
    summary = json.loads(out)
    assert summary["steps"] == summary["estimates"] == 30
    est = [m for _, m in got.messages["/tf"]
           if not m.transforms[0].child_frame_id.startswith("truth/")]
    assert len(est) == 30
    assert [r["iteration"] for r in got.messages[ITERATION][-1][1]["rows"]] == \
        list(range(1, 31))
    assert got.messages["/handcli/pom_tag"] and got.messages["/handcli/robot_description_truth"]


def test_a_port_in_use_is_one_line_naming_it() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        for args in (["view", str(T42_LOG), "--no-wait"],
                     ["estimate", "--sim", "--hand", "t42", "--view"]):
            r = subprocess.run([sys.executable, "-m", "handcli", *args, "--view-port",
                                str(port)], cwd=REPO, capture_output=True, text=True,
                               timeout=300)
            assert r.returncode == 2, r.stderr
            lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
            assert len(lines) == 1 and str(port) in lines[0], r.stderr


def test_view_port_needs_view_and_a_port_number() -> None:
    from typer.testing import CliRunner

    from handcli.cli.app import app

    for args in (["estimate", "--sim", "--view-port", "9000"],
                 ["estimate", "--sim", "--view", "--view-port", "70000"],
                 ["estimate", "--sim", "--view-wait"],
                 ["view", str(T42_LOG), "--speed", "-1"]):
        r = CliRunner().invoke(app, args)
        assert r.exit_code == 2, (args, r.output)
        lines = [ln for ln in r.output.splitlines() if ln.strip()]
        assert len(lines) == 1
        if "--view-wait" in args:
            assert "--view-wait: only with --view" in lines[0]


@pytest.mark.parametrize("command", [
    ["twiddle", "--sim", "--hand", "t42", "--object", "MC", "--steps", "3"],
    ["track", "--sim", "--steps", "3", "--json", "-q"],
    ["write", "--sim", "--hand", "t42", "l", "--seed", "1", "--json", "-q"],
], ids=["twiddle", "track", "write"])
def test_view_on_twiddle_track_and_write(tmp_path: Path, command: list[str]) -> None:
    """Each command with --view exits 0 and streams the hands; write also the waypoints
    and the pen path; twiddle's log is the same as without --view."""
    args = list(command)
    if command[0] == "twiddle":
        args += ["-o", str(tmp_path / "view.mcap")]
    proc = _cli(*args, "--view", "--view-port", "0")
    err: list[str] = []
    port = _port_from_stderr(proc, err)
    client = Client(port)
    proc.communicate(timeout=600)
    got = client.close()
    assert proc.returncode == 0, "".join(err)
    assert not got.errors and got.messages.get("/tf") and got.messages.get("/robot_description")
    if command[0] == "write":
        from handcli.run.view import PATH

        lines = got.messages[PATH][-1][1].entities[0].lines
        assert len(lines[0].points) == 3                  # the letter's waypoints
        assert len(lines) >= 2 and all(len(ln.points) >= 2 for ln in lines)
    if command[0] == "twiddle":
        from handcli.logs.reader import read_log

        plain = tmp_path / "plain.mcap"
        r = subprocess.run([sys.executable, "-m", "handcli", *command, "-o", str(plain)],
                           cwd=REPO, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        a, b = read_log(tmp_path / "view.mcap"), read_log(plain)
        np.testing.assert_array_equal(a.motor_command, b.motor_command)
        np.testing.assert_array_equal(a.pom_in_camera, b.pom_in_camera)
        assert a.message_count == b.message_count
