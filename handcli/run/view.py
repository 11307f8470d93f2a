"""The live 3-D view: a Foxglove WebSocket server fed by the pipelines' recorder calls.

``--view`` on ``twiddle``, ``estimate``, ``track`` and ``write`` (and ``handcli view
LOG``, which replays a log through the same calls) starts a :class:`LiveView`: a
WebSocket server of the official ``foxglove`` SDK (the ``view`` extra,
``pip install 'handcli[view]'``) on 127.0.0.1, which the Foxglove app opens as a
"Foxglove WebSocket" connection (``docs/viewer.md``; layout ``docs/foxglove-layout.json``).

What it streams (topics, docs/viewer.md has the table):

- the hand at the estimate and at the truth: ``/robot_description`` and
  ``/handcli/robot_description_truth`` (URDF), ``/tf_static`` and ``/tf`` (the same
  ``std_msgs``/``tf2_msgs`` CDR messages as a log, :mod:`handcli.logs.writer`, plus the
  camera under the hand);
- the observed tag frames, ``/handcli/pom_tag`` and ``/handcli/palm_tag`` (PoseStamped in
  the camera frame, as logged);
- ``/handcli/view/particles`` (foxglove.PointCloud in the hand frame): where each particle
  puts the POM, ``G_i inv(G(mean)) pom``, i.e. the observed POM carried by each particle's
  grasp frame (eq. 5, 8) instead of the estimate's; at most :data:`MAX_POINTS` particles
  (every k-th), field ``weight`` (normalised to the largest) to colour by;
- ``/handcli/view/candidates`` (foxglove.SceneUpdate): for the next move's candidates, the
  POM predicted from the estimate by Gamma (eq. 7) and eq. 8, an arrow from the POM to
  each; the chosen move green, unsafe ones red;
- ``/handcli/view/path`` (foxglove.SceneUpdate): the waypoints and the pen path (the
  observed POM while the pen is down) while writing;
- ``/handcli/view/iteration`` (JSON): one row per iteration (max std, ESS, stages,
  status, ...) with every row so far, for the Table panel.

Streaming never slows the loop. The recorder calls on the control thread only put the
latest value of each kind in a slot (a dict assignment, plus a strided copy of at most
:data:`MAX_POINTS` particles and the candidates); a worker thread publishes whatever is
new, at most every ``min_interval`` s, so a slow viewer (or many records at once, as in
simulation) drops intermediate frames, never blocks; the SDK itself drops the oldest
messages of a client that does not keep up. Nothing is computed while no client is
subscribed to a channel, and the transient-local topics (URDF, fixed frames) are sent
again whenever a client subscribes to them, as is the latest ``/tf`` of the estimate and
of the truth when a client subscribes to ``/tf`` (a viewer that connects between steps,
or after the last, sees the hand where it is). A failure in the worker ends the view with
one line on stderr; the run goes on.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from handcli.errors import InputError
from handcli.logs import schema as S
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.hand import HandModel
from handcli.model.motion import gamma
from handcli.model.se3 import inv
from handcli.viz.urdf import (
    HAND_LINK,
    TRUTH_PREFIX,
    TRUTH_RGBA,
    FramePQ,
    FrameSource,
    hand_urdf,
    quat_of_matrix,
)

Array = NDArray[np.float64]

DEFAULT_PORT = 8765
HOST = "127.0.0.1"
MAX_POINTS = 3000
"""Largest particle cloud streamed (every k-th particle of the filter's)."""

PARTICLES = "/handcli/view/particles"
CANDIDATES = "/handcli/view/candidates"
PATH = "/handcli/view/path"
ITERATION = "/handcli/view/iteration"
LATCHED = (S.ROBOT_DESCRIPTION, S.ROBOT_DESCRIPTION_TRUTH, S.TF_STATIC)
EAGER = (S.ROBOT_DESCRIPTION, S.TF_STATIC, S.TF, S.POM_TAG, ITERATION)
"""Channels advertised when the server starts; the others on their first message (a
run without ground truth, a palm tag, active moves or writing never advertises them)."""

ITERATION_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "handcli.Iteration",
    "properties": {
        "iteration": {"type": "integer"},
        "phase": {"type": "string"},
        "max_std_rad": {"type": "number"},
        "particle_max_std_rad": {"type": ["number", "null"]},
        "ess": {"type": ["number", "null"]},
        "stages": {"type": ["integer", "null"]},
        "failed": {"type": ["integer", "null"]},
        "observed": {"type": "boolean"},
        "status": {"type": "string"},
        "max_abs_error_rad": {"type": ["number", "null"]},
        "note": {"type": "string"},
        "rows": {"type": "array", "items": {"type": "object"}},
    },
    "required": ["iteration", "phase", "max_std_rad", "observed", "status", "rows"],
}
"""JSON schema of the ``/handcli/view/iteration`` messages."""

