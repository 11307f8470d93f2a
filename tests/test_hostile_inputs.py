"""Hostile input: files built to hang, exhaust memory or slip numbers past the loaders.

The corpus is generated here (below; the big files are sparse): YAML
alias bombs in a checked value of a hand, setup and calibration file and in a log's
hand attachment; duplicate keys; FIFOs, a symlink to one, /dev/zero and /dev/urandom
given to every reader; logs with zero tails, a gigabyte of zeros after the magic, a
zstd chunk that inflates to 1 GiB, a flipped bit in chunk 15 of 31, non-finite or
absurd numbers. Each case runs in-process under a SIGALRM time limit; a
representative set also runs as CLI invocations in one subprocess under a 1 GiB
address-space limit, and two as real ``python -m handcli.cli.app`` processes.

The oracle for logs is :func:`raw_chunks`, an independent walk of the chunk records
(opcode byte and uint64 length, each chunk opened with zstandard and zlib.crc32
without the mcap library or handcli's reader): every chunk the damage did not touch
must come back, message for message, and nothing that was not in the file.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import json
import os
import resource
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import textwrap
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from handcli.description import load_hand, parse_hand
from handcli.devices.calibration import load_calibration
from handcli.devices.intrinsics import load_camera_in_hand, load_intrinsics
from handcli.devices.setup import load_setup
from handcli.errors import (
    CalibrationError,
    HandcliError,
    HandDescriptionError,
    InputError,
    LogFormatError,
    OutputError,
)
from handcli.estimation.session import load_estimate
from handcli.files import check_regular_file, read_bytes
from handcli.logs import schema as S
from handcli.logs.reader import HandLog, read_log
from handcli.logs.writer import LogWriter
from handcli.model import se3
from handcli.yaml_io import YAML_LIMIT_BYTES, load_yaml, shown

pytestmark = pytest.mark.long

LIMIT_S = 20            # any single case: far above what it takes (well under 1 s)
MEMORY = 1 << 30        # RLIMIT_AS of the subprocesses
REPO = Path(__file__).resolve().parents[1]
T42 = (REPO / "hands" / "t42.yaml").read_text()
PROPS = dict(derandomize=True, deadline=None, database=None,
             suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                    HealthCheck.function_scoped_fixture])


# --- the corpus ----------------------------------------------------------------------------

MAGIC = b"\x89MCAP0\r\n"
OP_FOOTER, OP_MESSAGE, OP_CHUNK, OP_CHANNEL, OP_DATA_END = 0x02, 0x05, 0x06, 0x04, 0x0F
MOTORS = ["a", "b"]


def write_run(path: Path, steps: int = 31, seed: int = 0, compression: str = "zstd",
              hand_yaml: str = T42) -> Path:
    """A twiddle-like log with one chunk per step (flushed after each): ``steps`` chunks
    after the first one (channels, camera_in_hand)."""
    rng = np.random.default_rng(seed)
    with LogWriter(path, hand_yaml=hand_yaml, compression=compression,
                   command_line=["hostile"], overwrite=True) as w:
        w.camera_in_hand(0, se3.make_pose(np.eye(3), [0, 0, 0.4]))
        w.flush()
        t = 1_000
        for k in range(steps):
            w.event(t, "step", index=k)
            w.motor_command(t + 1, MOTORS, rng.uniform(-1, 1, 2))
            w.event(t + 2, "settled")
            for _ in range(3):
                t += 33_000_000
                R = Rotation.random(random_state=rng).as_matrix()
                w.pom_tag(t, se3.make_pose(R, rng.normal(0, 0.1, 3)))
                w.motor_state(t, MOTORS, rng.normal(size=2), rng.normal(size=2),
                              rng.normal(size=2))
            w.joint_truth(t, ["a_p", "a_d", "b_p", "b_d"], rng.normal(size=4))
            w.flush()
    return path


@dataclass
class RawChunk:
    start: int
    end: int
    intact: bool
    messages: list[tuple[int, int, bytes]]  # (channel id, log time, data)
    channels: dict[int, str]                # channel id -> topic defined in the chunk


def _records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, start, end) of the records of a well-formed MCAP file, in order."""
    assert data[:8] == MAGIC
    out, off = [], 8
    while off + 9 <= len(data):
        op, length = data[off], struct.unpack_from("<Q", data, off + 1)[0]
        out.append((op, off, off + 9 + length))
        off += 9 + length
        if op == OP_FOOTER:
            break
    return out


def _open_chunk(body: bytes) -> tuple[bool, list[tuple[int, int, bytes]], dict[int, str]]:
    usize, crc, clen = struct.unpack_from("<QII", body, 16)
    comp = body[32:32 + clen].decode()
    (rlen,) = struct.unpack_from("<Q", body, 32 + clen)
    raw = body[40 + clen:40 + clen + rlen]
    try:
        if comp == "zstd":
            import zstandard

            raw = zstandard.ZstdDecompressor().decompress(raw, max_output_size=usize)
        elif comp == "lz4":
            import lz4.frame

            raw = lz4.frame.decompress(raw)
    except Exception:
        return False, [], {}
    if zlib.crc32(raw) != crc:
        return False, [], {}
    msgs, chans, off = [], {}, 0
    while off < len(raw):
        op, length = raw[off], struct.unpack_from("<Q", raw, off + 1)[0]
        b = off + 9
        if op == OP_MESSAGE:
            cid, _, t, _ = struct.unpack_from("<HIQQ", raw, b)
            msgs.append((cid, t, raw[b + 22:b + length]))
        elif op == OP_CHANNEL:
            cid, _, n = struct.unpack_from("<HHI", raw, b)
            chans[cid] = raw[b + 8:b + 8 + n].decode()
        off = b + length
    return True, msgs, chans


def raw_chunks(data: bytes) -> list[RawChunk]:
    """Every chunk record of a well-formed file, with its messages when it is intact."""
    out = []
    for op, start, end in _records(data):
        if op == OP_CHUNK:
            ok, msgs, chans = _open_chunk(data[start + 9:end])
            out.append(RawChunk(start, end, ok, msgs, chans))
    return out


def chunk_record(messages: bytes, compression: str, usize: int, crc: int) -> bytes:
    """A chunk record holding ``messages`` (already compressed as ``compression``)."""
    comp = compression.encode()
    body = struct.pack("<QQQII", 0, 0, usize, crc, len(comp)) + comp + \
        struct.pack("<Q", len(messages)) + messages
    return bytes([OP_CHUNK]) + struct.pack("<Q", len(body)) + body


