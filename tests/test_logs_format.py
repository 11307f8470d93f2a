"""handcli MCAP logs: write -> read round trip, steps(), interop with mcap_ros2 and rosbags.

Oracles: the input data itself (round trip), mcap_ros2's generic CDR codec (its
DecoderFactory on our files, its encoder against ours byte for byte), rosbags' own
CDR parser and its built-in ROS 2 Humble type store (our .msg text must define the
standard types).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from handcli.errors import InputError, LogFormatError
from handcli.logs import schema as S
from handcli.logs.reader import read_log
from handcli.logs.writer import LogWriter
from handcli.model import se3

MOTORS = ["abduction", "right", "left", "thumb"]
JOINTS = ["right_proximal", "right_distal", "left_proximal", "left_distal",
          "thumb_proximal", "thumb_distal"]
HAND_YAML = "name: model_o\nfingers: []  # test stand-in\n"
EPOCH = 1_700_000_000_123_456_789  # a live-looking UNIX epoch in ns


def random_pose(rng: np.random.Generator, scale: float = 0.3) -> np.ndarray:
    return se3.make_pose(Rotation.random(random_state=rng).as_matrix(), rng.normal(0, scale, 3))


def make_data(rng: np.random.Generator, steps: int = 12, frames: int = 6,
              t0: int = 0) -> dict:
    """Made-up twiddle data: per step a command, settle, frames, motor readings, truth."""
    d: dict = {"cmd": [], "state": [], "pom": [], "palm": [], "truth": [], "est": [],
               "wp": [], "events": [], "order": []}
    t = t0
    d["camera_in_hand"] = (t, random_pose(rng))
    d["order"].append("camera_in_hand")
    for k in range(-1, steps):
        if k >= 0:
            d["events"].append((t, "step", {"index": k}))
            d["order"].append("event")
            d["cmd"].append((t, rng.uniform(-1, 1, len(MOTORS))))
            d["order"].append("cmd")
            t += 40_000_000
            d["events"].append((t, "settled", {}))
            d["order"].append("event")
        for _ in range(frames):
            t += 33_333_333
            d["pom"].append((t, random_pose(rng)))
            d["palm"].append((t, random_pose(rng)))
            d["state"].append((t, rng.normal(size=len(MOTORS)), rng.normal(size=len(MOTORS)),
                               rng.normal(size=len(MOTORS))))
            d["order"] += ["pom", "palm", "state"]
        d["truth"].append((t, rng.uniform(0, 1.5, len(JOINTS))))
        d["est"].append((t, rng.uniform(0, 1.5, len(JOINTS)), rng.uniform(0, 0.1, len(JOINTS))))
        d["wp"].append((t, random_pose(rng, 0.05)))
        d["order"] += ["truth", "est", "wp"]
    d["events"].append((t, "note", {"text": "done \u2713", "nested": {"a": [1, 2.5, None]}}))
    d["order"].append("event")
    return d


def write_data(path: Path, d: dict, **kw) -> None:
    it = {key: iter(d[key]) for key in ("cmd", "state", "pom", "palm", "truth", "est", "wp",
                                         "events")}
    kw.setdefault("hand_yaml", HAND_YAML)
    with LogWriter(path, **kw) as w:
        for kind in d["order"]:
            if kind == "camera_in_hand":
                w.camera_in_hand(*d["camera_in_hand"])
            elif kind == "cmd":
                t, u = next(it["cmd"])
                w.motor_command(t, MOTORS, u)
            elif kind == "state":
                t, p, v, e = next(it["state"])
                w.motor_state(t, MOTORS, p, v, e)
            elif kind == "pom":
                w.pom_tag(*next(it["pom"]))
            elif kind == "palm":
                w.palm_tag(*next(it["palm"]))
            elif kind == "truth":
                t, c = next(it["truth"])
                w.joint_truth(t, JOINTS, c)
            elif kind == "est":
                t, m, s = next(it["est"])
                w.joint_estimate(t, JOINTS, m, s)
            elif kind == "wp":
                w.waypoint(*next(it["wp"]))
            elif kind == "event":
                t, k, fields = next(it["events"])
                w.event(t, k, **fields)


def _times(items: list) -> np.ndarray:
    return np.array([x[0] for x in items], dtype=np.int64)


@pytest.fixture(params=[0, EPOCH], ids=["sim-time", "epoch"])
def written(request, tmp_path: Path, rng: np.random.Generator):
    d = make_data(rng, t0=request.param)
    path = tmp_path / "run.mcap"
    write_data(path, d, metadata={"object": "C", "seed": "1"},
               command_line=["handcli", "twiddle", "--sim"], calibration_yaml="zero: [0, 1]\n",
               sim_model={"tag_sigma_m": 5e-4, "pulley_scale": [1.05, 0.97]}, chunk_size=2048)
    return path, d


# --- round trip -------------------------------------------------------------------------


def test_round_trip_every_topic(written) -> None:
    path, d = written
    log = read_log(path)
    assert not log.recovered and log.recovery_note == ""
    assert log.chunk_count > 3  # a multi-chunk file
    assert log.profile == "ros2"
    # motor commands: exact (float64 is stored as is)
    assert log.motor_names == MOTORS
    np.testing.assert_array_equal(log.motor_command_t, _times(d["cmd"]))
    np.testing.assert_array_equal(log.motor_command, np.array([c for _, c in d["cmd"]]))
    # motor readings
    np.testing.assert_array_equal(log.motor_state_t, _times(d["state"]))
    for i, name in ((1, "position"), (2, "velocity"), (3, "effort")):
        np.testing.assert_array_equal(getattr(log, f"motor_state_{name}"),
                                      np.array([x[i] for x in d["state"]]))
    # poses to 1e-12 through (p, quaternion)
    for t_attr, attr, key in (("pom_t", "pom_in_camera", "pom"),
                              ("palm_t", "palm_in_camera", "palm"),
                              ("waypoint_t", "waypoints_in_hand", "wp")):
        np.testing.assert_array_equal(getattr(log, t_attr), _times(d[key]))
        np.testing.assert_allclose(getattr(log, attr), np.array([x[1] for x in d[key]]),
                                   atol=1e-12, rtol=0)
    np.testing.assert_allclose(log.camera_in_hand, d["camera_in_hand"][1], atol=1e-12, rtol=0)
    assert log.camera_in_hand_t.tolist() == [d["camera_in_hand"][0]]
    # truth and estimate
    assert log.joint_names == JOINTS and log.estimate_names == JOINTS and log.has_truth
    np.testing.assert_array_equal(log.truth_t, _times(d["truth"]))
    np.testing.assert_array_equal(log.truth, np.array([c for _, c in d["truth"]]))
    np.testing.assert_array_equal(log.estimate_mean, np.array([m for _, m, _ in d["est"]]))
    np.testing.assert_array_equal(log.estimate_std, np.array([s for _, _, s in d["est"]]))
    # events: JSON with kind first, other fields as given (None stays None)
    assert [(t, e) for t, e in log.events] == [
        (t, {"kind": k, **f}) for t, k, f in d["events"]]
    # counts and times
    assert log.topic_counts[S.POM_TAG] == len(d["pom"])
    assert log.message_count == len(d["order"])
    assert log.start_ns == d["camera_in_hand"][0]
    assert log.end_ns == max(x[0] for key in ("pom", "events", "wp") for x in d[key])


def test_self_contained_metadata_and_attachments(written) -> None:
    path, _ = written
    log = read_log(path)
    assert log.hand_yaml == HAND_YAML and log.hand_name == "model_o"
    assert log.calibration_yaml == "zero: [0, 1]\n"
    assert log.sim_model == {"tag_sigma_m": 5e-4, "pulley_scale": [1.05, 0.97]}
    assert log.command_line == ["handcli", "twiddle", "--sim"]
    meta = log.metadata["handcli"]
    import handcli

    assert meta["tool_version"] == handcli.__version__
    assert meta["format"] == S.FORMAT_NAME and meta["simulated"] == "true"
    assert log.metadata["run"] == {"object": "C", "seed": "1"}
    assert json.loads(log.metadata["sim_model"]["pulley_scale"]) == [1.05, 0.97]


def test_attach_and_add_metadata_mid_run(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    blob = bytes(range(256)) * 3
    with LogWriter(path, hand_yaml="name: t42\n", chunk_size=256) as w:
        for k in range(20):
            w.motor_command(k, ["a", "b"], [k, -k])
            w.pom_tag(k, np.eye(4))
        w.attach("frame.png", blob, "image/png")
        w.add_metadata("tuning", {"sigma": "0.01"})
    log = read_log(path)
    assert log.attachments["frame.png"] == blob
    assert log.metadata["tuning"] == {"sigma": "0.01"}
    assert log.hand_name == "t42" and len(log.motor_command_t) == 20
    assert not log.has_truth and log.sim_model is None


# --- steps() ------------------------------------------------------------------------


def test_steps_group_by_command_and_settled_event(tmp_path: Path) -> None:
    """A hand-made log whose step contents are known by construction."""
    path = tmp_path / "s.mcap"
    P = [se3.make_pose(np.eye(3), [i * 0.01, 0, 0]) for i in range(20)]
    with LogWriter(path, hand_yaml="name: x\n") as w:
        w.motor_state(0, ["m"], [0.25], [0], [0])
        w.joint_truth(0, ["j"], [0.5])
        w.pom_tag(1, P[0])                      # initial frame
        w.palm_tag(1, P[1])
        w.motor_command(10, ["m"], [0.3])        # step 0, with a settled event
        w.pom_tag(11, P[2])                      # before settled: not usable
        w.event(12, "settled")
        w.pom_tag(13, P[3])
        w.pom_tag(14, P[4])
        w.joint_truth(14, ["j"], [0.6])
        w.motor_state(14, ["m"], [0.29], [0], [0.1])
        w.motor_command(20, ["m"], [0.2])        # step 1: no settled event, no truth
        w.pom_tag(20, P[5])                      # same stamp as the command, written after
        w.pom_tag(21, P[6])
        w.motor_command(30, ["m"], [0.1])        # step 2: nothing observed
        w.motor_command(40, ["m"], [0.0])        # step 3: settled twice, truth after frames
        w.event(41, "settled")
        w.pom_tag(42, P[7])
        w.event(43, "settled")
        w.pom_tag(44, P[8])
        w.joint_truth(45, ["j"], [0.9])
    log = read_log(path)
    init = log.initial()
    assert init.index == -1 and init.u.tolist() == [0.25] and init.truth.tolist() == [0.5]
    np.testing.assert_allclose(init.frames_in_camera, [P[0]], atol=1e-15)
    np.testing.assert_allclose(init.palm_in_camera, [P[1]], atol=1e-15)

    steps = log.steps()
    assert [s.index for s in steps] == [0, 1, 2, 3]
    assert [s.t_ns for s in steps] == [10, 20, 30, 40]
    assert [s.t_end_ns for s in steps] == [20, 30, 40, 45]
    assert [s.u.tolist() for s in steps] == [[0.3], [0.2], [0.1], [0.0]]
    assert [s.settled for s in steps] == [True, False, False, True]
    assert steps[0].frames_t.tolist() == [13, 14]
    np.testing.assert_allclose(steps[0].frames_in_camera, [P[3], P[4]], atol=1e-15)
    assert steps[0].truth.tolist() == [0.6] and steps[0].motor_position.tolist() == [0.29]
    assert steps[1].frames_t.tolist() == [20, 21]
    assert steps[1].truth.tolist() == [0.6]  # carried from before: last truth at or before
    assert steps[1].motor_position is None and steps[1].palm_t.size == 0
    assert steps[2].frames_in_camera.shape == (0, 4, 4)
    assert steps[3].frames_t.tolist() == [42, 44]  # after the first settled event
    assert steps[3].truth.tolist() == [0.9]
    assert [e["kind"] for _, e in steps[3].events] == ["settled", "settled"]


def test_steps_of_generated_run(written) -> None:
    path, d = written
    log = read_log(path)
    steps = log.steps()
    assert len(steps) == len(d["cmd"])
    frames = 6
    for k, s in enumerate(steps):
        np.testing.assert_array_equal(s.u, d["cmd"][k][1])
        want = d["pom"][(k + 1) * frames:(k + 2) * frames]
        np.testing.assert_array_equal(s.frames_t, _times(want))
        np.testing.assert_allclose(s.frames_in_camera, [p for _, p in want], atol=1e-12)
        np.testing.assert_array_equal(s.truth, d["truth"][k + 1][1])
        assert s.settled
    assert log.initial().frames_t.tolist() == _times(d["pom"][:frames]).tolist()


# --- interop ------------------------------------------------------------------------


def test_mcap_ros2_decoder_reads_every_message(written) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path, d = written
    got: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema, channel, message, ros in reader.iter_decoded_messages(log_time_order=False):
            assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
            assert "offered_qos_profiles" in channel.metadata
            got.setdefault(channel.topic, []).append((message.log_time, ros))
    cmds = got[S.MOTOR_COMMAND]
    assert len(cmds) == len(d["cmd"])
    for (t, ros), (t0, u) in zip(cmds, d["cmd"], strict=True):
        assert t == t0 == ros.header.stamp.sec * 10**9 + ros.header.stamp.nanosec
        assert list(ros.name) == MOTORS and list(ros.position) == u.tolist()
        assert list(ros.velocity) == [] and list(ros.effort) == []
    for (t, ros), (t0, T) in zip(got[S.POM_TAG], d["pom"], strict=True):
        assert t == t0
        assert ros.header.frame_id == "camera"
        p, q = ros.pose.position, ros.pose.orientation
        T2 = se3.pose_from_pq([p.x, p.y, p.z], [q.x, q.y, q.z, q.w])
        np.testing.assert_allclose(T2, T, atol=1e-12)
    (t, tf), = got[S.CAMERA_IN_HAND]
    (x,) = tf.transforms
    assert (x.header.frame_id, x.child_frame_id) == ("hand", "camera")
    tr, rot = x.transform.translation, x.transform.rotation
    np.testing.assert_allclose(
        se3.pose_from_pq([tr.x, tr.y, tr.z], [rot.x, rot.y, rot.z, rot.w]),
        d["camera_in_hand"][1], atol=1e-12)
    for (_, ros), (_, m, s) in zip(got[S.JOINT_ESTIMATE], d["est"], strict=True):
        assert list(ros.position) == m.tolist() and list(ros.velocity) == s.tolist()
    kinds = [json.loads(ros.data)["kind"] for _, ros in got[S.EVENT]]
    assert kinds == [k for _, k, _ in d["events"]]


def test_rosbags_anyreader_opens_bare_mcap(written) -> None:
    from rosbags.highlevel import AnyReader

    path, d = written
    with AnyReader([path]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert set(conns) == set(S.TOPICS)
        for topic, spec in S.TOPICS.items():
            assert conns[topic].msgtype == spec.msgtype
            (qos,) = conns[topic].ext.offered_qos_profiles
            assert qos.durability.name == ("TRANSIENT_LOCAL" if spec.latched else "VOLATILE")
            assert qos.reliability.name == "RELIABLE" and qos.history.name == "KEEP_LAST"
        assert conns[S.POM_TAG].msgcount == len(d["pom"])
        states = [reader.deserialize(raw, c.msgtype)
                  for c, _, raw in reader.messages(connections=[conns[S.MOTOR_STATE]])]
        truth = [(t, reader.deserialize(raw, c.msgtype))
                 for c, t, raw in reader.messages(connections=[conns[S.JOINT_TRUTH]])]
    assert len(states) == len(d["state"])
    for m, (_, p, v, e) in zip(states, d["state"], strict=True):
        np.testing.assert_array_equal(m.position, p)
        np.testing.assert_array_equal(m.velocity, v)
        np.testing.assert_array_equal(m.effort, e)
    assert [t for t, _ in truth] == _times(d["truth"]).tolist()
    np.testing.assert_array_equal(truth[-1][1].position, d["truth"][-1][1])


@pytest.mark.parametrize("msgtype", sorted(S.MSGDEFS))
def test_msgdefs_are_the_standard_ros2_types(msgtype: str) -> None:
    """Our .msg text defines exactly the types of rosbags' ROS 2 Humble store (same hash)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    humble = get_typestore(Stores.ROS2_HUMBLE)
    ours = get_typestore(Stores.EMPTY)
    types = get_types_from_msg(S.MSGDEFS[msgtype], msgtype)
    ours.register(types)
    for name, fields in types.items():
        assert humble.fielddefs[name][1] == fields[1], name
    assert ours.hash_rihs01(msgtype) == humble.hash_rihs01(msgtype)