_MISSING_SDK = ("--view: expected the Foxglove SDK (Python package foxglove-sdk), found it "
                "not installed (pip install 'handcli[view]', or foxglove-sdk)")


def _foxglove() -> Any:
    """The foxglove module, or one line naming the package when it is not installed."""
    try:
        import foxglove
        import foxglove.channels
        import foxglove.messages
        import foxglove.websocket
    except ImportError:
        raise InputError(_MISSING_SDK) from None
    return foxglove


def _listener(fg: Any, view: LiveView) -> Any:
    """The server listener: a subscription to a transient-local topic asks for a resend
    (the SDK's listener protocol gives every other callback a default)."""

    class Listener(fg.websocket.ServerListener):
        def on_subscribe(self, client: Any, channel: Any) -> None:
            view._subscribed.set()
            if channel.topic in LATCHED:
                view._resend = True
                view._wake.set()
            elif channel.topic == S.TF:
                view._resend_tf = True
                view._wake.set()

    return Listener()


class LiveView:
    """A Foxglove WebSocket server streaming one hand's run (module doc); a Recorder.

    Args:
        hand: the hand of the run.
        port: TCP port on 127.0.0.1 (0: any free port; :attr:`port` says which).
        min_interval: least time between two publishing passes of the worker, s.
        poll: the worker looks for new values this often, s, and at every ``flush``
            (the end of a step): the recorder calls themselves never wake it, so that
            it does not take the interpreter from the control thread mid-step.
        name: the server's name shown by Foxglove.
    Raises:
        InputError: the SDK is not installed, or the port is taken.
    """

    message_count = 0

    def __init__(self, hand: HandModel, port: int = DEFAULT_PORT, *,
                 min_interval: float = 1 / 60, poll: float = 0.2,
                 name: str = "handcli") -> None:
        if not isinstance(port, int) or isinstance(port, bool) or not 0 <= port <= 65535:
            raise InputError(f"--view-port: expected a TCP port in 0..65535, found {port!r}")
        fg = _foxglove()
        self.hand = hand
        self.frames = FrameSource(hand)
        self._urdf = S.encode_string(hand_urdf(hand))
        self._urdf_truth = S.encode_string(hand_urdf(hand, prefix=TRUTH_PREFIX, rgba=TRUTH_RGBA,
                                                     uniform=True))
        self.min_interval, self.poll = float(min_interval), float(poll)
        self.worker_cpu_s = 0.0
        self._fg = fg
        self._ctx = fg.Context()
        try:
            self.server = fg.start_server(
                name=name, host=HOST, port=port, context=self._ctx,
                capabilities=[fg.websocket.Capability.Time],
                server_listener=_listener(fg, self))
        except RuntimeError as exc:
            why = str(exc).split(": ", 1)[-1]
            raise InputError(f"--view-port {port}: cannot serve the live view on "
                             f"{HOST}:{port} ({why})") from None
        self.port = int(self.server.port)
        self._channels: dict[str, Any] = {}
        self._slots: dict[str, Any] = {}
        self._posted = 0          # slot writes (control thread)
        self._handled = 0         # slot writes taken by the worker
        self._resend = True
        self._resend_tf = False   # a client subscribed to /tf: send the latest frames
        self._stop = False
        self.broken: str | None = None
        self.published: dict[str, int] = {}
        # what the worker knows (worker thread only)
        self._cam: Array | None = None
        self._pom_in_hand: Array | None = None
        self._mean: Array | None = None
        self._t_mean = 0
        self._truth_c: tuple[int, Array] | None = None
        self._truth_on = False
        self._t_last = 0
        # what the control thread keeps between calls
        self._camera_in_hand: Array | None = None
        self._pen_down = False
        self._pen_path: list[list[tuple[float, float, float]]] = []
        self._waypoints: list[tuple[float, float, float]] = []
        self._rows: list[dict[str, Any]] = []
        self._wake = threading.Event()
        self._subscribed = threading.Event()
        for topic in EAGER:    # advertised now, so that a client subscribes before data
            self._channel(topic)
        self._thread = threading.Thread(target=self._run, name="handcli-view", daemon=True)
        self._thread.start()

    # --- the Recorder calls (control thread: store, never compute) ----------------------

    @property
    def url(self) -> str:
        return f"ws://{HOST}:{self.port}"

    def _post(self, kind: str, value: Any) -> None:
        self._slots[kind] = value       # the worker finds it on its next pass
        self._posted += 1

    def event(self, t_ns: int, kind: str, **fields: Any) -> None:
        if kind == "pen_down" and not self._pen_down:
            self._pen_down = True
            self._pen_path.append([])
        elif kind == "pen_up" and self._pen_down:
            self._pen_down = False
            self._post("path", int(t_ns))

    def motor_command(self, t_ns: int, names: list[str], u: Array) -> None:
        pass

    def motor_state(self, t_ns: int, names: list[str], position: Array, velocity: Array,
                    current: Array) -> None:
        pass

    def joint_truth(self, t_ns: int, names: list[str], c: Array) -> None:
        if list(names) == self.hand.joint_names:
            self._post("truth", (int(t_ns), np.array(c, dtype=float)))

    def joint_estimate(self, t_ns: int, names: list[str], mean: Array, std: Array) -> None:
        if list(names) == self.hand.joint_names:
            self._post("estimate", (int(t_ns), np.array(mean, dtype=float)))

    def pom_tag(self, t_ns: int, pose: Array) -> None:
        pose = np.array(pose, dtype=float)
        self._post("pom", (int(t_ns), pose))
        cam = self._camera_in_hand
        if self._pen_down and cam is not None:
            p = cam[:3, :3] @ pose[:3, 3] + cam[:3, 3]
            self._pen_path[-1].append((float(p[0]), float(p[1]), float(p[2])))
            self._post("path", int(t_ns))

    def palm_tag(self, t_ns: int, pose: Array) -> None:
        self._post("palm", (int(t_ns), np.array(pose, dtype=float)))

    def camera_in_hand(self, t_ns: int, pose: Array) -> None:
        self._camera_in_hand = np.array(pose, dtype=float)
        self._post("camera", (int(t_ns), self._camera_in_hand))

    def waypoint(self, t_ns: int, pose: Array) -> None:
        p = np.asarray(pose, dtype=float)[:3, 3]
        self._waypoints.append((float(p[0]), float(p[1]), float(p[2])))
        self._post("path", int(t_ns))

    def flush(self) -> None:
        """The step is written: publish now (the worker also looks every ``poll`` s)."""
        self._wake.set()

    # --- the hooks of the estimation pipeline (run.online) -------------------------------

    def filter_state(self, t_ns: int, pf: Any, mean: Array, rec: Any, status: str,
                     phase: str = "estimate") -> None:
        """After an iteration: a strided copy of the particles' grasp frames (M, 4, 4)
        and weights, the estimate (2F,) rad, and the iteration's table row (from the
        :class:`~handcli.estimation.session.IterationRecord` and the status)."""
        G, w = pf.smc.state["G"], pf.weights
        k = max(1, math.ceil(len(w) / MAX_POINTS))
        self._post("particles", (int(t_ns), G[::k].copy(), w[::k].copy(),
                                 np.array(mean, dtype=float)))
        self.table_row(t_ns, {
            "iteration": int(rec.iteration), "phase": phase, "max_std_rad": rec.max_std,
            "particle_max_std_rad": rec.particle_max_std, "ess": rec.ess,
            "stages": rec.stages, "failed": rec.failed, "observed": bool(rec.observed),
            "status": status, "max_abs_error_rad": rec.max_abs_error_rad,
            "note": rec.note})

    def table_row(self, t_ns: int, row: dict[str, Any]) -> None:
        """One row of the iteration table (:data:`ITERATION_SCHEMA`; missing optional
        fields are null)."""
        full = dict.fromkeys(ITERATION_SCHEMA["properties"]) | {"note": ""} | row
        full.pop("rows")
        self._rows.append(json_row(full))
        self._post("iteration", (int(t_ns), len(self._rows)))

    def move_candidates(self, t_ns: int, sets: list[tuple[Array, Array]], chosen: Array
                        ) -> None:
        """Before a move: the candidate sets scored ((K, F) moves, (K,) scores, inf =
        unsafe) and the chosen move (F,), rad."""
        moves = [np.array(m, dtype=float) for m, _ in sets]
        scores = [np.array(s, dtype=float) for _, s in sets]
        self._post("candidates", (int(t_ns), moves, scores, np.array(chosen, dtype=float)))

    # --- control ---------------------------------------------------------------------------

    def wait_for_viewer(self, timeout: float | None = None, settle: float = 0.5) -> bool:
        """Wait until a client subscribes to a channel (then ``settle`` s more for its
        other subscriptions); False on timeout."""
        if not self._subscribed.wait(timeout):
            return False
        time.sleep(settle)
        return True

    def drain(self, timeout: float = 10.0) -> bool:
        """Wait until the worker has taken every value posted so far (replay uses it so
        that no step is dropped); False on timeout or a broken view."""
        target = self._posted
        end = time.monotonic() + timeout
        self._wake.set()
        while ((self._handled < target or self._resend or self._resend_tf)
               and self.broken is None and not self._stop):
            if time.monotonic() > end:
                return False
            time.sleep(0.002)
        return self.broken is None

    def close(self) -> None:
        """Publish what is left, stop the worker and the server (idempotent)."""
        if self._stop:
            return
        self.drain(2.0)
        self._stop = True
        self._wake.set()
        self._thread.join(5.0)
        self.server.stop()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the worker --------------------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop:
            self._wake.wait(self.poll)
            self._wake.clear()
            c0 = time.thread_time()
            try:
                self._publish()
            except Exception as exc:  # the view ends, the run goes on
                self.broken = f"{type(exc).__name__}: {exc}"
                print(f"handcli: live view stopped ({self.broken}); the run goes on",
                      file=sys.stderr, flush=True)
                return
            self.worker_cpu_s += time.thread_time() - c0
            time.sleep(self.min_interval)

    def _channel(self, topic: str) -> Any:
        """The channel of a topic, created (advertised) on first use."""
        ch = self._channels.get(topic)
        if ch is not None:
            return ch
        fg = self._fg
        if topic == PARTICLES:
            ch = fg.channels.PointCloudChannel(topic, context=self._ctx)
        elif topic in (CANDIDATES, PATH):
            ch = fg.channels.SceneUpdateChannel(topic, context=self._ctx)
        elif topic == ITERATION:
            ch = fg.Channel(topic, schema=ITERATION_SCHEMA, message_encoding="json",
                            context=self._ctx)
        else:
            msgtype = S.TOPICS[topic].msgtype
            ch = fg.Channel(topic, schema=fg.Schema(name=msgtype, encoding=S.SCHEMA_ENCODING,
                                                    data=S.MSGDEFS[msgtype].encode()),
                            message_encoding=S.MESSAGE_ENCODING, context=self._ctx)
        self._channels[topic] = ch
        return ch

    def _log(self, topic: str, msg: Any, t_ns: int) -> None:
        self._channel(topic).log(msg, log_time=int(t_ns))
        self.published[topic] = self.published.get(topic, 0) + 1

    def _wanted(self, topic: str) -> bool:
        """Whether a client listens (the channel is advertised first, so that it can)."""
        return self._channel(topic).has_sinks()

    def _publish(self) -> None:
        taken = self._posted
        slots = {}
        for kind in ("camera", "truth", "pom", "palm", "estimate", "particles", "candidates",
                     "path", "iteration"):
            v = self._slots.pop(kind, None)
            if v is not None:
                slots[kind] = v
        if "camera" in slots:
            self._cam = slots["camera"][1]
            self._resend = True
        if "pom" in slots and self._cam is not None:
            self._pom_in_hand = self._cam @ slots["pom"][1]
        if "truth" in slots and not self._truth_on:
            self._truth_on = self._resend = True
        t_now = max([self._t_last] + [v[0] if isinstance(v, tuple) else v
                                      for v in slots.values()])
        if self._resend:
            self._resend = False
            self._send_latched(t_now)
        resend_tf, self._resend_tf = self._resend_tf, False
        if "truth" in slots:
            self._truth_c = slots["truth"]
        if ("truth" in slots or resend_tf) and self._truth_c is not None \
                and self._wanted(S.TF):
            t, c = self._truth_c
            self._tf(t, self.frames.all(c, self._pom_in_hand, TRUTH_PREFIX))
        for kind, topic in (("pom", S.POM_TAG), ("palm", S.PALM_TAG)):
            if kind in slots and self._wanted(topic):
                t, pose = slots[kind]
                self._log(topic, S.encode_pose_stamped(
                    t, S.CAMERA_FRAME, pose[:3, 3].tolist(), quat_of_matrix(pose[:3, :3])), t)
        if "estimate" in slots:
            self._t_mean, self._mean = slots["estimate"]
        if ("estimate" in slots or resend_tf) and self._mean is not None \
                and self._wanted(S.TF):
            self._tf(self._t_mean, self.frames.all(self._mean, self._pom_in_hand))
        if "particles" in slots and self._wanted(PARTICLES):
            self._particles(*slots["particles"])
        if "candidates" in slots and self._wanted(CANDIDATES):
            self._candidates(*slots["candidates"])
        if "path" in slots and self._wanted(PATH):
            self._path(slots["path"])
        if "iteration" in slots and self._wanted(ITERATION):
            t, n = slots["iteration"]
            rows = self._rows[:n]
            self._log(ITERATION, {**rows[-1], "rows": rows}, t)
        if t_now > self._t_last:
            self._t_last = t_now
            self.server.broadcast_time(int(t_now))
        self._handled = taken

    def _tf(self, t_ns: int, frames: list[FramePQ]) -> None:
        self._log(S.TF, S.encode_tf_message([(t_ns, pa, ch, p, q) for pa, ch, p, q in frames]),
                  t_ns)

    def _send_latched(self, t_ns: int) -> None:
        self._log(S.ROBOT_DESCRIPTION, self._urdf, t_ns)
        fixed = self.frames.fixed()
        if self._cam is not None:
            p = tuple(self._cam[:3, 3].tolist())
            fixed.append((S.HAND_FRAME, S.CAMERA_FRAME, p, quat_of_matrix(self._cam[:3, :3])))
        if self._truth_on:
            self._log(S.ROBOT_DESCRIPTION_TRUTH, self._urdf_truth, t_ns)
            fixed.append((HAND_LINK, TRUTH_PREFIX + HAND_LINK, (0.0, 0.0, 0.0),
                          (0.0, 0.0, 0.0, 1.0)))
            fixed += self.frames.fixed(TRUTH_PREFIX)
        self._tf_static(t_ns, fixed)

    def _tf_static(self, t_ns: int, frames: list[FramePQ]) -> None:
        self._log(S.TF_STATIC, S.encode_tf_message(
            [(t_ns, pa, ch, p, q) for pa, ch, p, q in frames]), t_ns)

    # --- Foxglove messages -------------------------------------------------------------------

    def _stamp(self, t_ns: int) -> Any:
        from foxglove.messages import Timestamp

        return Timestamp(int(t_ns) // 1_000_000_000, int(t_ns) % 1_000_000_000)

    def _identity(self) -> Any:
        from foxglove.messages import Pose, Quaternion, Vector3

        return Pose(position=Vector3(x=0.0, y=0.0, z=0.0),
                    orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))

    def _particles(self, t_ns: int, G: Array, w: Array, mean: Array) -> None:
        """The POM carried by each particle's grasp frame (module doc), coloured by weight."""
        from foxglove.messages import (
            PackedElementField,
            PackedElementFieldNumericType,
            PointCloud,
        )

        if self._pom_in_hand is None:
            return
        G_mean = grasp_frames_of(self.hand, mean[None])[0]
        if not np.all(np.isfinite(G_mean)):
            return
        x = inv(G_mean) @ self._pom_in_hand[:, 3]                   # POM in the grasp
        pts = np.einsum("nij,j->ni", G[:, :3, :3], x[:3]) + G[:, :3, 3]
        ok = np.all(np.isfinite(pts), axis=1)
        wn = w / max(float(np.max(w)), 1e-300)
        data = np.column_stack([pts[ok], wn[ok]]).astype("<f4").tobytes()
        f32 = PackedElementFieldNumericType.Float32
        fields = [PackedElementField(name=n, offset=4 * k, type=f32)
                  for k, n in enumerate(("x", "y", "z", "weight"))]
        self._log(PARTICLES, PointCloud(timestamp=self._stamp(t_ns), frame_id=S.HAND_FRAME,
                                        pose=self._identity(), point_stride=16, fields=fields,
                                        data=data), t_ns)

    def _candidates(self, t_ns: int, moves: list[Array], scores: list[Array],
                    chosen: Array) -> None:
        """The POM predicted after each candidate move from the estimate (eq. 7, 8)."""
        from foxglove.messages import (
            ArrowPrimitive,
            Color,
            Pose,
            Quaternion,
            SceneEntity,
            SceneUpdate,
            SpherePrimitive,
            Vector3,
        )

        if self._mean is None or self._pom_in_hand is None or not moves:
            return
        du = np.concatenate([*moves, chosen[None]])
        score = np.concatenate([*scores, [0.0]])
        c0 = np.repeat(self._mean[None], len(du), axis=0)
        c1, failed = gamma(self.hand, c0, du)
        G = grasp_frames_of(self.hand, np.concatenate([self._mean[None], c1]))
        pom = self._pom_in_hand
        pred = G[1:] @ (inv(G[0]) @ pom)                             # eq. 8, (K+1, 4, 4)
        p0 = pom[:3, 3]
        spheres, arrows = [], []
        finite = score[np.isfinite(score)]
        hi = float(np.max(finite)) if finite.size else 1.0
        for k in range(len(du)):
            p = pred[k, :3, 3]
            if not np.all(np.isfinite(p)):
                continue
            last = k == len(du) - 1
            if last:
                col, size = Color(r=0.1, g=0.9, b=0.2, a=1.0), 0.006
            elif failed[k] or not np.isfinite(score[k]):
                col, size = Color(r=0.9, g=0.15, b=0.1, a=0.8), 0.003
            else:
                s = float(score[k]) / hi if hi > 0 else 0.0
                col, size = Color(r=0.9 * s, g=0.5, b=1.0 - 0.8 * s, a=0.8), 0.004
            spheres.append(SpherePrimitive(
                pose=Pose(position=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                          orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
                size=Vector3(x=size, y=size, z=size), color=col))
            d = p - p0
            n = float(np.linalg.norm(d))
            if n > 1e-6:
                qx, qy, qz, qw = _quat_x_to(d / n)
                arrows.append(ArrowPrimitive(
                    pose=Pose(position=Vector3(x=float(p0[0]), y=float(p0[1]),
                                               z=float(p0[2])),
                              orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
                    shaft_length=0.7 * n, shaft_diameter=0.0008, head_length=0.3 * n,
                    head_diameter=0.002, color=col))
        entity = SceneEntity(timestamp=self._stamp(t_ns), frame_id=S.HAND_FRAME,
                             id="candidates", spheres=spheres, arrows=arrows)
        self._log(CANDIDATES, SceneUpdate(entities=[entity]), t_ns)

    def _path(self, t_ns: int) -> None:
        from foxglove.messages import (
            Color,
            LinePrimitive,
            LinePrimitiveLineType,
            Point3,
            SceneEntity,
            SceneUpdate,
        )

        def line(points: list[tuple[float, float, float]], col: Any, width: float) -> Any:
            return LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=self._identity(),
                                 thickness=width, points=[Point3(x=x, y=y, z=z)
                                                          for x, y, z in points], color=col)

        lines = []
        if len(self._waypoints) > 1:
            lines.append(line(list(self._waypoints), Color(r=0.6, g=0.6, b=0.6, a=1.0),
                              0.0008))
        for seg in list(self._pen_path):
            if len(seg) > 1:
                lines.append(line(list(seg), Color(r=0.1, g=0.1, b=0.9, a=1.0), 0.0015))
        entity = SceneEntity(timestamp=self._stamp(t_ns), frame_id=S.HAND_FRAME, id="path",
                             lines=lines)
        self._log(PATH, SceneUpdate(entities=[entity]), t_ns)


def _quat_x_to(d: Array) -> tuple[float, float, float, float]:
    """Quaternion xyzw turning +x onto the unit vector d (3,) (an arrow's direction)."""
    x = np.array([1.0, 0.0, 0.0])
    c = float(x @ d)
    if c < -1 + 1e-12:
        return 0.0, 0.0, 1.0, 0.0
    axis = np.cross(x, d)
    q = np.array([*axis, 1.0 + c])
    q = q / np.linalg.norm(q)
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])