@functools.cache
def zstd_of_zeros(n: int) -> bytes:
    """zstd frame of ``n`` zero bytes, compressed in 16 MiB pieces (never all in memory)."""
    import zstandard

    c = zstandard.ZstdCompressor(level=1).compressobj()
    piece = bytes(16 << 20)
    out = []
    for _ in range(n // len(piece)):
        out.append(c.compress(piece))
    out.append(c.compress(bytes(n % len(piece))))
    out.append(c.flush())
    return b"".join(out)


def sparse_zeros(path: Path, prefix: bytes, n_zeros: int) -> Path:
    """``prefix`` followed by ``n_zeros`` zero bytes that take no disk space (a hole)."""
    with open(path, "wb") as f:
        f.write(prefix)
        f.truncate(len(prefix) + n_zeros)
    return path


def log_with_raw_messages(path: Path, bad: list[tuple[str, bytes]]) -> Path:
    """A log of 3 good steps, then the given (topic, CDR bytes) messages written as they
    are (the writer's own checks bypassed), then one good step."""
    with LogWriter(path, hand_yaml=T42, overwrite=True) as w:
        for k in range(3):
            w.motor_command(10 * k + 1, MOTORS, [0.1 * k, 0.2])
            w.pom_tag(10 * k + 2, se3.make_pose(np.eye(3), [0.0, 0.0, 0.3]))
            w.motor_state(10 * k + 2, MOTORS, [0.1 * k, 0.2], [0, 0], [0, 0])
        for topic, data in bad:
            w._write(topic, 100, data)
        w.motor_command(200, MOTORS, [0.0, 0.0])
    return path


def pose_bytes(p: list[float], q: list[float], frame: str = S.CAMERA_FRAME) -> bytes:
    return S.encode_pose_stamped(100, frame, p, q)


def joint_bytes(names: list[str], pos: list[float], vel: list[float] = (),
                eff: list[float] = ()) -> bytes:
    return S.encode_joint_state(100, names, pos, vel, eff)


def alias_bomb(levels: int = 9, width: int = 9) -> str:
    """A YAML flow value whose aliases expand to width**levels strings."""
    parts = ['&l0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for k in range(1, levels):
        parts.append(f"&l{k} [" + ", ".join([f"*l{k - 1}"] * width) + "]")
    return "[" + ", ".join(parts) + "]"


def make_fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


class Hang(Exception):
    pass


@contextlib.contextmanager
def time_limit(seconds: float = LIMIT_S):
    """Raise Hang in the block after ``seconds`` (SIGALRM; interrupts a blocking open)."""
    def on_alarm(signum, frame):
        raise Hang(f"still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def one_line_error(exc_type: type[Exception], fn, *args, **kw) -> str:
    with time_limit(), pytest.raises(exc_type) as err:
        fn(*args, **kw)
    msg = str(err.value)
    assert msg and "\n" not in msg and len(msg) < 600, msg
    return msg


# --- the log oracle -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("hostile")
    write_run(d / "run31.mcap", steps=31)
    return d


def topic_times(log: HandLog) -> list[tuple[str, int]]:
    """(topic, log time) of the log's messages that carry a write-order array, in order."""
    rows = []
    for topic, t, seq in ((S.MOTOR_COMMAND, log.motor_command_t, log.motor_command_seq),
                          (S.POM_TAG, log.pom_t, log.pom_seq),
                          (S.MOTOR_STATE, log.motor_state_t, log.motor_state_seq),
                          (S.JOINT_TRUTH, log.truth_t, log.truth_seq),
                          (S.EVENT, np.array([e[0] for e in log.events], dtype=np.int64),
                           log.event_seq)):
        rows += [(int(s), topic, int(x)) for s, x in zip(seq, t, strict=True)]
    return [(topic, t) for _, topic, t in sorted(rows)]


def oracle_messages(chunks: list[RawChunk], keep) -> list[tuple[str, int]]:
    """(topic, log time) of the messages of the chunks ``keep(chunk)`` selects, in order
    (camera_in_hand, which has no write-order array, left out)."""
    topics = {}
    for c in chunks:
        topics.update(c.channels)
    # not the camera transform (kept apart) nor the viewer's topics (the URDF, the
    # fixed frames: the reader skips them, they carry no step)
    return [(topics[cid], t) for c in chunks if keep(c) for cid, t, _ in c.messages
            if topics[cid] != S.CAMERA_IN_HAND and topics[cid] not in S.VIEW_TOPICS]


def assert_kept(log: HandLog, required: list, allowed: list, ordered: bool = True) -> None:
    """Every required message is in the log, nothing outside ``allowed``, file order kept."""
    got = topic_times(log)
    assert set(required) <= set(got), sorted(set(required) - set(got))[:5]
    assert set(got) <= set(allowed)
    assert len(got) == len(set(got))
    if ordered:
        rank = {m: i for i, m in enumerate(allowed)}
        assert [rank[m] for m in got] == sorted(rank[m] for m in got)


# --- YAML: alias bombs, recursion, duplicate keys, 1.2 floats -----------------------------


def t42_with(old: str, new: str) -> str:
    assert T42.count(old) == 1, old
    return T42.replace(old, new)


def test_alias_bomb_in_a_hand_value_is_refused_in_bounded_time() -> None:
    text = t42_with("  proximal: 0.0625", "  proximal: " + alias_bomb())
    msg = one_line_error(HandDescriptionError, parse_hand, text, "bomb.yaml")
    assert "bomb.yaml" in msg and "alias" in msg


def test_recursive_alias_is_refused() -> None:
    msg = one_line_error(HandDescriptionError, parse_hand,
                         t42_with("  proximal: 0.0625", "  proximal: &x [1, *x]"), "rec.yaml")
    assert "recursive alias" in msg


def test_small_aliases_and_merge_keys_still_load() -> None:
    with time_limit():
        doc = load_yaml("base: &b {x: 1, y: [1, 2]}\nd: {<<: *b, x: 2}\ne: *b\n")
    assert doc == {"base": {"x": 1, "y": [1, 2]}, "d": {"x": 2, "y": [1, 2]},
                   "e": {"x": 1, "y": [1, 2]}}


def test_bounded_message_even_for_a_bomb_built_in_python() -> None:
    """The validators' messages go through shown(): a shared-reference structure of
    9**9 leaves (what an alias bomb becomes) is shown in bounded time and length."""
    bomb: list = ["lol"] * 9
    for _ in range(8):
        bomb = [bomb] * 9
    loop: list = [1]
    loop.append(loop)
    with time_limit(5):
        for v in (bomb, loop, 10**5000, "x" * 10**7, {"k": bomb}):
            assert len(shown(v)) <= 60
    for v in ([1, 2], {"a": (1,)}, "it's", 3.5, None, {1, 2}, frozenset(), ("a", "b")):
        assert shown(v) == repr(v)  # short values: exactly repr
    assert shown(list(range(100))) == repr(list(range(100)))[:57] + "..."


@pytest.mark.parametrize("where", ["hand", "setup", "calibration", "log attachment"])
def test_alias_bomb_in_each_file_kind(tmp_path: Path, where: str) -> None:
    bomb = alias_bomb()
    if where == "hand":
        p = tmp_path / "h.yaml"
        p.write_text(t42_with("name: t42", "name: " + bomb))
        msg = one_line_error(HandDescriptionError, load_hand, p)
    elif where == "setup":
        p = tmp_path / "handcli.yaml"
        p.write_text(f"hand: t42\npom_tag: {{id: 5, size: {bomb}}}\n")
        msg = one_line_error(InputError, load_setup, p)
    elif where == "calibration":
        p = tmp_path / "cal.yaml"
        p.write_text(f"format: handcli-hand-calibration\nversion: 1\nhand: {bomb}\n"
                     "motors: {a: {id: 1}}\n")
        msg = one_line_error(CalibrationError, load_calibration, p)
    else:
        p = write_run(tmp_path / "bomb.mcap", steps=2,
                        hand_yaml=t42_with("  proximal: 0.0625", "  proximal: " + bomb))
        with time_limit():
            log = read_log(p)
            assert log.hand_name == "t42"  # from the writer's metadata
        msg = one_line_error(HandDescriptionError, parse_hand, log.hand_yaml,
                             f"{p} (hand.yaml)")
    assert str(p) in msg and "alias" in msg


def test_duplicate_key_is_an_error_naming_it() -> None:
    msg = one_line_error(HandDescriptionError, parse_hand,
                         t42_with("  distal: 0.048", "  distal: 0.048\n  distal: 0.05"), "d.yaml")
    assert "d.yaml" in msg and "duplicate key distal" in msg and "line" in msg


def test_exponent_numbers_are_numbers() -> None:
    ref = parse_hand(T42)
    alt = parse_hand(t42_with("  proximal: 0.0625", "  proximal: 625e-4"))
    assert alt.link_proximal == ref.link_proximal == 0.0625
    assert load_yaml("[5e-3, 1E5, -2e+3, 1.5e-3, 7, e5, 0x10]") == [0.005, 1e5, -2000.0,
                                                                 0.0015, 7, "e5", 16]


def test_yaml_larger_than_the_cap_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "big.yaml"
    p.write_bytes(b"#" * (YAML_LIMIT_BYTES + 1))
    msg = one_line_error(HandDescriptionError, load_hand, p)
    assert "at most 256 KiB" in msg or "at most" in msg


# --- not regular files --------------------------------------------------------------------


def _special(tmp_path: Path, kind: str) -> tuple[Path, str]:
    if kind == "fifo":
        return make_fifo(tmp_path / "pipe.yaml"), "a FIFO"
    if kind == "symlink-to-fifo":
        target = make_fifo(tmp_path / "pipe2")
        link = tmp_path / "link.yaml"
        link.symlink_to(target)
        return link, "a FIFO"
    if kind == "dev-zero":
        return Path("/dev/zero"), "a character device"
    return Path("/dev/urandom"), "a character device"


READERS = {
    "hand": (load_hand, HandDescriptionError),
    "setup": (load_setup, InputError),
    "calibration": (load_calibration, CalibrationError),
    "intrinsics": (load_intrinsics, InputError),
    "extrinsics": (load_camera_in_hand, InputError),
    "estimate": (load_estimate, InputError),
    "log": (read_log, LogFormatError),
}


@pytest.mark.parametrize("kind", ["fifo", "symlink-to-fifo", "dev-zero", "dev-urandom"])
@pytest.mark.parametrize("reader", sorted(READERS))
def test_every_reader_refuses_what_is_not_a_regular_file(tmp_path: Path, reader: str,
                                                         kind: str) -> None:
    path, found = _special(tmp_path, kind)
    fn, err = READERS[reader]
    msg = one_line_error(err, fn, path)
    assert str(path) in msg and f"expected a regular file, found {found}" in msg


def test_check_regular_file_leaves_missing_paths_to_the_caller(tmp_path: Path) -> None:
    assert check_regular_file(tmp_path / "none") is None
    (tmp_path / "f").write_bytes(b"12345")
    assert check_regular_file(tmp_path / "f") == 5
    assert read_bytes(tmp_path / "f", 5) == b"12345"
    with pytest.raises(InputError, match="at most 4 bytes"):
        read_bytes(tmp_path / "f", 4)
    with pytest.raises(InputError, match="found a directory"):
        check_regular_file(tmp_path)


def test_log_messages_for_urandom_and_the_empty_path() -> None:
    assert "found a character device" in one_line_error(LogFormatError, read_log,
                                                        "/dev/urandom")
    msg = one_line_error(LogFormatError, read_log, "")
    assert "empty path" in msg and "directory" not in msg


# --- logs: zeros, bombs, damage, numbers --------------------------------------------------


def test_zero_tail_after_a_complete_log(corpus: Path, tmp_path: Path) -> None:
    data = (corpus / "run31.mcap").read_bytes()
    p = sparse_zeros(tmp_path / "zt.mcap", data, 256 << 20)
    with time_limit():
        log = read_log(p)
    full = read_log(corpus / "run31.mcap")
    assert log.message_count == full.message_count and log.recovered and not log.damaged
    assert f"{256 << 20} zero bytes after the closing magic" in log.recovery_note


def test_cut_log_followed_by_zeros_keeps_the_chunks_before(corpus: Path,
                                                           tmp_path: Path) -> None:
    data = (corpus / "run31.mcap").read_bytes()
    chunks = raw_chunks(data)
    cut = chunks[20].start + 100
    p = sparse_zeros(tmp_path / "cz.mcap", data[:cut], 256 << 20)
    with time_limit():
        log = read_log(p)
    want = oracle_messages(chunks, lambda c: c.end <= cut)
    assert_kept(log, want, want)
    assert log.recovered and "zero bytes from byte" in log.recovery_note


def test_gigabyte_of_zeros_after_the_magic(tmp_path: Path) -> None:
    p = sparse_zeros(tmp_path / "z.mcap", MAGIC, 1 << 30)
    msg = one_line_error(LogFormatError, read_log, p)
    assert str(p) in msg and "all zero" in msg and "nothing to recover" in msg


@pytest.mark.parametrize("declared", ["1 GiB", "small"])
def test_zstd_bomb_chunk_is_refused_and_the_rest_kept(corpus: Path, tmp_path: Path,
                                                      declared: str) -> None:
    data = (corpus / "run31.mcap").read_bytes()
    chunks = raw_chunks(data)
    bomb = zstd_of_zeros(1 << 30)
    assert len(bomb) < 256 << 10
    c = chunks[10]
    usize = 1 << 30 if declared == "1 GiB" else 60_000
    p = tmp_path / "bomb.mcap"
    p.write_bytes(data[:c.start] + chunk_record(bomb, "zstd", usize, 0) + data[c.end:])
    with time_limit():
        log = read_log(p)
    want = oracle_messages(chunks, lambda k: k is not c)
    assert_kept(log, want, want)
    assert log.damaged
    assert ("64 MiB limit" if declared == "1 GiB" else "inflates to more than") in \
        log.recovery_note


def test_flipped_bit_in_chunk_15_of_31_keeps_every_other_chunk(corpus: Path,
                                                               tmp_path: Path) -> None:
    data = bytearray((corpus / "run31.mcap").read_bytes())
    chunks = raw_chunks(bytes(data))
    assert len(chunks) == 32  # the preamble chunk and 31 steps
    c = chunks[15]
    data[(c.start + c.end) // 2] ^= 0x10
    p = tmp_path / "flip.mcap"
    p.write_bytes(bytes(data))
    with time_limit():
        log = read_log(p)
    want = oracle_messages(chunks, lambda k: k is not c)
    assert_kept(log, want, want)
    assert log.damaged and log.chunk_count == 31 and len(log.steps()) == 30
    assert f"bytes {c.start}-{c.end} skipped" in log.recovery_note
    # 301 step and camera records, and the viewer's URDF and fixed frames
    assert "recovered 303 messages from 31 of 32 chunks" in log.recovery_note


NAN, INF = float("nan"), float("inf")
BAD_NUMBERS = {
    "nan-position": (S.POM_TAG, pose_bytes([NAN, 0, 0], [0, 0, 0, 1]), "position"),
    "inf-quaternion": (S.POM_TAG, pose_bytes([0, 0, 0.3], [INF, 0, 0, 1]), "orientation"),
    "zero-quaternion": (S.PALM_TAG, pose_bytes([0, 0, 0.3], [0, 0, 0, 0]), "orientation"),
    "half-quaternion": (S.POM_TAG, pose_bytes([0, 0, 0.3], [0, 0, 0, 0.5]), "orientation"),
    "1e300-position": (S.POM_TAG, pose_bytes([1e300, 0, 0], [0, 0, 0, 1]), "position"),
    "far-waypoint": (S.WAYPOINT, pose_bytes([11.0, 0, 0], [0, 0, 0, 1], "hand"), "position"),
    "nan-motor-state": (S.MOTOR_STATE, joint_bytes(MOTORS, [NAN, 0], [0, 0], [0, 0]),
                        "position"),
    "inf-velocity": (S.MOTOR_STATE, joint_bytes(MOTORS, [0, 0], [INF, 0], [0, 0]),
                     "velocity"),
    "nan-effort": (S.MOTOR_STATE, joint_bytes(MOTORS, [0, 0], [0, 0], [0, NAN]), "effort"),
    "huge-command": (S.MOTOR_COMMAND, joint_bytes(MOTORS, [1e5, 0]), "position"),
    "nan-truth": (S.JOINT_TRUTH, joint_bytes(["p", "d"], [0, NAN]), "position"),
    "negative-std": (S.JOINT_ESTIMATE, joint_bytes(["p", "d"], [0, 0], [-1, 0]), "velocity"),
    "nan-camera": (S.CAMERA_IN_HAND, S.encode_tf_message(
        [(100, "hand", "camera", [0, 0, NAN], [0, 0, 0, 1])]), "position"),
}


@pytest.mark.parametrize("case", sorted(BAD_NUMBERS))
def test_every_number_a_log_brings_is_checked(tmp_path: Path, case: str) -> None:
    topic, raw, field = BAD_NUMBERS[case]
    p = log_with_raw_messages(tmp_path / f"{case}.mcap", [(topic, raw)])
    msg = one_line_error(LogFormatError, read_log, p)
    assert str(p) in msg and topic in msg and f"{field}:" in msg and "t = " in msg


def test_unit_quaternions_within_tolerance_are_read(tmp_path: Path) -> None:
    q = np.array([0.1, 0.2, 0.3, 0.9])
    q = q / np.linalg.norm(q) * (1 + 5e-4)
    p = log_with_raw_messages(tmp_path / "ok.mcap", [(S.POM_TAG, pose_bytes(
        [0.1, 0, 0.3], q.tolist()))])
    log = read_log(p)
    R = log.pom_in_camera[-1, :3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)


# --- hypothesis: mutations of a valid log and of a valid hand file ------------------------

BASE_DIR = Path(tempfile.mkdtemp(prefix="handcli-hostile-"))
atexit.register(shutil.rmtree, BASE_DIR, True)
BASE = write_run(BASE_DIR / "base.mcap", steps=12, seed=3).read_bytes()
BASE_CHUNKS = raw_chunks(BASE)
BASE_ALL = oracle_messages(BASE_CHUNKS, lambda c: True)
SUMMARY_START = next(s for op, s, _ in _records(BASE) if op == OP_DATA_END)


@st.composite
def log_mutation(draw: st.DrawFn) -> tuple[str, tuple[int, ...]]:
    """A mutation of BASE, as (kind, parameters): shown compactly when a case fails."""
    kind = draw(st.sampled_from(["truncate", "flips", "zeros", "reorder"]))
    if kind == "truncate":
        return kind, (draw(st.integers(0, len(BASE) - 1)),)
    if kind == "flips":
        return kind, tuple(x for _ in range(draw(st.integers(1, 4)))
                           for x in (draw(st.integers(8, len(BASE) - 1)),
                                     draw(st.integers(0, 7))))
    if kind == "zeros":
        return kind, (draw(st.integers(8, len(BASE) - 1)), draw(st.integers(1, 4096)))
    return kind, tuple(sorted(draw(st.lists(st.integers(1, len(BASE_CHUNKS) - 1),
                                            min_size=2, max_size=2, unique=True))))


def apply_mutation(kind: str, args: tuple[int, ...]
                   ) -> tuple[bytes, list[tuple[int, int]], bytes | None]:
    """(mutated bytes, the byte ranges of BASE it touched, the file if chunks were
    reordered)."""
    data = bytearray(BASE)
    if kind == "truncate":
        return bytes(data[:args[0]]), [(args[0], len(BASE))], None
    if kind == "flips":
        for i, bit in zip(args[::2], args[1::2], strict=True):
            data[i] ^= 1 << bit
        return bytes(data), [(i, i + 1) for i in args[::2]], None
    if kind == "zeros":
        a, n = args
        data[a:a + n] = bytes(len(data[a:a + n]))
        return bytes(data), [(a, a + n)], None
    ci, cj = BASE_CHUNKS[args[0]], BASE_CHUNKS[args[1]]
    out = BASE[:ci.start] + BASE[cj.start:cj.end] + BASE[ci.end:cj.start] + \
        BASE[ci.start:ci.end] + BASE[cj.end:]
    return out, [], out


def check_mutated_log(data: bytes, touched: list[tuple[int, int]],
                      reordered: bytes | None, path: Path) -> None:
    path.write_bytes(data)
    hit = [c for c in BASE_CHUNKS if any(a < c.end and c.start < b for a, b in touched)]
    if reordered is not None:
        want = allowed = oracle_messages(raw_chunks(reordered), lambda c: True)
    else:
        allowed = BASE_ALL
        channels_lost = BASE_CHUNKS[0] in hit and any(b > SUMMARY_START for _, b in touched)
        want = [] if channels_lost else oracle_messages(
            BASE_CHUNKS, lambda c: c not in hit)
    try:
        with time_limit():
            log = read_log(path)
    except HandcliError as exc:
        msg = str(exc)
        assert "\n" not in msg and str(path) in msg
        assert isinstance(exc, LogFormatError)
        assert not want, f"{msg}: {len(want)} intact messages lost"
        return
    assert_kept(log, want, allowed)
    if reordered is not None:
        assert not log.recovered  # a well-formed file, its chunks in another order
    if log.recovered:
        assert log.recovery_note and "\n" not in log.recovery_note
    log.steps()


@settings(max_examples=500, **PROPS)
@given(log_mutation())
def test_mutated_logs_keep_every_intact_chunk(mutation) -> None:
    check_mutated_log(*apply_mutation(*mutation), BASE_DIR / "mutated.mcap")


@st.composite
def hand_mutation(draw: st.DrawFn) -> str:
    lines = T42.splitlines()
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["dup", "drop", "bomb", "alias", "flip", "exp"]))
        k = draw(st.integers(0, len(lines) - 1))
        if op == "dup":
            lines.insert(k, lines[k])
        elif op == "drop":
            del lines[k]
        elif op == "bomb" and ":" in lines[k]:
            key = lines[k].split(":")[0]
            lines[k] = f"{key}: {alias_bomb(draw(st.integers(2, 9)))}"
        elif op == "alias" and ":" in lines[k]:
            key = lines[k].split(":")[0]
            lines[k] = f"{key}: &a [*a]"
        elif op == "flip" and lines[k]:
            i = draw(st.integers(0, len(lines[k]) - 1))
            lines[k] = lines[k][:i] + chr(ord(lines[k][i]) ^ (1 << draw(st.integers(0, 6)))) \
                + lines[k][i + 1:]
        elif op == "exp":
            lines[k] = lines[k].replace("0.0", "0e-1")
        if not lines:
            lines = ["name: x"]
    return "\n".join(lines) + "\n"


@settings(max_examples=150, **PROPS)
@given(hand_mutation())
def test_mutated_hand_files_load_or_give_one_line(text: str) -> None:
    try:
        with time_limit():
            hand = parse_hand(text, "mutated.yaml")
    except HandDescriptionError as exc:
        msg = str(exc)
        assert "\n" not in msg and msg.startswith("mutated.yaml") and len(msg) < 600
        return
    assert np.all(np.isfinite(hand.base)) and hand.link_proximal > 0


# --- the CLI, in a subprocess under time and memory limits -----------------------------

_DRIVER = textwrap.dedent("""
    import functools, json, signal, sys
    from typer.testing import CliRunner
    from handcli.cli import app as app_module
    from handcli.cli.app import app

    # each subcommand built once, as in a real process (not once per case)
    app_module.load_command = functools.cache(app_module.load_command)

    def on_alarm(signum, frame):
        raise TimeoutError("case took too long")

    signal.signal(signal.SIGALRM, on_alarm)
    out = []
    for argv in json.loads(sys.stdin.read()):
        signal.alarm({limit})
        try:
            res = CliRunner().invoke(app, argv)
            code, so, se = res.exit_code, res.stdout, res.stderr
            if res.exception is not None and not isinstance(res.exception, SystemExit):
                code, se = -1, se + repr(res.exception)
        except TimeoutError as exc:
            code, so, se = -2, "", str(exc)
        signal.alarm(0)
        out.append([code, so, se])
    print(json.dumps(out))
""")


def _limits() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY, MEMORY))


