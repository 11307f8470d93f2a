"""Crash safety of handcli logs: truncation at many cut points, SIGKILL, and bad files.

The oracle for what a cut file must still hold is an independent walk of the MCAP
record structure (opcode byte + uint64 length, chunk records opened by hand in an
uncompressed file): every chunk that ends at or before the cut must be recovered,
nothing after it.
"""

from __future__ import annotations

import signal
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from handcli.errors import LogFormatError
from handcli.logs import schema as S
from handcli.logs.reader import read_log
from handcli.logs.writer import LogWriter
from handcli.model import se3

OP_FOOTER, OP_MESSAGE, OP_CHUNK, OP_METADATA, OP_DATA_END = 0x02, 0x05, 0x06, 0x0C, 0x0F
MAGIC = b"\x89MCAP0\r\n"


def write_run(path: Path, rng: np.random.Generator, steps: int = 25, compression: str = "none",
              chunk_size: int = 1500) -> None:
    names = ["m0", "m1", "m2"]
    with LogWriter(path, hand_yaml="name: model_o\n", chunk_size=chunk_size,
                   compression=compression, sim_model={"tag_sigma_m": 5e-4}) as w:
        w.camera_in_hand(0, se3.make_pose(np.eye(3), [0, 0, 0.4]))
        t = 0
        for k in range(steps):
            w.event(t, "step", index=k)
            w.motor_command(t, names, rng.uniform(-1, 1, 3))
            w.event(t + 1, "settled")
            for _ in range(4):
                t += 33_000_000
                R = Rotation.random(random_state=rng).as_matrix()
                w.pom_tag(t, se3.make_pose(R, rng.normal(0, 0.1, 3)))
                w.motor_state(t, names, rng.normal(size=3), rng.normal(size=3),
                              rng.normal(size=3))
            w.joint_truth(t, ["a", "b"], rng.normal(size=2))


def walk(data: bytes) -> list[tuple[int, int, int, int]]:
    """Records (opcode, start, end, messages inside) of a complete uncompressed MCAP file."""
    assert data[:8] == MAGIC
    out, off = [], 8
    while True:
        op, length = data[off], struct.unpack_from("<Q", data, off + 1)[0]
        start, body, end = off, off + 9, off + 9 + length
        n = 0
        if op == OP_CHUNK:
            (clen,) = struct.unpack_from("<I", data, body + 28)
            comp = data[body + 32: body + 32 + clen]
            assert comp == b""
            rstart = body + 32 + clen + 8
            (rlen,) = struct.unpack_from("<Q", data, rstart - 8)
            r = rstart
            while r < rstart + rlen:
                n += data[r] == OP_MESSAGE
                r += 9 + struct.unpack_from("<Q", data, r + 1)[0]
        out.append((op, start, end, n))
        off = end
        if op == OP_FOOTER:
            assert data[off:] == MAGIC
            return out


def cut(src: Path, dst: Path, at: int) -> Path:
    dst.write_bytes(src.read_bytes()[:at])
    return dst


def assert_prefix(part, full, n: int) -> None:
    """`part` holds exactly the first n messages (file order) of `full`."""
    assert part.message_count == n
    for seq, arrays in (("motor_command_seq", ("motor_command_t", "motor_command")),
                        ("pom_seq", ("pom_t", "pom_in_camera")),
                        ("motor_state_seq", ("motor_state_t", "motor_state_position",
                                             "motor_state_effort")),
                        ("truth_seq", ("truth_t", "truth"))):
        keep = getattr(full, seq) < n
        np.testing.assert_array_equal(getattr(part, seq), getattr(full, seq)[keep])
        for a in arrays:
            want = getattr(full, a)[keep]
            got = getattr(part, a)
            assert got.shape[0] == want.shape[0], a
            if want.size:
                np.testing.assert_array_equal(got, want)
    assert part.events == full.events[:len(part.events)]
    assert len(part.events) == int(np.sum(full.event_seq < n))


@pytest.fixture
def run_file(tmp_path: Path, rng: np.random.Generator) -> Path:
    path = tmp_path / "run.mcap"
    write_run(path, rng)
    return path