class TeeRecorder:
    """A recorder that forwards every call to a log writer and to viewers.

    The Recorder calls go to all; the pipelines' view hooks (``filter_state``,
    ``move_candidates``) to those that have them; everything else (``close``, ``attach``,
    ``path``, ``message_count`` ...) is the first recorder's (the log writer's).
    """

    def __init__(self, primary: Any, *others: Any) -> None:
        self._all = (primary, *others)
        self._primary = primary

    def __getattr__(self, name: str) -> Any:
        return getattr(self._primary, name)

    @property
    def message_count(self) -> int:
        return int(getattr(self._primary, "message_count", 0))

    def _each(self, name: str, *args: Any, **kwargs: Any) -> None:
        for r in self._all:
            getattr(r, name)(*args, **kwargs)

    def event(self, t_ns: int, kind: str, **fields: Any) -> None:
        self._each("event", t_ns, kind, **fields)

    def motor_command(self, *args: Any) -> None:
        self._each("motor_command", *args)

    def motor_state(self, *args: Any) -> None:
        self._each("motor_state", *args)

    def joint_truth(self, *args: Any) -> None:
        self._each("joint_truth", *args)

    def joint_estimate(self, *args: Any) -> None:
        self._each("joint_estimate", *args)

    def pom_tag(self, *args: Any) -> None:
        self._each("pom_tag", *args)

    def palm_tag(self, *args: Any) -> None:
        self._each("palm_tag", *args)

    def camera_in_hand(self, *args: Any) -> None:
        self._each("camera_in_hand", *args)

    def waypoint(self, *args: Any) -> None:
        self._each("waypoint", *args)

    def flush(self) -> None:
        self._each("flush")

    @property
    def views(self) -> list[Any]:
        return [r for r in self._all if hasattr(r, "filter_state")]

    def filter_state(self, *args: Any) -> None:
        for r in self.views:
            r.filter_state(*args)

    def move_candidates(self, *args: Any) -> None:
        for r in self.views:
            r.move_candidates(*args)


