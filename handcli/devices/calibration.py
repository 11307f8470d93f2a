"""Hand motor calibration: the file format and the tendon-zero search.

A calibration maps each servo's raw shaft angle to the motor position ``u`` used
everywhere else (docs/log-format.md, Conventions: motor positions u in radians of the
motor shaft, measured from the calibrated zero)::

    raw_rad = zero_raw_rad + direction * u        u = direction * (raw_rad - zero_raw_rad)

and bounds every command to the safe range ``[min_rad, max_rad]`` of ``u``.
For a finger motor the zero is the shaft angle at which the tendon just becomes
taut with the finger open; ``u > 0`` closes the finger.

File (YAML)::

    format: handcli-hand-calibration
    version: 1
    hand: model_o
    motors:
      right: {id: 2, kind: finger, zero_raw_rad: 3.5112, direction: 1,
              min_rad: 0.0, max_rad: 6.98}
      ...
    method: {...}          # optional, free-form: how the zeros were found
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from handcli.devices.dynamixel import RampResult
from handcli.errors import CalibrationError, DeviceError, HandDescriptionError
from handcli.files import atomic_write_text
from handcli.yaml_io import parse_yaml, read_text, shown, shown_key

if TYPE_CHECKING:
    from handcli.devices.dynamixel import DynamixelHand

FORMAT = "handcli-hand-calibration"
VERSION = 1


@dataclass(frozen=True)
class MotorCalibration:
    """One motor: servo id, raw zero (rad), direction (+1/-1) and safe range of u (rad)."""

    id: int
    zero_raw_rad: float
    direction: int
    min_rad: float
    max_rad: float
    kind: str = "finger"


@dataclass
class HandCalibration:
    """Calibration of every motor of one hand, by motor name (bus order kept)."""

    hand: str
    motors: dict[str, MotorCalibration]
    method: dict[str, Any] = field(default_factory=dict)
    source: str = ""

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"format": FORMAT, "version": VERSION, "hand": self.hand, "motors": {
            name: {"id": m.id, "kind": m.kind, "zero_raw_rad": float(m.zero_raw_rad),
                   "direction": m.direction, "min_rad": float(m.min_rad),
                   "max_rad": float(m.max_rad)}
            for name, m in self.motors.items()}}
        if self.method:
            d["method"] = self.method
        return d


def save_calibration(cal: HandCalibration, path: str | Path) -> None:
    """Write ``cal`` as YAML (atomically: a temporary file renamed over ``path``)."""


    path = Path(path)
    text = ("# handcli hand calibration: raw_rad = zero_raw_rad + direction * u; "
            "commands are refused outside [min_rad, max_rad]\n"
            + yaml.safe_dump(cal.to_dict(), sort_keys=False, default_flow_style=False))
    atomic_write_text(path, text)  # OutputError (exit 7) naming the file on failure


def load_calibration(path: str | Path) -> HandCalibration:
    """Read and validate a calibration YAML; every problem is one CalibrationError line."""

    return parse_calibration(read_text(path, CalibrationError, "calibration"),
                             source=str(path))


def parse_calibration(text: str, source: str = "<string>") -> HandCalibration:
    """Parse and validate calibration YAML text."""

    data = parse_yaml(text, source, CalibrationError)

    def fail(key: str, expected: str, found: Any) -> CalibrationError:
        f = shown(found)
        if len(f) > 60:
            f = f[:57] + "..."
        return CalibrationError(f"{source}: {key}: expected {expected}, found {f}")

    if not isinstance(data, dict):
        raise fail("(top level)", "a mapping with format, hand and motors", data)
    if data.get("format") != FORMAT:
        raise fail("format", repr(FORMAT), data.get("format"))
    if data.get("version") != VERSION:
        raise fail("version", str(VERSION), data.get("version"))
    known = {"format", "version", "hand", "motors", "method"}
    for k in data:
        if k not in known:
            raise fail(shown_key(k), f"only the keys {', '.join(sorted(known))}", k)
    hand = data.get("hand")
    if not isinstance(hand, str) or not hand:
        raise fail("hand", "a hand name", hand)
    motors_raw = data.get("motors")
    if not isinstance(motors_raw, dict) or not motors_raw:
        raise fail("motors", "a non-empty mapping of motor name to calibration", motors_raw)
    method = data.get("method", {})
    if not isinstance(method, dict):
        raise fail("method", "a mapping", method)

    def number(v: Any, key: str) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise fail(key, "a finite number", v)
        return float(v)

    motors: dict[str, MotorCalibration] = {}
    ids: dict[int, str] = {}
    fields = {"id", "kind", "zero_raw_rad", "direction", "min_rad", "max_rad"}
    for name, m in motors_raw.items():
        key = f"motors.{name}"
        if not isinstance(name, str) or not name:
            raise fail("motors", "motor names (strings)", name)
        if not isinstance(m, dict):
            raise fail(key, "a mapping with " + ", ".join(sorted(fields)), m)
        for k in m:
            if k not in fields:
                raise fail(f"{key}.{shown_key(k)}", f"only the keys {', '.join(sorted(fields))}",
                           k)
        for k in ("id", "zero_raw_rad", "direction", "min_rad", "max_rad"):
            if k not in m:
                raise fail(f"{key}.{k}", "a value (the key is missing)", None)
        mid = m["id"]
        if isinstance(mid, bool) or not isinstance(mid, int) or not 0 <= mid <= 252:
            raise fail(f"{key}.id", "a servo id, an integer 0..252", mid)
        if mid in ids:
            raise fail(f"{key}.id", f"a unique servo id (motor {ids[mid]!r} has it too)", mid)
        ids[mid] = name
        direction = m["direction"]
        if isinstance(direction, bool) or direction not in (1, -1):
            raise fail(f"{key}.direction", "1 or -1", direction)
        kind = m.get("kind", "finger")
        if kind not in ("finger", "abduction"):
            raise fail(f"{key}.kind", '"finger" or "abduction"', kind)
        zero = number(m["zero_raw_rad"], f"{key}.zero_raw_rad")
        lo = number(m["min_rad"], f"{key}.min_rad")
        hi = number(m["max_rad"], f"{key}.max_rad")
        if not lo < hi:
            raise fail(f"{key}.max_rad", f"a value greater than min_rad ({lo})", hi)
        motors[name] = MotorCalibration(int(mid), zero, int(direction), lo, hi, kind)
    return HandCalibration(hand, motors, dict(method), source)


# --- the tendon-zero search -------------------------------------------------------------


@dataclass(frozen=True)
class ZeroSearchResult:
    """What the search found for one finger motor.

    zero_raw_rad: shaft angle where the load current starts to rise (tendon taut), raw rad.
    first_load_raw_rad: shaft angle of the first sample above the threshold, raw rad.
    slope_A_per_rad: fitted load current per rad of closing beyond the zero.
    baseline_A: median current while the tendon was slack.
    samples: number of (position, current) samples taken.
    fitted: True if the zero is the line fit's intercept, False if the first crossing.
    """

    zero_raw_rad: float
    first_load_raw_rad: float
    slope_A_per_rad: float
    baseline_A: float
    samples: int
    fitted: bool


def estimate_taut_point(u: Sequence[float], current: Sequence[float], threshold_A: float,
                        velocity: Sequence[float] | None = None,
                        ) -> tuple[float, float, float, bool]:
    """Where the load starts, from a closing sweep.

    Args:
        u: (S,) motor positions along the sweep, rad, increasing toward closing.
        current: (S,) currents at those positions, A (positive = resisting closing).
        threshold_A: current above the slack baseline that counts as load.
        velocity: (S,) motor velocities, rad/s, or None. The slack baseline is fitted as
            ``a + b * velocity`` so that a motion-dependent (viscous) current, which
            changes whenever the sampling is irregular, is not mistaken for load.

    Returns:
        (u_taut, baseline_A, slope_A_per_rad, fitted). The load above the baseline is
        fitted with a line over the samples from half the threshold up; its intercept
        with zero load is the taut point. With fewer than 3 loaded samples (or a
        non-positive slope) the first sample above the threshold is returned instead.
        baseline_A is the baseline at the median velocity of the sweep.
    """

    u_arr = np.asarray(u, dtype=float)
    i_arr = np.asarray(current, dtype=float)
    v_arr = np.zeros_like(u_arr) if velocity is None else np.asarray(velocity, dtype=float)
    above = np.nonzero(i_arr >= threshold_A)[0]
    if above.size == 0:
        raise ValueError("no sample above the threshold")
    first = int(above[0])
    n_slack = int(0.5 * first)
    a, b = 0.0, 0.0
    if n_slack >= 3:
        vs, cs = v_arr[:n_slack], i_arr[:n_slack]
        if np.ptp(vs) > 1e-3:
            b, a = np.polyfit(vs, cs, 1)
        else:
            a = float(np.median(cs))
    elif n_slack > 0:
        a = float(np.median(i_arr[:n_slack]))
    baseline_v = a + b * v_arr
    if np.median(baseline_v) >= 0.5 * threshold_A:  # no usable slack stretch
        a, b, baseline_v = 0.0, 0.0, np.zeros_like(u_arr)
    baseline = float(a + b * np.median(v_arr))
    load = i_arr - baseline_v
    # samples on the rising flank: from the last one below half the threshold onward
    below = np.nonzero(load[:first] < 0.5 * threshold_A)[0]
    start = int(below[-1]) + 1 if below.size else 0
    sel = np.arange(start, len(u_arr))
    sel = sel[load[sel] >= 0.5 * threshold_A]
    if sel.size >= 3 and np.ptp(u_arr[sel]) > 0:
        slope, icpt = np.polyfit(u_arr[sel], load[sel], 1)
        if slope > 0:
            u0 = -icpt / slope
            if u_arr[0] - 0.05 <= u0 <= u_arr[first]:
                return float(u0), baseline, float(slope), True
    return float(u_arr[first]), baseline, 0.0, False


def find_tendon_zero(hand: DynamixelHand, motor: str, *, threshold_A: float = 0.1,
                     speed_rad_s: float = 0.3, search_rad: float = 3.0,
                     max_slack_rad: float = 0.3, back_off_rad: float = 1.0,
                     slack_margin_rad: float = 0.2, stop_A: float | None = None,
                     description: str = "the hand description",
                     progress: Callable[[str], None] | None = None) -> ZeroSearchResult:
    """Close one finger motor slowly until load appears; return where the tendon went taut.

    The hand must be open, in current-based position mode with a low current limit,
    with torque on, and carry a provisional calibration whose zero is the start
    position and whose safe range allows ``[-max(back_off_rad, max_slack_rad),
    search_rad]``. Every move is a ramp (:meth:`DynamixelHand.ramp`) at ``speed_rad_s``,
    at most the motor's Velocity Limit.

    1. Loaded at the start with the load resisting *opening* (calibrated current at or
       below ``-threshold_A``): the closing direction of the description is wrong;
       nothing moves.
    2. Loaded at the start (resisting closing): opened (up to ``back_off_rad``) until
       the load is gone, then ``slack_margin_rad`` further.
    3. Closed until the current exceeds ``stop_A`` (default twice the threshold), at
       most ``max_slack_rad`` without load. No load by then: back to the start, then
       opened up to ``max_slack_rad``: a load there (resisting opening) means the
       closing direction is wrong (:class:`~handcli.errors.HandDescriptionError`,
       exit 2), none means a slack or detached tendon (DeviceError, exit 4); either
       way the motor is ramped back to where it started. A wrongly wound finger is
       thus unwound at most ``max_slack_rad``.
    4. The taut point is fitted (:func:`estimate_taut_point`) and the motor ramped to it.

    ``description`` names the hand description in the wrong-direction error.
    """

    stop_A = 2.0 * threshold_A if stop_A is None else stop_A
    k = hand.motor_names.index(motor)
    mcal = hand.calibration.motors[motor]
    zero_start, direction = mcal.zero_raw_rad, mcal.direction

    def sample() -> tuple[float, float]:
        """(position rad, current A) of this motor."""
        pos, _vel, cur = hand.read()
        return float(pos[k]), float(cur[k])

    def ramp(u_from: float, u_to: float,
             until: Callable[[float, float], bool] | None) -> RampResult:
        stop = None if until is None else (lambda _n, u, c: until(u, c))
        return hand.ramp({motor: u_to}, speed_rad_s, stop=stop, start={motor: u_from})

    def reversed_error(load_A: float, how: str) -> HandDescriptionError:
        return HandDescriptionError(
            f"{description}: motors.{motor}.direction: expected {-direction}, found "
            f"{direction} (closing motor {motor!r} (id {mcal.id}) as described {how}, "
            f"{load_A:+.2f} A resisting the other way: its tendon is wound the other way "
            "round); the motor was ramped back to where it started; no calibration written")

    pos0, cur0 = sample()
    u_start = pos0
    if cur0 <= -threshold_A:
        raise reversed_error(cur0, "would unwind a loaded tendon")
    limit = min(search_rad, u_start + max_slack_rad)
    if cur0 >= threshold_A:
        if progress:
            progress(f"{motor}: loaded at start ({cur0:.3f} A); opening until the load is gone")
        back = ramp(pos0, -back_off_rad, lambda p, c: c < 0.25 * threshold_A)
        goal_back = back.goal[motor]
        if not back.stopped[motor]:
            ramp(goal_back, pos0, None)
            raise DeviceError(f"motor {motor!r}: still loaded ({back.column(motor)[2][-1]:.3f} "
                              f"A) after opening {back_off_rad} rad; open the finger by hand "
                              "and retry")
        # open a little further so that the sweep starts with a stretch of slack
        u_start = max(-back_off_rad, goal_back - slack_margin_rad)
        ramp(goal_back, u_start, None)
        limit = search_rad
    if progress:
        progress(f"{motor}: closing at {speed_rad_s} rad/s until the current exceeds "
                 f"{threshold_A} A (at most {limit - u_start:.2f} rad without load)")
    sweep = ramp(u_start, limit, lambda p, c: c >= threshold_A or c <= -threshold_A)
    _goal, pos, cur, vel = sweep.column(motor)
    if np.any(cur >= threshold_A) and not np.any(cur >= stop_A):
        # load confirmed: close on until it is clear of the threshold, for the fit
        more = ramp(sweep.goal[motor], search_rad, lambda p, c: c >= stop_A)
        _g2, pos2, cur2, vel2 = more.column(motor)
        pos, cur, vel = (np.concatenate([pos, pos2]), np.concatenate([cur, cur2]),
                         np.concatenate([vel, vel2]))
        sweep = RampResult(sweep.names, sweep.indices, sweep.samples + more.samples,
                           more.stopped, more.goal)
    if np.any(cur <= -threshold_A):
        ramp(sweep.goal[motor], u_start, None)
        raise reversed_error(float(cur.min()), "unloaded its tendon")
    if not np.any(cur >= threshold_A):
        ramp(sweep.goal[motor], u_start, None)
        if progress:
            progress(f"{motor}: no load within {limit - u_start:.2f} rad of closing; "
                     "checking the other way")
        probe = ramp(u_start, u_start - (limit - u_start),
                     lambda p, c: c <= -threshold_A)
        ramp(probe.goal[motor], u_start, None)
        if probe.stopped[motor]:
            raise reversed_error(float(probe.column(motor)[2].min()),
                                 "found no load, opening found one")
        raise DeviceError(f"motor {motor!r}: no load above {threshold_A} A within "
                          f"{limit - u_start:.2g} rad of closing or of opening from the "
                          "start; the tendon is slack, detached, or the current limit too "
                          "low: wind it until just taut with the finger open (or allow more "
                          "travel with --max-slack) and retry; the motor is back where it "
                          "started")
    # keep the sweep monotone in position (the motor can lag the goal, never overtake it)
    order = np.argsort(pos, kind="stable")
    u_taut, baseline, slope, fitted = estimate_taut_point(pos[order], cur[order], threshold_A,
                                                          vel[order])
    first = float(pos[np.nonzero(cur >= threshold_A)[0][0]])
    # back to the new zero: the tendon just taut
    ramp(sweep.goal[motor], u_taut, None)
    return ZeroSearchResult(zero_start + direction * u_taut, zero_start + direction * first,
                            slope, baseline, len(sweep.samples), fitted)


def provisional_calibration(hand_name: str, motors: Sequence[tuple[str, int, int, str]],
                            raw_rad: Mapping[str, float], lo: float, hi: float
                            ) -> HandCalibration:
    """A calibration whose zeros are the given raw positions, range [lo, hi] for every motor.

    motors: (name, id, direction, kind) in bus order.
    """
    return HandCalibration(hand_name, {
        n: MotorCalibration(i, float(raw_rad[n]), d, lo, hi, kind) for n, i, d, kind in motors})
