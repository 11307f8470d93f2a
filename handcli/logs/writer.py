"""Write a handcli run to an MCAP log (ros2 profile, CDR, standard ROS 2 types).

The log is self-contained: the hand description YAML, an optional calibration, the
tool version, the command line and (in simulation) the noise and mismatch model go
into the file as attachments and metadata before the first message.

For viewers (Foxglove's 3-D panel draws the hand from the log alone): when the hand
YAML is a valid hand description, its URDF (:mod:`handcli.viz.urdf`) is attached
(``hand.urdf``) and sent once on ``/robot_description`` (transient-local, with the
fixed joints' frames on ``/tf_static``) just before the first message, and every
``joint_estimate`` and ``joint_truth`` record is followed by the joint frames on
``/tf`` (the truth's under the prefix ``truth/``, with its own URDF on
``/handcli/robot_description_truth``).

Crash safety: messages are grouped into small chunks (64 KiB uncompressed by
default). Every record, and so every finished chunk, is handed to the operating
system as soon as it is written, so a process killed with SIGKILL leaves every
completed chunk on disk for :func:`handcli.logs.reader.read_log` to recover.
:meth:`LogWriter.flush` ends the current chunk early (call it after each twiddle step
to lose at most the step in progress). The file is written straight to its final
path; :meth:`LogWriter.close` (or leaving the ``with`` block, also on an exception)
writes the summary and footer.

See ``docs/log-format.md`` for topics, frames and units.
"""

from __future__ import annotations

import json
import math
import os
import signal
import stat
import sys
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import yaml

try:
    import fcntl
except ImportError:  # not on Windows: no lock, the rest works
    fcntl = None  # type: ignore[assignment]
from numpy.typing import ArrayLike

from handcli import __version__
from handcli.description import parse_hand
from handcli.errors import HandDescriptionError, InputError, OutputError
from handcli.files import output_error
from handcli.logs import schema as S
from handcli.model import se3
from handcli.model.hand import HandModel
from handcli.viz.urdf import HAND_LINK, TRUTH_PREFIX, TRUTH_RGBA, FramePQ, FrameSource, hand_urdf

ATTACHMENT_HAND = "hand.yaml"
ATTACHMENT_CALIBRATION = "calibration.yaml"
ATTACHMENT_SIM_MODEL = "sim_model.json"
METADATA_HANDCLI = "handcli"
METADATA_RUN = "run"
METADATA_SIM_MODEL = "sim_model"


@contextmanager
def _whole_record() -> Iterator[None]:
    """Hold Ctrl-C (SIGINT) off while one record goes into the MCAP writer.

    mcap's Writer counts a message in its statistics before it writes the message: an
    interrupt between the two left a summary counting a message the data section did
    not hold (the SIGINT test of tests/test_reliability_crash.py, 2 runs in 9),
    and read_log rightly refuses such a file. A SIGINT that arrives meanwhile is
    remembered and raised again as soon as the record is whole, through the handler
    that was in place (KeyboardInterrupt by default). Python runs signal handlers in
    the main thread only (a signal mask would not do: numpy's and numba's threads
    take the signal), so the writer does this there; elsewhere records go unguarded.
    """
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGINT) is None:    # not Python's handler: left alone
        yield
        return
    held: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if held:
            signal.raise_signal(signal.SIGINT)