def run_batch(cases: list[list[str]]) -> list[tuple[int, str, str]]:
    """Run the CLI on each argv in one subprocess (1 GiB address space, LIMIT_S a case)."""
    proc = subprocess.run([sys.executable, "-c", _DRIVER.format(limit=LIMIT_S)],
                          input=json.dumps(cases), capture_output=True, text=True,
                          preexec_fn=_limits, timeout=LIMIT_S * len(cases) + 60, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return [tuple(r) for r in json.loads(proc.stdout.strip().splitlines()[-1])]


def test_cli_corpus_under_time_and_memory_limits(corpus: Path, tmp_path: Path) -> None:
    d = tmp_path
    data = (corpus / "run31.mcap").read_bytes()
    chunks = raw_chunks(data)
    flip = bytearray(data)
    flip[(chunks[15].start + chunks[15].end) // 2] ^= 0x10
    (d / "flip.mcap").write_bytes(bytes(flip))
    c = chunks[10]
    (d / "bomb.mcap").write_bytes(data[:c.start] + chunk_record(
        zstd_of_zeros(1 << 30), "zstd", 1 << 30, 0) + data[c.end:])
    sparse_zeros(d / "z1g.mcap", MAGIC, 1 << 30)
    sparse_zeros(d / "tail.mcap", data, 64 << 20)
    make_fifo(d / "pipe.mcap")
    (d / "link.mcap").symlink_to(d / "pipe.mcap")
    (d / "bomb.yaml").write_text(t42_with("  proximal: 0.0625", "  proximal: "
                                          + alias_bomb()))
    (d / "dup.yaml").write_text(t42_with("name: t42", "name: t42\nname: t43"))
    make_fifo(d / "pipe.yaml")
    log_with_raw_messages(d / "nan.mcap", [(S.POM_TAG, pose_bytes([NAN, 0, 0],
                                                                     [0, 0, 0, 1]))])
    log_with_raw_messages(d / "nanms.mcap", [(S.MOTOR_STATE, joint_bytes(
        MOTORS, [NAN, 0], [0, 0], [0, 0]))])
    bad = [  # (argv, needle in the error line)
        (["log", "info", str(d / "pipe.mcap")], "found a FIFO"),
        (["log", "info", str(d / "link.mcap")], "found a FIFO"),
        (["log", "info", "/dev/zero"], "found a character device"),
        (["log", "info", "/dev/urandom"], "found a character device"),
        (["log", "info", ""], "empty path"),
        (["log", "info", str(d / "z1g.mcap")], "all zero"),
        (["log", "info", str(d / "nan.mcap")], "/handcli/pom_tag message 3"),
        (["log", "info", str(d / "nanms.mcap")], "/handcli/motor_state message 3"),
        (["hands", "check", str(d / "bomb.yaml")], "alias"),
        (["hands", "check", str(d / "dup.yaml")], "duplicate key name"),
        (["hands", "check", str(d / "pipe.yaml")], "found a FIFO"),
        (["hands", "check", "/dev/zero"], "found a character device"),
    ]
    good = [  # readable damaged logs: exit 0 and one note line; (argv, messages expected)
        (["log", "info", "--json", str(d / "flip.mcap")],
         len(oracle_messages(chunks, lambda k: k is not chunks[15]))),
        (["log", "info", "--json", str(d / "bomb.mcap")],
         len(oracle_messages(chunks, lambda k: k is not c))),
        (["log", "info", "--json", str(d / "tail.mcap")], len(oracle_messages(
            chunks, lambda k: True))),
    ]
    results = run_batch([a for a, _ in bad] + [a for a, _ in good])
    for (argv, needle), (code, _out, err) in zip(bad, results[:len(bad)], strict=True):
        lines = [ln for ln in err.splitlines() if ln.strip()]
        where = f"{argv}: exit {code}, stderr {err[-400:]!r}"
        assert code == 2 and len(lines) == 1 and lines[0].startswith("handcli: error: "), where
        assert needle in lines[0] and "Traceback" not in err, where
    for (argv, n), (code, out, err) in zip(good, results[len(bad):], strict=True):
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert code == 0 and len(lines) == 1 and lines[0].startswith("handcli: note: "), \
            (argv, code, err)
        s = json.loads(out)
        # + camera_in_hand, and the viewer's URDF and fixed frames
        assert s["recovered"] and s["message_count"] == n + 3
    assert json.loads(results[len(bad)][1])["damaged"] is True
    assert "damaged" in results[len(bad)][2]


def test_real_processes_on_a_fifo_and_a_damaged_log(corpus: Path, tmp_path: Path) -> None:
    data = bytearray((corpus / "run31.mcap").read_bytes())
    c = raw_chunks(bytes(data))[15]
    data[(c.start + c.end) // 2] ^= 0x10
    (tmp_path / "flip.mcap").write_bytes(bytes(data))
    make_fifo(tmp_path / "pipe.mcap")
    run = [sys.executable, "-m", "handcli.cli.app", "log", "info"]
    p = subprocess.run([*run, str(tmp_path / "pipe.mcap")], capture_output=True, text=True,
                       preexec_fn=_limits, timeout=LIMIT_S + 30)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "found a FIFO" in p.stderr
    p = subprocess.run([*run, str(tmp_path / "flip.mcap")], capture_output=True, text=True,
                       preexec_fn=_limits, timeout=LIMIT_S + 30)
    assert p.returncode == 0 and p.stderr.count("\n") == 1, p.stderr
    assert "recovered:    yes, damaged: recovered 303 messages from 31 of 32 chunks" in p.stdout


# --- outputs, ranges and interrupts ------------------------------------------------------


def _lines(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.strip()]


def _unwritable_folder() -> str | None:
    """A folder where not even root may create a file (sysfs), or None."""
    for d in ("/sys", "/proc"):
        try:
            fd, p = tempfile.mkstemp(dir=d)
        except OSError:
            return d
        os.close(fd)
        os.unlink(p)
    return None


def test_outputs_and_options_are_checked_before_any_work(corpus: Path, tmp_path: Path) -> None:
    """Every bad output path and every absurd option value: exit 2 (an unwritable folder:
    7) with one line naming the option, in a subprocess under the time and memory
    limits, before any work (no output file appears)."""
    d = tmp_path
    log = str(corpus / "run31.mcap")
    long = "x" * 300
    est = ["estimate", log, "--max-steps", "1", "-q"]
    tw = ["twiddle", "--sim", "--hand", "t42", "--steps", "2", "-o", str(d / "tw.mcap")]
    wr = ["write", "I", "--sim", "--hand", "t42", "-q"]
    bad = [  # (argv, exit code, needle)
        ([*est, "-o", str(d / f"{long}.npz")], 2, "-o"),
        ([*est, "--plot", str(d / f"{long}.png")], 2, "at most 255 bytes"),
        (["twiddle", "--sim", "-o", str(d / f"{long}.mcap")], 2, "at most 255 bytes"),
        ([*est, "--plot", str(d / "plot.txt")], 2, "ending in .png, .pdf, .svg"),
        ([*est, "-o", "/dev/full"], 2, "found a character device"),
        ([*est, "-o", str(d)], 2, "is a directory"),
        ([*est, "-o", str(d / "no" / "such.npz")], 2, "does not exist"),
        (["estimate", "--sim", "--log", str(d / "a.mcap"), "-o", str(d / "a.mcap")], 2,
         "found the same file"),
        ([*wr, "-o", str(d / "b.mcap"), "--plot", str(d / "b.mcap")], 2, "found the same file"),
        (["write", "x" * 10_000, "--sim", "--hand", "t42"], 2, "at most 64 characters"),
        ([*est, "--particles", str(10 ** 9)], 2, "--particles"),
        ([*est, "--sigma-pos", "1e-300"], 2, "--sigma-pos"),
        ([*est, "--sigma-rot", "1e308"], 2, "--sigma-rot"),
        ([*tw, "--dwell", "1e9"], 2, "--dwell"),
        ([*tw, "--settle", "1e300"], 2, "--settle"),
        ([*tw, "--window", "1e308"], 2, "--window"),
        ([*tw, "--tag-noise-rot", "1e308"], 2, "--tag-noise-rot"),
        ([*tw, "--tag-noise-pos", "1e308"], 2, "--tag-noise-pos"),
        ([*tw, "--motor-noise", "1e308"], 2, "--motor-noise"),
        ([*tw, "--frame-rate", "1e308"], 2, "--frame-rate"),
        ([*tw, "--dropout", "1"], 2, "--dropout"),
        ([*tw[:4], "--steps", str(10 ** 9), "-o", str(d / "st.mcap")], 2, "--steps"),
        (["track", "--sim", "--steps", str(10**9)], 2, "--steps"),
        ([*wr, "--window", "1e308"], 2, "--window"),
    ]
    ro = _unwritable_folder()
    if ro is not None:
        bad += [([*est, "-o", f"{ro}/x.npz"], 7, "not writable"),
                ([*est, "--plot", f"{ro}/x.png"], 7, "not writable"),
                (["twiddle", "--sim", "-o", f"{ro}/x.mcap"], 7, "not writable")]
    before = set(os.listdir(d))
    results = run_batch([a for a, _, _ in bad])
    for (argv, want, needle), (code, _out, err) in zip(bad, results, strict=True):
        lines = _lines(err)
        where = f"{argv[:3]}...{argv[-2:]}: exit {code}, stderr {err[-300:]!r}"
        assert code == want and len(lines) == 1 and lines[0].startswith("handcli: error: "), \
            where
        assert needle in lines[0] and "Traceback" not in err, where
    assert set(os.listdir(d)) == before  # nothing written, no temporary file left


def _fsize_limit(limit: int):
    def apply() -> None:
        _limits()
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # write() fails with EFBIG instead
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


def _cli(argv: list[str], preexec=_limits) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "handcli.cli.app", *argv],
                          capture_output=True, text=True, preexec_fn=preexec,
                          timeout=LIMIT_S + 60, cwd=REPO)


def test_a_full_disk_leaves_the_old_file_or_nothing(corpus: Path, tmp_path: Path) -> None:
    """RLIMIT_FSIZE stands in for a full disk (no root needed): a write past it fails
    with EFBIG. Outputs written whole keep the old file or leave nothing; a streamed
    log is cut off where the disk filled and reads back as recovered. Exit 7, one line
    naming the file."""
    old = tmp_path / "est.npz"
    old.write_bytes(b"the previous estimate")
    p = _cli(["estimate", str(REPO / "sample_logs" / "t42_MC.mcap"), "--max-steps", "2", "-q",
              "-o", str(old),
              "--plot", str(tmp_path / "p.png"), "--overwrite"], _fsize_limit(2000))
    lines = _lines(p.stderr)
    assert p.returncode == 7 and len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    assert f"{old}: cannot write it (the file size limit was reached); the old file was " \
        "kept" in lines[0]
    assert old.read_bytes() == b"the previous estimate"
    assert sorted(os.listdir(tmp_path)) == ["est.npz"]  # no plot, no temporary file

    out = tmp_path / "tw.mcap"
    p = _cli(["twiddle", "--sim", "--hand", "t42", "--steps", "3", "--log", str(out)],
             _fsize_limit(40_000))
    lines = _lines(p.stderr)
    # where the run records (said once it starts), then the one error line
    assert p.returncode == 7 and len(lines) == 2 and "Traceback" not in p.stderr, p.stderr
    assert lines[0] == f"handcli: recording the run to {out}"
    assert lines[1].startswith(f"handcli: error: log {out}: cannot write it (the file size "
                               "limit was reached); the log is cut off at byte 40000")
    assert out.stat().st_size == 40_000
    log = read_log(out)
    assert log.recovered and "cut off" in log.recovery_note


def test_a_log_that_never_started_leaves_no_file(tmp_path: Path, monkeypatch) -> None:
    """A Ctrl-C (or any failure) while the writer writes the log's preamble removes the
    file: a log is either absent or readable, never a header alone."""
    import handcli.logs.writer as W

    def interrupt(hand):
        raise KeyboardInterrupt

    monkeypatch.setattr(W, "hand_urdf", interrupt)
    p = tmp_path / "never.mcap"
    with pytest.raises(KeyboardInterrupt):
        LogWriter(p, hand_yaml=T42)
    assert not p.exists()
    code = ("import sys; from handcli.logs.writer import LogWriter\n"
            "from handcli.errors import OutputError\n"
            f"try:\n    LogWriter({str(tmp_path / 'full.mcap')!r}, hand_yaml=open("
            f"{str(REPO / 'hands' / 't42.yaml')!r}).read())\n"
            "except OutputError as e:\n    print(e); sys.exit(7)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       preexec_fn=_fsize_limit(300), timeout=LIMIT_S + 30, cwd=REPO)
    assert r.returncode == 7 and "cannot write it" in r.stdout, r.stdout + r.stderr
    assert not (tmp_path / "full.mcap").exists()


def test_two_writers_of_one_log(tmp_path: Path) -> None:
    """A second writer of a log being written (``twiddle -o X --overwrite`` twice at
    once) is refused before it truncates anything: the first run's log stays whole. A
    log removed or replaced under its writer is reported when the writer closes."""
    p = tmp_path / "one.mcap"
    with LogWriter(p, hand_yaml=T42) as first:
        first.motor_command(1, MOTORS, [0.1, 0.2])
        with pytest.raises(OutputError, match="another process is writing it"):
            LogWriter(p, hand_yaml=T42, overwrite=True)
        first.motor_command(2, MOTORS, [0.2, 0.2])
    log = read_log(p)
    assert not log.recovered and len(log.motor_command_t) == 2
    with LogWriter(p, hand_yaml=T42, overwrite=True) as again:  # closed: replaced at will
        again.motor_command(3, MOTORS, [0.0, 0.0])
    assert len(read_log(p).motor_command_t) == 1

    w = LogWriter(tmp_path / "gone.mcap", hand_yaml=T42)
    (tmp_path / "gone.mcap").unlink()
    (tmp_path / "gone.mcap").write_bytes(b"someone else's file")
    with pytest.raises(OutputError, match="removed or replaced by another process"):
        w.close()
    assert (tmp_path / "gone.mcap").read_bytes() == b"someone else's file"


_INTERRUPTER = textwrap.dedent("""
    import os, signal, sys
    delay, watch, argv = float(sys.argv[1]), sys.argv[2], sys.argv[3:]
    state = {"seen": not watch, "handled": False}

    def fire(signum, frame):
        # the SIGINT goes out once handcli's start-up handler has been put in place
        # (until then, the interpreter starting, try again 1 ms of CPU time later) and,
        # with a file to watch, ``delay`` s of CPU time after that file appeared
        # (checked every 1 ms). The command puts Python's default handler back while it
        # runs, so a check that first runs then (a signal handler waits for the main
        # thread's long C calls) knows the start-up handler from the module being
        # imported whole
        app = sys.modules.get("handcli.cli.app")
        state["handled"] = state["handled"] or getattr(app, "main", None) is not None or \
            signal.getsignal(signal.SIGINT) not in (signal.default_int_handler,
                                                     signal.SIG_IGN)
        if not state["handled"]:
            signal.setitimer(signal.ITIMER_PROF, 0.001)
        elif not state["seen"]:
            state["seen"] = os.path.exists(watch)
            signal.setitimer(signal.ITIMER_PROF, delay if state["seen"] else 0.001)
        else:
            os.kill(os.getpid(), signal.SIGINT)

    signal.signal(signal.SIGPROF, fire)
    signal.setitimer(signal.ITIMER_PROF, 0.001 if watch else max(delay, 1e-6))
    sys.argv = ["handcli", *argv]
    from handcli.cli.app import main
    try:
        main()
    finally:  # a run that ended first exits as it ended (a timer left armed would kill
        signal.setitimer(signal.ITIMER_PROF, 0)  # the interpreter as it shuts down)
""")


def test_ctrl_c_from_the_first_statement_of_the_command(tmp_path: Path) -> None:
    """A SIGINT after a seeded amount of the process's own CPU time (not wall-clock:
    ITIMER_PROF): from the first statement of the entry point (imports, option
    parsing), and 0 to 40 ms (and up to 120 ms) of CPU time after the log file
    appeared: always exit 130, one error line (after the line saying where the run
    is recorded, once it has started), no traceback, and a log that is absent or
    complete."""
    out = tmp_path / "run.mcap"
    argv = ["twiddle", "--sim", "--hand", "t42", "--steps", "10", "--log", str(out)]
    usage0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    p = subprocess.run([sys.executable, "-c", _INTERRUPTER, "1000", "", *argv],
                       capture_output=True, text=True, timeout=LIMIT_S + 60, cwd=REPO)
    usage1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    assert p.returncode == 0, p.stderr
    cpu = (usage1.ru_utime + usage1.ru_stime) - (usage0.ru_utime + usage0.ru_stime)
    rng = np.random.default_rng(19)
    # the command's own code starts at about half of a run's CPU time (the imports)
    trials = [(float(cpu * x), "") for x in sorted(10 ** rng.uniform(-3, np.log10(0.45), 6))]
    # the log appears about 0.45 s before the run ends (T42, 10 steps, a quiet machine)
    trials += [(float(x), "log") for x in [*rng.uniform(0, 0.04, 2), rng.uniform(0.04, 0.12)]]

    def trial(k: int, delay: float, watch: str) -> tuple[subprocess.CompletedProcess, Path]:
        log = tmp_path / f"run{k}.mcap"  # a log per trial: two trials run at once
        args = [a if a != str(out) else str(log) for a in argv]
        return subprocess.run([sys.executable, "-c", _INTERRUPTER, repr(delay),
                               str(log) if watch else "", *args], capture_output=True,
                              text=True, timeout=LIMIT_S + 60, cwd=REPO), log

    # the delays are CPU time of each process, so running two at once changes nothing
    with ThreadPoolExecutor(2) as pool:
        runs = list(pool.map(trial, range(len(trials)), *zip(*trials, strict=True)))
    for (delay, watch), (p, out) in zip(trials, runs, strict=True):
        lines = _lines(p.stderr)
        where = (f"SIGINT after {delay:.3f} s CPU{' from the log appearing' if watch else ''}:"
                 f" exit {p.returncode}, {p.stderr[-500:]!r}")
        assert p.returncode == 130 and lines and "Traceback" not in p.stderr, where
        assert lines[-1].startswith("handcli: error: interrupted"), where
        assert lines[:-1] in ([], [f"handcli: recording the run to {out}"]), where
        if out.exists():  # (interrupted while its preamble was written: removed)
            assert not read_log(out).recovered, where  # closed: a summary and a footer


def test_track_sim_records_its_log(tmp_path: Path) -> None:
    """``track --sim --log X`` writes X (estimation and tracking), a complete log."""
    out = tmp_path / "track.mcap"
    p = _cli(["track", "--sim", "--steps", "2", "-q", "--log", str(out)])
    assert p.returncode == 0, p.stderr
    log = read_log(out)
    assert not log.recovered and len(log.motor_command_t) > 2


def test_a_file_name_that_is_not_utf8_under_a_strict_stdout(corpus: Path, tmp_path: Path) -> None:
    """A log whose name is not UTF-8 (byte 0xff), printed on a strict UTF-8 stdout:
    the name is written back as its bytes, exit 0 (before: UnicodeEncodeError, exit 1)."""
    name = os.fsdecode(b"\xff.mcap")
    shutil.copy(corpus / "run31.mcap", tmp_path / name)
    env = {**os.environ, "PYTHONIOENCODING": "utf-8:strict"}
    p = subprocess.run([sys.executable, "-m", "handcli.cli.app", "log", "info",
                        str(tmp_path / name)], capture_output=True, env=env,
                       preexec_fn=_limits, timeout=LIMIT_S + 30, cwd=REPO)
    assert p.returncode == 0 and not p.stderr, p.stderr
    assert b"\xff.mcap" in p.stdout.splitlines()[0]


_CACHE_ON_A_FULL_DISK = textwrap.dedent("""
    import os, resource, signal, sys
    sys.path.insert(0, sys.argv[1])
    from handcli import _jit
    _jit.start()
    import kern
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # write() fails with EFBIG instead
    resource.setrlimit(resource.RLIMIT_FSIZE, (64, 64))
    print(kern.twice(21))
""")


def test_a_kernel_cache_that_cannot_be_written_is_no_error(tmp_path: Path) -> None:
    """The first run after install compiles the kernels and saves them to numba's
    cache: on a full disk (RLIMIT_FSIZE) that save fails, and the kernel must still
    run from memory (before: the OSError escaped the kernel's call, exit 1 as an
    internal error in the middle of the work). No temporary cache file is left."""
    (tmp_path / "kern.py").write_text("import numba\n\n@numba.njit(cache=True)\n"
                                      "def twice(x):\n    return 2 * x\n")
    cache = tmp_path / "cache"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache),
           "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    p = subprocess.run([sys.executable, "-c", _CACHE_ON_A_FULL_DISK, str(tmp_path)],
                       capture_output=True, text=True, env=env, preexec_fn=_limits,
                       timeout=LIMIT_S + 60, cwd=REPO)
    assert p.returncode == 0 and p.stdout.strip() == "42", p.stderr[-1500:]
    assert not [f for f in cache.rglob("*") if ".tmp." in f.name]