def _random_name(rng: np.random.Generator) -> str:
    letters = list("abcxyz_0123\u00e9\u00fc\u2713")
    return "".join(rng.choice(letters, size=rng.integers(0, 9)))


def test_cdr_codec_matches_mcap_ros2_and_rosbags(rng: np.random.Generator) -> None:
    """Byte-identical to mcap_ros2's generic encoder; decodes rosbags' serializer output."""
    from mcap_ros2._dynamic import serialize_dynamic
    from rosbags.typesys import Stores, get_typestore

    enc = {t: serialize_dynamic(t, S.MSGDEFS[t])[t] for t in S.MSGDEFS}
    store = get_typestore(Stores.ROS2_HUMBLE)
    Time = store.types["builtin_interfaces/msg/Time"]
    Header = store.types["std_msgs/msg/Header"]
    JointState = store.types["sensor_msgs/msg/JointState"]
    for _ in range(50):
        t = int(rng.integers(0, 2**31 * 10**9))
        sec, nsec = divmod(t, 10**9)
        frame = _random_name(rng)
        n = int(rng.integers(0, 5))
        names = [_random_name(rng) for _ in range(n)]
        pos = rng.normal(size=n).tolist()
        vel = rng.normal(size=n).tolist() if rng.random() < 0.5 else []
        eff = rng.normal(size=n).tolist() if rng.random() < 0.5 else []
        hdr = {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame}
        ours = S.encode_joint_state(t, names, pos, vel, eff, frame_id=frame)
        assert ours == enc[S.JOINT_STATE]({"header": hdr, "name": names, "position": pos,
                                           "velocity": vel, "effort": eff})
        assert S.decode_joint_state(ours) == (t, frame, names, tuple(pos), tuple(vel),
                                              tuple(eff))
        rb = store.serialize_cdr(JointState(
            header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=frame), name=names,
            position=np.array(pos, float), velocity=np.array(vel, float),
            effort=np.array(eff, float)), S.JOINT_STATE)
        assert S.decode_joint_state(bytes(rb)) == (t, frame, names, tuple(pos), tuple(vel),
                                                   tuple(eff))
        p, q = rng.normal(size=3).tolist(), rng.normal(size=4).tolist()
        ours = S.encode_pose_stamped(t, frame, p, q)
        pose = {"position": dict(zip("xyz", p, strict=True)),
                "orientation": dict(zip("xyzw", q, strict=True))}
        assert ours == enc[S.POSE_STAMPED]({"header": hdr, "pose": pose})
        assert S.decode_pose_stamped(ours) == (t, frame, tuple(p), tuple(q))
        child = _random_name(rng)
        ours = S.encode_tf_message([(t, frame, child, p, q), (t + 1, child, frame, q[:3], q)])
        tf = [{"header": hdr, "child_frame_id": child,
               "transform": {"translation": pose["position"], "rotation": pose["orientation"]}},
              {"header": {"stamp": dict(zip(("sec", "nanosec"), divmod(t + 1, 10**9),
                                            strict=True)), "frame_id": child},
               "child_frame_id": frame,
               "transform": {"translation": dict(zip("xyz", q[:3], strict=True)),
                             "rotation": pose["orientation"]}}]
        assert ours == enc[S.TF_MESSAGE]({"transforms": tf})
        assert S.decode_tf_message(ours)[1] == (t + 1, child, frame, tuple(q[:3]), tuple(q))
        text = json.dumps({"kind": frame})
        assert S.encode_string(text) == enc[S.STRING]({"data": text})
        assert S.decode_string(S.encode_string(text)) == text