def test_truncation_at_many_cut_points_recovers_every_complete_chunk(
        run_file: Path, tmp_path: Path) -> None:
    data = run_file.read_bytes()
    size = len(data)
    records = walk(data)
    chunks = [(end, n) for op, _, end, n in records if op == OP_CHUNK]
    assert len(chunks) >= 10, "the test needs a multi-chunk file"
    # the "handcli" metadata record comes first: from its end on, the file is known as ours
    ours_from = next(end for op, _, end, _ in records if op == OP_METADATA)
    preamble_end = next(start for op, start, _, _ in records if op == OP_CHUNK)
    data_end_start = next(start for op, start, _, _ in records if op == OP_DATA_END)
    full = read_log(run_file)
    assert full.message_count == sum(n for _, n in chunks) and not full.recovered

    cuts = set(np.linspace(0, size, 40).astype(int).tolist())
    cuts |= {end for end, _ in chunks} | {end - 1 for end, _ in chunks}
    cuts |= {1, 8, 20, ours_from - 1, ours_from, preamble_end - 1, preamble_end,
             data_end_start, data_end_start + 5,
             size - 9, size - 8, size - 1}
    counts = []
    for c in sorted(cuts):
        part_path = cut(run_file, tmp_path / "cut.mcap", c)
        expected = sum(n for end, n in chunks if end <= c)
        if c < ours_from:
            with pytest.raises(LogFormatError, match=r"cut\.mcap"):
                read_log(part_path)
            counts.append(0)
            continue
        part = read_log(part_path)
        assert part.recovered == (c < size)
        assert_prefix(part, full, expected)
        assert part.hand_name == "model_o"
        if c >= preamble_end:
            assert part.hand_yaml == "name: model_o\n"
            assert part.sim_model == {"tag_sigma_m": 5e-4}
        if c < size:
            assert f"recovered {expected} message" in part.recovery_note
            assert f"byte {c}" in part.recovery_note
        counts.append(expected)
    assert counts == sorted(counts)
    # a cut anywhere after the last chunk recovers everything
    last_chunk_end = chunks[-1][0]
    for c in (last_chunk_end, data_end_start, size - 1):
        assert read_log(cut(run_file, tmp_path / "cut.mcap", c)).message_count == \
            full.message_count