class _OsFile:
    """Unbuffered file for mcap's Writer: every write goes straight to the OS.

    The file is locked (``flock``, exclusive) for as long as it is open: a second
    writer of the same path (two ``twiddle -o X --overwrite`` at once) is refused
    before it truncates anything, with an OutputError. The first write that fails (a
    full disk, a file size limit) raises OutputError naming the log; later writes are
    refused at once, so closing writes nothing more.
    """

    def __init__(self, path: Path, overwrite: bool) -> None:
        self.path = path
        flags = os.O_WRONLY | os.O_CREAT | getattr(os, "O_CLOEXEC", 0) | \
            getattr(os, "O_NONBLOCK", 0) | (0 if overwrite else os.O_EXCL)  # a FIFO: no wait
        self._fd = os.open(path, flags, 0o644)
        self.failed: OutputError | None = None
        try:
            if fcntl is not None:
                fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            st = os.fstat(self._fd)
            if not stat.S_ISREG(st.st_mode):
                raise InputError(f"log {path}: expected a regular file (or a new name), "
                                 "found another kind of file")
            os.set_blocking(self._fd, True)
            os.ftruncate(self._fd, 0)       # only once the lock is ours
        except BlockingIOError:
            os.close(self._fd)
            raise OutputError(f"log {path}: another process is writing it (the file is "
                              "locked); nothing was written, choose another name") from None
        except BaseException:
            os.close(self._fd)
            raise
        self.inode = (st.st_dev, st.st_ino)
        self._pos = 0

    def write(self, data: bytes) -> int:
        if self.failed is not None:
            raise self.failed
        view = memoryview(data)
        try:
            while view:
                n = os.write(self._fd, view)
                view = view[n:]
                self._pos += n
        except OSError as exc:
            self.failed = output_error(self.path, exc, f"log {self.path}",
                                       f"the log is cut off at byte {self._pos} (every "
                                       "complete chunk before it is readable)")
            raise self.failed from None
        return len(data)

    def replaced(self) -> bool:
        """Whether the path no longer names this file (another process removed or
        replaced it while this one wrote)."""
        try:
            st = os.stat(self.path)
        except OSError:
            return True
        return (st.st_dev, st.st_ino) != self.inode

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:  # every write is already in the OS
        pass

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def _jsonable(obj: Any) -> Any:
    """Plain JSON types of obj (numpy scalars/arrays converted, non-finite floats -> None)."""
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "tolist"):
        return _jsonable(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _str_dict(name: str, data: Mapping[str, Any] | None) -> dict[str, str]:
    if data is None:
        return {}
    out = {}
    for k, v in data.items():
        if not isinstance(k, str) or not isinstance(v, str):
            raise InputError(f"log metadata {name!r}: keys and values must be str, "
                             f"found {k!r}: {type(v).__name__}")
        out[k] = v
    return out


def _viewable_hand(hand_yaml: str) -> HandModel | None:
    """The hand of the YAML text, or None when it is not a valid hand description (then
    the log has no URDF and no joint frames; tests write logs with stand-in texts)."""
    try:
        return parse_hand(hand_yaml, source="hand.yaml")
    except HandDescriptionError:
        return None


def _tf_items(t_ns: int, frames: list[FramePQ]) -> list[tuple[int, str, str, Any, Any]]:
    """TFMessage items (t, parent, child, p, q) of frames."""
    return [(t_ns, pa, ch, p, q) for pa, ch, p, q in frames]


def _hand_name(hand_yaml: str) -> str:
    try:

        doc = yaml.safe_load(hand_yaml)
    except Exception:
        return ""
    if isinstance(doc, dict) and isinstance(doc.get("name"), str):
        return doc["name"]
    return ""


class LogWriter:
    """Context manager writing one handcli MCAP log.

    Args:
        path: the .mcap file to create. Its parent directory must exist; an existing
            file is refused unless ``overwrite=True``.
        hand_yaml: the hand description YAML text (stored as attachment ``hand.yaml``).
        metadata: extra run metadata (str -> str), stored as MCAP metadata ``run``.
        command_line: the command line (default ``sys.argv``), stored as JSON in
            metadata ``handcli``.
        chunk_size: chunk size in bytes (uncompressed) before a chunk is ended.
        overwrite: replace an existing file.
        calibration_yaml: optional calibration text (attachment ``calibration.yaml``).
        sim_model: optional noise/mismatch model of a simulated run (any JSON-able
            mapping); stored as attachment ``sim_model.json`` and, one JSON value per
            top-level key, as metadata ``sim_model``.
        compression: chunk compression, ``"zstd"`` (default), ``"lz4"`` or ``"none"``.

    All times ``t_ns`` are integer nanoseconds (>= 0): the message header stamp and
    the MCAP log_time and publish_time. Messages are stored in call order and the
    reader groups twiddle steps by that order, so write each record when it happens.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        hand_yaml: str,
        metadata: dict[str, str] | None = None,
        command_line: list[str] | None = None,
        chunk_size: int = 64 * 1024,
        overwrite: bool = False,
        calibration_yaml: str | None = None,
        sim_model: Mapping[str, Any] | None = None,
        compression: str = "zstd",
    ) -> None:
        from mcap.writer import CompressionType

        self.path = Path(path)
        if not isinstance(hand_yaml, str):
            raise InputError(f"log {self.path}: hand_yaml must be the YAML text (str), "
                             f"found {type(hand_yaml).__name__}")
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}.get(compression)
        if comp is None:
            raise InputError(f"log {self.path}: compression must be zstd, lz4 or none, "
                             f"found {compression!r}")
        if chunk_size < 1:
            raise InputError(f"log {self.path}: chunk_size must be positive, found {chunk_size}")
        run_meta = _str_dict(METADATA_RUN, metadata)
        parent = self.path.parent
        if not parent.is_dir():
            raise InputError(f"log {self.path}: directory {parent} does not exist")
        if self.path.is_dir():
            raise InputError(f"log {self.path}: is a directory, expected a file name")
        if self.path.exists() and not overwrite:
            raise InputError(f"log {self.path}: file exists; refusing to overwrite it "
                             "(choose another name or pass overwrite)")
        try:
            self._file = _OsFile(self.path, overwrite)
        except FileExistsError:
            raise InputError(f"log {self.path}: file exists; refusing to overwrite it "
                             "(choose another name or pass overwrite)") from None
        except OSError as exc:
            raise InputError(f"log {self.path}: cannot create it: {exc.strerror}") from None

        try:
            self._start(comp, chunk_size, hand_yaml, command_line, calibration_yaml,
                        sim_model, run_meta)
        except BaseException:
            # a failure or a Ctrl-C before the log was started leaves no log at all
            # (not a header without a summary)
            self._file.close()
            if not self._file.replaced():
                self.path.unlink(missing_ok=True)
            raise

    def _start(self, comp: Any, chunk_size: int, hand_yaml: str,
               command_line: list[str] | None, calibration_yaml: str | None,
               sim_model: Mapping[str, Any] | None, run_meta: dict[str, str]) -> None:
        """Everything that makes the log self-contained, written before any message."""
        from mcap.writer import Writer

        self._closed = False
        self._seq = 0
        self.message_count = 0
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=comp)
        self._writer.start(profile=S.PROFILE, library=f"handcli/{__version__}")

        # Preamble: everything that makes the log self-contained, before any chunk, so
        # that it survives a crash at any later point.
        now = time.time_ns()
        argv = list(sys.argv) if command_line is None else [str(a) for a in command_line]
        info = {
            "format": S.FORMAT_NAME,
            "format_version": S.FORMAT_VERSION,
            "tool": "handcli",
            "tool_version": __version__,
            "command_line": json.dumps(argv),
            "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
            "hand_name": _hand_name(hand_yaml),
            "simulated": "true" if sim_model is not None else "false",
        }
        self._writer.add_metadata(METADATA_HANDCLI, info)
        self._writer.add_attachment(now, 0, ATTACHMENT_HAND, "application/yaml",
                                    hand_yaml.encode("utf-8"))
        self._hand = _viewable_hand(hand_yaml)
        self._urdf = hand_urdf(self._hand) if self._hand is not None else None
        if self._urdf is not None:
            self._writer.add_attachment(now, 0, S.ATTACHMENT_URDF, "application/xml",
                                        self._urdf.encode("utf-8"))
        if calibration_yaml is not None:
            self._writer.add_attachment(now, 0, ATTACHMENT_CALIBRATION, "application/yaml",
                                        calibration_yaml.encode("utf-8"))
        if sim_model is not None:
            model = _jsonable(sim_model)
            self._writer.add_attachment(now, 0, ATTACHMENT_SIM_MODEL, "application/json",
                                        json.dumps(model, indent=1).encode("utf-8"))
            self._writer.add_metadata(METADATA_SIM_MODEL, {
                str(k): v if isinstance(v, str) else json.dumps(v) for k, v in model.items()})
        if run_meta:
            self._writer.add_metadata(METADATA_RUN, run_meta)

        # the viewers' topics (module doc): sent before the first message, and the
        # truth's before the first ground truth
        self._frames = FrameSource(self._hand) if self._hand is not None else None
        self._view_started = self._truth_started = self._hand is None
        self._camera_in_hand: np.ndarray | None = None
        self._pom_in_camera: np.ndarray | None = None
        self._channels: dict[str, int] = {}
        schema_ids: dict[str, int] = {}
        for spec in S.TOPICS.values():
            if spec.msgtype not in schema_ids:
                schema_ids[spec.msgtype] = self._writer.register_schema(
                    spec.msgtype, S.SCHEMA_ENCODING, S.MSGDEFS[spec.msgtype].encode())
            self._channels[spec.topic] = self._writer.register_channel(
                spec.topic, S.MESSAGE_ENCODING, schema_ids[spec.msgtype],
                {"offered_qos_profiles": S.offered_qos_profiles(
                    latched=spec.latched, depth=1 if spec.latched else 10)})

    # --- plumbing ---------------------------------------------------------------------

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        try:
            self.close()
        except OutputError:
            if exc_type is None:  # else the error in flight (a failed write, Ctrl-C) wins
                raise

    def _check_open(self) -> None:
        if self._closed:
            raise InputError(f"log {self.path}: already closed")

    def _t(self, topic: str, t_ns: int) -> int:
        """Checked time: a non-negative integer ns whose seconds fit int32 (until 2038)."""
        self._check_open()
        try:
            t = int(t_ns)
        except (TypeError, ValueError):
            t = -1
        if t != t_ns or not 0 <= t < 2**31 * 1_000_000_000:
            raise InputError(f"log {self.path}: {topic}: time must be a non-negative integer "
                             f"number of ns below 2**31 s, found {t_ns!r}")
        return t

    def _write(self, topic: str, t: int, data: bytes) -> None:
        if not self._view_started:          # the hand for viewers, once, at the start
            self._view_started = True
            self._write(S.ROBOT_DESCRIPTION, t, S.encode_string(self._urdf))
            self._write(S.TF_STATIC, t, S.encode_tf_message(
                _tf_items(t, self._frames.fixed())))
        with _whole_record():
            self._writer.add_message(self._channels[topic], log_time=t, data=data,
                                     publish_time=t, sequence=self._seq & 0xFFFFFFFF)
            self._seq += 1
            self.message_count += 1

    def _pose(self, topic: str, pose: ArrayLike) -> tuple[list[float], list[float]]:
        T = np.asarray(pose, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InputError(f"log {self.path}: {topic}: expected a finite 4x4 pose, "
                             f"found shape {T.shape}")
        R = T[:3, :3]
        err = float(np.max(np.abs(R.T @ R - np.eye(3))))
        if err > 1e-6 or np.linalg.det(R) < 0 or np.any(T[3] != (0, 0, 0, 1)):
            raise InputError(f"log {self.path}: {topic}: pose is not a rigid transform "
                             f"(|R^T R - I| = {err:.2e}, last row {T[3].tolist()})")
        p, q = se3.pq_from_pose(T)
        return p.tolist(), q.tolist()

    def _vector(self, topic: str, field: str, values: ArrayLike, n: int | None) -> list[float]:
        v = np.asarray(values, dtype=float).reshape(-1)
        if n is not None and v.shape[0] != n:
            raise InputError(f"log {self.path}: {topic}: {field} has {v.shape[0]} values, "
                             f"expected {n} (one per name)")
        return v.tolist()

    def _joint_state(self, topic: str, t_ns: int, names: Sequence[str], position: ArrayLike,
                     velocity: ArrayLike = (), effort: ArrayLike = ()) -> None:
        t_ns = self._t(topic, t_ns)
        names = [str(n) for n in names]
        n = len(names)
        pos = self._vector(topic, "position", position, n)
        vel = self._vector(topic, "velocity", velocity, None)
        eff = self._vector(topic, "effort", effort, None)
        for field, v in (("velocity", vel), ("effort", eff)):
            if len(v) not in (0, n):
                raise InputError(f"log {self.path}: {topic}: {field} has {len(v)} values, "
                                 f"expected {n} (one per name) or none")
        self._write(topic, t_ns, S.encode_joint_state(t_ns, names, pos, vel, eff))

    # --- topics -----------------------------------------------------------------------

    def motor_command(self, t_ns: int, names: Sequence[str], positions: ArrayLike) -> None:
        """Commanded motor positions: names (d_a,), positions (d_a,) rad from calibrated zero.

        Each call starts a twiddle step in :meth:`HandLog.steps`.
        """
        self._joint_state(S.MOTOR_COMMAND, t_ns, names, positions)

    def motor_state(self, t_ns: int, names: Sequence[str], positions: ArrayLike,
                    velocities: ArrayLike, efforts: ArrayLike) -> None:
        """Motor readings (d_a,) each: position rad, velocity rad/s, effort = current A."""
        self._joint_state(S.MOTOR_STATE, t_ns, names, positions, velocities, efforts)

    def pom_tag(self, t_ns: int, tag_in_camera: ArrayLike) -> None:
        """POM tag pose (4, 4) in the camera frame (m), one per camera frame it was seen."""
        t_ns = self._t(S.POM_TAG, t_ns)
        p, q = self._pose(S.POM_TAG, tag_in_camera)
        self._write(S.POM_TAG, t_ns, S.encode_pose_stamped(t_ns, S.CAMERA_FRAME, p, q))
        self._pom_in_camera = np.asarray(tag_in_camera, dtype=float)

    def palm_tag(self, t_ns: int, tag_in_camera: ArrayLike) -> None:
        """Palm tag pose (4, 4) in the camera frame (m)."""
        t_ns = self._t(S.PALM_TAG, t_ns)
        p, q = self._pose(S.PALM_TAG, tag_in_camera)
        self._write(S.PALM_TAG, t_ns, S.encode_pose_stamped(t_ns, S.CAMERA_FRAME, p, q))

    def camera_in_hand(self, t_ns: int, camera_in_hand: ArrayLike) -> None:
        """Camera pose (4, 4) in the hand frame (m): TFMessage, parent "hand", child "camera"."""
        t_ns = self._t(S.CAMERA_IN_HAND, t_ns)
        p, q = self._pose(S.CAMERA_IN_HAND, camera_in_hand)
        self._write(S.CAMERA_IN_HAND, t_ns, S.encode_tf_message(
            [(t_ns, S.HAND_FRAME, S.CAMERA_FRAME, p, q)]))
        self._camera_in_hand = np.asarray(camera_in_hand, dtype=float)

    def joint_truth(self, t_ns: int, names: Sequence[str], angles: ArrayLike) -> None:
        """Ground-truth joint angles (d_c,) rad (simulation), names like "thumb_proximal".

        Followed by the truth's joint frames on ``/tf`` (prefix ``truth/``); the first
        one also by the truth's URDF and fixed frames."""
        self._joint_state(S.JOINT_TRUTH, t_ns, names, angles)
        if not self._truth_started and self._joint_frames_apply(names, angles):
            self._truth_started = True
            t = int(t_ns)
            self._write(S.ROBOT_DESCRIPTION_TRUTH, t, S.encode_string(hand_urdf(
                self._hand, prefix=TRUTH_PREFIX, rgba=TRUTH_RGBA, uniform=True)))
            root: list[FramePQ] = [(HAND_LINK, TRUTH_PREFIX + HAND_LINK, (0.0, 0.0, 0.0),
                                    (0.0, 0.0, 0.0, 1.0))]
            self._write(S.TF_STATIC, t, S.encode_tf_message(
                _tf_items(t, root + self._frames.fixed(TRUTH_PREFIX))))
        self._joint_frames(int(t_ns), names, angles, TRUTH_PREFIX)

    def joint_estimate(self, t_ns: int, names: Sequence[str], mean: ArrayLike,
                       std: ArrayLike) -> None:
        """Joint estimate: mean (d_c,) rad in position, std (d_c,) rad in velocity.

        Followed by the estimate's joint frames on ``/tf``."""
        names = list(names)
        self._joint_state(S.JOINT_ESTIMATE, t_ns, names, mean,
                          self._vector(S.JOINT_ESTIMATE, "std", std, len(names)))
        self._joint_frames(int(t_ns), names, mean, "")

    def _joint_frames_apply(self, names: Sequence[str], angles: ArrayLike) -> bool:
        """Whether joint angles can be drawn: a viewable hand, its joints, finite values."""
        return (self._hand is not None and list(names) == self._hand.joint_names
                and bool(np.all(np.isfinite(np.asarray(angles, dtype=float)))))

    def _joint_frames(self, t_ns: int, names: Sequence[str], angles: ArrayLike,
                      prefix: str) -> None:
        """/tf: the revolute joints at ``angles``, the grasp frame (eq. 5) and the last
        observed POM (camera_in_hand @ pom_tag) under it, every frame name prefixed."""
        if not self._joint_frames_apply(names, angles):
            return
        pom = None
        if self._camera_in_hand is not None and self._pom_in_camera is not None:
            pom = self._camera_in_hand @ self._pom_in_camera
        self._write(S.TF, t_ns, S.encode_tf_message(
            _tf_items(t_ns, self._frames.all(angles, pom, prefix))))

    def waypoint(self, t_ns: int, waypoint_in_hand: ArrayLike) -> None:
        """POM waypoint pose (4, 4) in the hand frame (m)."""
        t_ns = self._t(S.WAYPOINT, t_ns)
        p, q = self._pose(S.WAYPOINT, waypoint_in_hand)
        self._write(S.WAYPOINT, t_ns, S.encode_pose_stamped(t_ns, S.HAND_FRAME, p, q))

    def event(self, t_ns: int, kind: str, **fields: Any) -> None:
        """An event: compact JSON {"kind": kind, **fields} on /handcli/event.

        Kinds in use: "step" (index=k), "settled", "pen_up", "pen_down", "note".
        """
        t_ns = self._t(S.EVENT, t_ns)
        if not isinstance(kind, str) or not kind:
            raise InputError(f"log {self.path}: event kind must be a non-empty str, "
                             f"found {kind!r}")
        if "kind" in fields:
            raise InputError(f"log {self.path}: event {kind!r}: 'kind' is reserved")
        try:
            text = json.dumps({"kind": kind, **_jsonable(fields)}, separators=(",", ":"),
                              allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise InputError(f"log {self.path}: event {kind!r}: fields are not JSON: {exc}") \
                from None
        self._write(S.EVENT, t_ns, S.encode_string(text))

    # --- extras -----------------------------------------------------------------------

    def attach(self, name: str, data: bytes, media_type: str) -> None:
        """Store a file (e.g. a calibration or an image) as an MCAP attachment."""
        self._check_open()
        with _whole_record():
            self._writer.add_attachment(time.time_ns(), 0, str(name), str(media_type),
                                        bytes(data))

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Store a named str -> str record as MCAP metadata."""
        self._check_open()
        with _whole_record():
            self._writer.add_metadata(str(name), _str_dict(name, data))

    def flush(self, fsync: bool = False) -> None:
        """End the current chunk now so that everything written so far survives a crash.

        Every record is already in the OS when written; ``fsync=True`` also asks the OS
        to put it on the disk (survives a power cut, costs milliseconds).
        """
        self._check_open()
        # mcap's Writer has no public "end chunk" call; its private one is stable in 1.x.
        with _whole_record():
            self._writer._Writer__finalize_chunk()  # type: ignore[attr-defined]
        if fsync:
            self._file.fsync()

    @property
    def bytes_written(self) -> int:
        """Bytes handed to the OS so far."""
        return self._file.tell()

    def close(self) -> None:
        """Write the last chunk, summary and footer, and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._file.failed is None:  # after a failed write: nothing more to add
                with _whole_record():
                    self._writer.finish()
        finally:
            replaced = self._file.replaced()
            self._file.close()
        if replaced:
            raise OutputError(f"log {self.path}: removed or replaced by another process "
                              "while this run wrote it; this run's log is lost")