def test_reads_a_log_written_by_mcap_ros2_writer(tmp_path: Path) -> None:
    """Another writer of the same topics (mcap_ros2's Writer, no QoS metadata) reads too."""
    from mcap_ros2.writer import Writer

    path = tmp_path / "other.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        js = w.register_msgdef(S.JOINT_STATE, S.MSGDEFS[S.JOINT_STATE])
        ps = w.register_msgdef(S.POSE_STAMPED, S.MSGDEFS[S.POSE_STAMPED])
        hdr = {"stamp": {"sec": 1, "nanosec": 5}, "frame_id": ""}
        w.write_message(S.MOTOR_COMMAND, js, {"header": hdr, "name": ["a"], "position": [0.5]},
                        log_time=1_000_000_005)
        w.write_message(S.POM_TAG, ps, {"header": {**hdr, "frame_id": "camera"}, "pose": {
            "position": {"x": 0.1, "y": 0.2, "z": 0.3},
            "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}}, log_time=1_000_000_006)
        w.finish()
    log = read_log(path)
    assert log.motor_command.tolist() == [[0.5]] and log.motor_command_t.tolist() == [10**9 + 5]
    np.testing.assert_allclose(log.pom_in_camera[0], se3.make_pose(np.eye(3), [0.1, 0.2, 0.3]))
    assert log.hand_yaml == "" and not log.recovered


# --- writer input checks -------------------------------------------------------------------


def test_writer_refuses_overwrite_and_missing_dir(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(b"keep me")
    with pytest.raises(InputError, match="overwrite"):
        LogWriter(path, hand_yaml="")
    assert path.read_bytes() == b"keep me"
    with LogWriter(path, hand_yaml="name: y\n", overwrite=True) as w:
        w.motor_command(0, ["a"], [1.0])
        w.pom_tag(0, np.eye(4))
    assert read_log(path).hand_name == "y"
    with pytest.raises(InputError, match="does not exist"):
        LogWriter(tmp_path / "no" / "such" / "x.mcap", hand_yaml="")
    assert not (tmp_path / "no").exists()


def test_writer_rejects_bad_values(tmp_path: Path) -> None:
    with LogWriter(tmp_path / "x.mcap", hand_yaml="") as w:
        with pytest.raises(InputError, match="4x4"):
            w.pom_tag(0, np.eye(3))
        bad = np.eye(4)
        bad[0, 1] = 0.1
        with pytest.raises(InputError, match="rigid"):
            w.palm_tag(0, bad)
        with pytest.raises(InputError, match="expected 2"):
            w.motor_command(0, ["a", "b"], [1.0])
        with pytest.raises(InputError, match="non-negative"):
            w.motor_command(-1, ["a"], [1.0])
        with pytest.raises(InputError, match="effort"):
            w.motor_state(0, ["a", "b"], [1, 2], [1, 2], [1])
        with pytest.raises(InputError, match="JSON"):
            w.event(0, "note", obj=object())
        with pytest.raises(InputError, match="str"):
            w.add_metadata("m", {"k": 1})  # type: ignore[dict-item]
        w.motor_command(0, ["a"], [1.0])
    with pytest.raises(InputError, match="closed"):
        w.motor_command(1, ["a"], [1.0])


def test_exception_inside_with_still_closes_the_log(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    with pytest.raises(KeyboardInterrupt), LogWriter(path, hand_yaml="") as w:
        w.motor_command(0, ["a"], [1.0])
        w.pom_tag(1, np.eye(4))
        raise KeyboardInterrupt
    log = read_log(path)
    assert not log.recovered and log.message_count == 2


def test_foreign_type_on_our_topic_is_named(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "f.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        sid = w.register_schema("Pose", "jsonschema", b"{}")
        for topic in (S.MOTOR_COMMAND, S.POM_TAG):
            cid = w.register_channel(topic, "json", sid)
            w.add_message(cid, log_time=0, data=b"{}", publish_time=0)
        w.finish()
    with pytest.raises(LogFormatError, match=r"f\.mcap.*topic /handcli/motor_command has type "
                                             r"Pose.*expected sensor_msgs/msg/JointState"):
        read_log(path)