def test_truncated_zstd_log_recovers_a_growing_prefix(tmp_path: Path,
                                                      rng: np.random.Generator) -> None:
    path = tmp_path / "z.mcap"
    write_run(path, rng, steps=40, compression="zstd", chunk_size=1024)
    full = read_log(path)
    assert full.chunk_count >= 10
    size = path.stat().st_size
    last = 0
    for c in np.linspace(size // 4, size - 1, 40).astype(int):
        part = read_log(cut(path, tmp_path / "c.mcap", int(c)))
        assert part.recovered
        assert part.message_count >= last
        assert_prefix(part, full, part.message_count)
        last = part.message_count
    assert last == full.message_count  # size - 1 is past the last chunk


def test_sigkill_leaves_every_flushed_chunk(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    script = textwrap.dedent(f"""
        import os, signal, sys
        import numpy as np
        from handcli.logs.writer import LogWriter
        w = LogWriter({str(path)!r}, hand_yaml="name: t42\\n", chunk_size=1 << 20)
        for k in range(8):
            w.motor_command(k * 10, ["a", "b"], [k, -k])
            w.pom_tag(k * 10 + 1, np.eye(4))
            w.flush()
        print(w.message_count, flush=True)
        for k in range(5):  # written but never flushed: lost with the process
            w.motor_command(100 + k, ["a", "b"], [0, 0])
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    flushed = int(proc.stdout.strip())
    log = read_log(path)
    assert log.recovered and flushed == 16
    assert log.message_count == flushed and log.chunk_count == 8
    assert log.motor_command_t.tolist() == [k * 10 for k in range(8)]
    assert "never closed" in log.recovery_note
    assert log.hand_name == "t42"


def test_ctrl_c_inside_a_record_lands_after_it(tmp_path: Path) -> None:
    """mcap's Writer counts a message before it writes it: a SIGINT between the two
    once left a summary counting a message the data did not hold. The writer holds the
    signal off for the record: the interrupted message is in the file, and the file
    reads back whole (the interrupt is raised by the same call, after the record)."""
    path = tmp_path / "interrupted.mcap"
    script = textwrap.dedent(f"""
        import os, signal
        import numpy as np
        from handcli.logs.writer import LogWriter
        w = LogWriter({str(path)!r}, hand_yaml="name: t42\\n")
        w.motor_command(0, ["a", "b"], [0, 0])
        w.pom_tag(1, np.eye(4))
        cb = w._writer._Writer__chunk_builder
        real = cb.add_message
        def interrupted(message):   # the signal arrives after the count, mid-record
            os.kill(os.getpid(), signal.SIGINT)
            return real(message)
        cb.add_message = interrupted
        try:
            w.pom_tag(2, np.eye(4))
            print("no interrupt", flush=True)
        except KeyboardInterrupt:
            print("interrupted", w.message_count, flush=True)
        cb.add_message = real
        w.close()
    """)
    # the child starts with Ctrl-C at its default, as from a shell, whatever this
    # process's own disposition is (an ignored SIGINT would be inherited)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=60,
                          preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["interrupted", "3"]
    log = read_log(path)
    assert not log.recovered and log.message_count == 3
    assert log.pom_t.tolist() == [1, 2]


# --- files that are not handcli logs --------------------------------------------------------


@pytest.mark.parametrize("kind", ["random", "empty", "text", "magic_only", "missing",
                                  "directory"])
def test_not_mcap_is_named(tmp_path: Path, rng: np.random.Generator, kind: str) -> None:
    path = tmp_path / f"{kind}.mcap"
    expect = {"random": "not an MCAP file", "empty": "is empty", "text": "not an MCAP file",
              "magic_only": "nothing to recover", "missing": "no such file",
              "directory": "is a directory"}[kind]
    if kind == "random":
        path.write_bytes(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "text":
        path.write_text("name: model_o\n")
    elif kind == "magic_only":
        path.write_bytes(MAGIC)
    elif kind == "directory":
        path.mkdir()
    with pytest.raises(LogFormatError) as err:
        read_log(path)
    msg = str(err.value)
    assert str(path) in msg and expect in msg and "\n" not in msg


def test_foreign_mcap_lists_missing_topics(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="someone else")
        sid = w.register_schema("Thing", "jsonschema", b'{"type": "object"}')
        for topic in ("/camera/image", S.POM_TAG + "_raw"):
            cid = w.register_channel(topic, "json", sid)
            w.add_message(cid, log_time=1, data=b"{}", publish_time=1)
        w.finish()
    with pytest.raises(LogFormatError) as err:
        read_log(path)
    msg = str(err.value)
    assert str(path) in msg
    assert "missing required topics /handcli/motor_command, /handcli/pom_tag" in msg
    assert "/camera/image [json]" in msg


def test_only_one_required_topic_missing(tmp_path: Path) -> None:
    """A handcli-written file lacking pom_tag entirely (channels written by hand)."""
    from mcap.writer import Writer

    path = tmp_path / "half.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(S.JOINT_STATE, "ros2msg", S.MSGDEFS[S.JOINT_STATE].encode())
        cid = w.register_channel(S.MOTOR_COMMAND, "cdr", sid)
        w.add_message(cid, log_time=0, data=S.encode_joint_state(0, ["a"], [1.0]),
                      publish_time=0)
        w.finish()
    with pytest.raises(LogFormatError, match=r"missing required topics /handcli/pom_tag;"):
        read_log(path)


def test_corrupt_message_is_named(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "bad.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        ids = {}
        for topic in (S.MOTOR_COMMAND, S.POM_TAG):
            t = S.TOPICS[topic].msgtype
            sid = w.register_schema(t, "ros2msg", S.MSGDEFS[t].encode())
            ids[topic] = w.register_channel(topic, "cdr", sid)
        w.add_message(ids[S.MOTOR_COMMAND], log_time=0, publish_time=0,
                      data=S.encode_joint_state(0, ["a"], [1.0]))
        good = S.encode_pose_stamped(0, "camera", [0, 0, 0], [0, 0, 0, 1])
        w.add_message(ids[S.POM_TAG], log_time=0, publish_time=0, data=good)
        w.add_message(ids[S.POM_TAG], log_time=0, publish_time=0, data=good[:30])
        w.finish()
    with pytest.raises(LogFormatError, match=r"bad\.mcap: message 1 on /handcli/pom_tag does "
                                             r"not decode as geometry_msgs/msg/PoseStamped"):
        read_log(path)


def test_corrupt_chunk_is_skipped_and_every_other_chunk_kept(run_file: Path) -> None:
    data = bytearray(run_file.read_bytes())
    chunks = [(start, end, n) for op, start, end, n in walk(bytes(data)) if op == OP_CHUNK]
    start, end, n4 = chunks[4]
    data[end - 20] ^= 0xFF  # inside the chunk's last message payload: CRC mismatch
    run_file.write_bytes(bytes(data))
    log = read_log(run_file)
    assert log.recovered and log.damaged
    assert log.message_count == sum(n for _, _, n in chunks) - n4
    assert log.chunk_count == len(chunks) - 1
    assert "crc" in log.recovery_note.lower() and "damaged" in log.recovery_note
    assert f"bytes {start}-{end} skipped" in log.recovery_note