def test_an_input_name_longer_than_the_file_system_takes(corpus: Path, tmp_path: Path) -> None:
    """An input whose name is over NAME_MAX (or whose path is over PATH_MAX), given to
    every kind of reader: exit 2 and one line naming it (before: Python's
    ``Path.exists()`` raised ``OSError: File name too long``, exit 1 as an internal
    error)."""
    long = str(tmp_path / ("x" * 300))
    deep = "/" + "/".join(["a" * 200] * 25)
    log = str(corpus / "run31.mcap")
    img = str(REPO / "samples" / "tags_model_o.png")
    cases = [  # (argv, needle)
        (["log", "info", long + ".mcap"], "at most 255 bytes, found one of 305"),
        (["log", "info", deep + ".mcap"], "expected a path of at most"),
        (["hands", "check", long + ".yaml"], "at most 255 bytes"),
        (["hands", "show", long], "at most 255 bytes"),
        (["estimate", long + ".mcap", "-q"], "at most 255 bytes"),
        (["estimate", log, "--hand", long + ".yaml", "-q"], "at most 255 bytes"),
        (["track", log, "--estimate", long + ".npz", "-q"], "at most 255 bytes"),
        (["tags", img, "-i", long + ".yaml", "--tag-size", "0.03"], "at most 255 bytes"),
        (["twiddle", "--sim", "--hand", "t42", "--calibration", long + ".yaml", "-o",
          str(tmp_path / "tw.mcap")], "at most 255 bytes"),
        (["scan", "--port", "virtual", "--setup", long + ".yaml"], "at most 255 bytes"),
    ]
    results = run_batch([a for a, _ in cases])
    for (argv, needle), (code, _out, err) in zip(cases, results, strict=True):
        lines = _lines(err)
        where = f"{argv[:2]}: exit {code}, stderr {err[-300:]!r}"
        assert code == 2 and len(lines) == 1 and lines[0].startswith("handcli: error: "), where
        assert needle in lines[0] and ("x" * 30 in lines[0] or "a" * 30 in lines[0]), where
        assert len(lines[0]) < 300, where
    assert sorted(os.listdir(tmp_path)) == []


def test_a_full_disk_under_the_temporary_log_of_a_run(tmp_path: Path) -> None:
    """``write`` records its run to a temporary log when no --log is given; when that
    log meets a full disk the one line says so and that it was removed (before: "log
    /tmp/handcli-write-....mcap: ... cut off at byte N (every complete chunk before it
    is readable)", a file the user never named and that was deleted at exit). The plot
    keeps its old bytes."""
    plot = tmp_path / "p.png"
    plot.write_bytes(b"the previous plot")
    p = _cli(["write", "I", "--sim", "--hand", "t42", "-q", "--plot", str(plot), "--overwrite"],
             _fsize_limit(2000))
    lines = _lines(p.stderr)
    assert p.returncode == 7 and len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    assert lines[0].startswith("handcli: error: the run's temporary log ") and \
        lines[0].endswith("(no --log given): cannot write it (the file size limit was "
                          "reached); it was removed"), lines[0]
    assert not Path(lines[0].split("temporary log ")[1].split(" ")[0]).exists()
    assert plot.read_bytes() == b"the previous plot"
    assert sorted(os.listdir(tmp_path)) == ["p.png"]