@contextmanager
def live_view(enabled: bool, hand: HandModel, port: int = DEFAULT_PORT,
              quiet: bool = False, wait: bool = False) -> Iterator[LiveView | None]:
    """A started :class:`LiveView` for ``--view`` (None when not enabled), announced on
    stderr (also with ``quiet``: the line gives the port) and closed on exit; with
    ``wait`` (``--view-wait``) it returns once a viewer has subscribed."""
    if not enabled:
        yield None
        return
    view = LiveView(hand, port)
    print(f"handcli: live view on {view.url} (Foxglove: Open connection, Foxglove "
          "WebSocket; layout docs/foxglove-layout.json)"
          + ("" if quiet else ("; the run starts once a viewer connects" if wait else
                               "; the run starts now, connect any time")),
          file=sys.stderr, flush=True)
    try:
        if wait:
            view.wait_for_viewer()
        yield view
    finally:
        view.close()


def with_view(recorder: Any, view: LiveView | None) -> Any:
    """The recorder to hand a pipeline: ``recorder`` itself, or a tee to it and the view."""
    return recorder if view is None else TeeRecorder(recorder, view)


def json_row(row: dict[str, Any]) -> dict[str, Any]:
    """A table row with plain JSON values (numpy scalars converted, NaN and inf as None)."""
    out = {}
    for k, v in row.items():
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out[k] = v
    return out


