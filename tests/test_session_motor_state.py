"""Reading the motor moves of a log whose /handcli/motor_state records are missing.

The format makes motor_state optional. The start of the first move is the last motor
reading before the first command; without one, the start is unknown, and taking the
first command as the start would make the first move zero (an estimate then
"converges" far from the truth). Oracle: the same simulated run recorded with every
record, and the simulator's own commands.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from handcli.description import load_hand
from handcli.errors import LogFormatError
from handcli.estimation.filter import FilterSettings
from handcli.estimation.session import estimate, run_data_from_log
from handcli.logs.reader import read_log
from handcli.logs.writer import LogWriter
from handcli.run.twiddle import record_twiddle
from handcli.sim.world import Mismatch, SimWorld

SP, SR = 5e-4, 0.01
STEPS = 4


class _Dropping:
    """A recorder that forwards everything to a LogWriter but the motor_state records
    for which ``keep(t_ns)`` is False."""

    def __init__(self, writer: LogWriter, keep: Any) -> None:
        self._w, self._keep = writer, keep

    def motor_state(self, t_ns: int, *args: Any) -> None:
        if self._keep(t_ns):
            self._w.motor_state(t_ns, *args)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._w, name)


def _record(path: Path, keep: Any) -> Path:
    """The same seeded twiddle run every time (a T42 on the middle cuboid, exact model),
    with motor_state kept where ``keep(t_ns)``."""
    hand = load_hand("t42")
    world = SimWorld(hand, "MC", seed=3, mismatch=Mismatch.none())
    with LogWriter(path, hand_yaml=Path(hand.source).read_text(encoding="utf-8")) as w:
        record_twiddle(world, _Dropping(w, keep), STEPS, 0.1, np.random.default_rng(4))
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("motor_state")
    full = read_log(_record(d / "full.mcap", lambda t: True))
    t_first = int(full.motor_command_t[0])
    return {"full": full,
            "none": read_log(_record(d / "none.mcap", lambda t: False)),
            "start_only": read_log(_record(d / "start.mcap", lambda t: t < t_first))}


def test_the_full_log_measures_the_first_move_from_the_reading(logs, t42):
    log = logs["full"]
    data = run_data_from_log(log, t42, SP, SR)
    fi = [log.motor_names.index(m) for m in t42.finger_motor]
    first_cmd = log.motor_command[0, fi]
    # the first move is the first command minus the reading at the start (up to the
    # motor noise and the 4096-tick quantisation): far from zero
    np.testing.assert_allclose(data.u0 + data.steps[0].du, data.steps[0].u)
    np.testing.assert_allclose(data.steps[0].du, first_cmd - data.u0, atol=0.01)
    assert np.max(np.abs(data.steps[0].du)) > 0.02
    assert data.notes == []


def test_a_log_without_motor_state_is_an_error_naming_it(logs, t42):
    """The bug: the first command was taken as the start, the first move became zero."""
    log = logs["none"]
    assert len(log.motor_state_t) == 0 and len(log.steps()) == STEPS
    with pytest.raises(LogFormatError, match=r"/handcli/motor_state.*before the first "
                       r"motor command.*no /handcli/motor_state records"):
        run_data_from_log(log, t42, SP, SR)


def test_readings_only_at_the_start_use_the_commands_and_say_so(logs, t42):
    """With the start read but no reading in the steps, each step ends at its command
    (the motors are assumed to reach it): the moves are the commands' differences, the
    first measured from the reading, and the estimate's notes state the assumption."""
    full = run_data_from_log(logs["full"], t42, SP, SR)
    log = logs["start_only"]
    data = run_data_from_log(log, t42, SP, SR)
    fi = [log.motor_names.index(m) for m in t42.finger_motor]
    cmds = log.motor_command[:, fi]
    np.testing.assert_array_equal(data.u0, full.u0)
    np.testing.assert_allclose([s.du for s in data.steps],
                               np.diff(np.vstack([data.u0, cmds]), axis=0), atol=1e-12)
    assert len(data.notes) == 1 and f"{STEPS} of {STEPS} steps" in data.notes[0]
    res = estimate(t42, data, FilterSettings(n_particles=300), np.random.default_rng(0),
                   stop_at_convergence=False, bound=None)
    assert any("assumed to have reached them" in n for n in res.notes), res.notes
