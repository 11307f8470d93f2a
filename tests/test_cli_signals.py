"""A program that calls the console entry point in-process keeps its own Ctrl-C.

``main()`` ignores SIGINT once the command is done, against a Ctrl-C in the
interpreter's teardown; it did so in every caller, and a SIGINT ignored there is
inherited by every process the caller starts (a child Python then never raises
KeyboardInterrupt). Only the handcli process itself may do that.
"""

from __future__ import annotations

import signal
import sys

import pytest

from handcli.cli.app import main


def test_main_in_process_leaves_the_callers_sigint_handler(monkeypatch) -> None:
    before = signal.getsignal(signal.SIGINT)
    monkeypatch.setattr(sys, "argv", ["a-program", "hands", "show", "model_o", "--json"])
    with pytest.raises(SystemExit) as exc:
        main()
    assert exc.value.code == 0
    assert signal.getsignal(signal.SIGINT) is before