# --- replaying a log -------------------------------------------------------------------------

_ORDER = {"camera": 0, "event": 1, "command": 2, "truth": 3, "pom": 4, "palm": 5,
          "waypoint": 6, "estimate": 7}


def log_records(log: Any) -> list[tuple[int, str, tuple]]:
    """The recorder calls that wrote a :class:`~handcli.logs.reader.HandLog`, in time
    order (records of one time in the order a pipeline writes them): items (t_ns, kind,
    args)."""
    items: list[tuple[int, int, int, str, tuple]] = []

    def add(kind: str, t: Any, seq: Any, args: tuple) -> None:
        items.append((int(t), _ORDER[kind], int(seq), kind, args))

    for k, (t, T) in enumerate(zip(log.camera_in_hand_t, log.camera_in_hand_all, strict=True)):
        add("camera", t, k, (T,))
    for (t, ev), seq in zip(log.events, log.event_seq, strict=True):
        fields = {k: v for k, v in ev.items() if k != "kind"}
        add("event", t, seq, (ev.get("kind", ""), fields))
    for t, u, seq in zip(log.motor_command_t, log.motor_command, log.motor_command_seq,
                         strict=True):
        add("command", t, seq, (u,))
    for t, c, seq in zip(log.truth_t, log.truth, log.truth_seq, strict=True):
        add("truth", t, seq, (c,))
    for t, T, seq in zip(log.pom_t, log.pom_in_camera, log.pom_seq, strict=True):
        add("pom", t, seq, (T,))
    for t, T, seq in zip(log.palm_t, log.palm_in_camera, log.palm_seq, strict=True):
        add("palm", t, seq, (T,))
    for k, (t, T) in enumerate(zip(log.waypoint_t, log.waypoints_in_hand, strict=True)):
        add("waypoint", t, k, (T,))
    for k, (t, m, s) in enumerate(zip(log.estimate_t, log.estimate_mean, log.estimate_std,
                                      strict=True)):
        add("estimate", t, k, (m, s))
    items.sort(key=lambda it: it[:3])
    return [(t, kind, args) for t, _, _, kind, args in items]


@dataclass
class ReplaySummary:
    records: int = 0
    steps: int = 0
    estimates: int = 0
    truth_frames: int = 0
    tag_frames: int = 0
    drained: bool = True


def replay(log: Any, view: LiveView, speed: float = 1.0,
           sleep: Any = time.sleep) -> ReplaySummary:
    """Stream a log's records into ``view`` (the calls that wrote it, :func:`log_records`),
    ``speed`` times as fast as they were recorded (0: as fast as the view takes them).

    After each estimate the view is drained, so every recorded step reaches it; its
    table gets one row per estimate (the largest std; the filter's own numbers are not in
    a log). Returns what was streamed.
    """
    hand_joints = view.hand.joint_names
    out = ReplaySummary()
    t_prev: int | None = None
    for t, kind, args in log_records(log):
        if speed > 0 and t_prev is not None and t > t_prev:
            sleep((t - t_prev) * 1e-9 / speed)
        t_prev = t
        out.records += 1
        if kind == "camera":
            view.camera_in_hand(t, args[0])
        elif kind == "event":
            view.event(t, args[0], **args[1])
            out.steps += args[0] == "step"
        elif kind == "command":
            view.motor_command(t, log.motor_names, args[0])
        elif kind == "truth":
            view.joint_truth(t, log.joint_names or hand_joints, args[0])
            out.truth_frames += 1
        elif kind == "pom":
            view.pom_tag(t, args[0])
            out.tag_frames += 1
        elif kind == "palm":
            view.palm_tag(t, args[0])
        elif kind == "waypoint":
            view.waypoint(t, args[0])
        else:
            mean, std = args
            view.joint_estimate(t, log.estimate_names or hand_joints, mean, std)
            out.estimates += 1
            view.table_row(t, {"iteration": out.estimates, "phase": "replay",
                               "max_std_rad": float(np.max(std)) if len(std) else None,
                               "observed": True, "status": "recorded"})
            out.drained &= view.drain()
    out.drained &= view.drain()
    return out
