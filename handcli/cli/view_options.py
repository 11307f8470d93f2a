"""The ``--view``, ``--view-port`` and ``--view-wait`` options of ``twiddle``,
``estimate``, ``track`` and ``write`` (the live 3-D view, :mod:`handcli.run.view`;
docs/viewer.md)."""

from __future__ import annotations

from contextlib import AbstractContextManager
from typing import NamedTuple

import typer

from handcli.errors import InputError
from handcli.model.hand import HandModel
from handcli.run.view import DEFAULT_PORT, LiveView, live_view

VIEW = typer.Option(False, "--view", help="Stream the run to a live 3-D view: a Foxglove "
                    "WebSocket server on 127.0.0.1 (needs the view extra, foxglove-sdk; "
                    "docs/viewer.md).")
VIEW_PORT = typer.Option(None, "--view-port", metavar="PORT", help="With --view: the TCP "
                         f"port (default {DEFAULT_PORT}; 0: any free port, printed on "
                         "stderr).")


VIEW_WAIT = typer.Option(False, "--view-wait", help="With --view: start the run once a "
                         "viewer has connected, so that it sees the run from its first "
                         "step.")


class Shown(NamedTuple):
    """What ``--view``, ``--view-port`` and ``--view-wait`` ask for."""

    enabled: bool
    port: int
    wait: bool = False

    def live_view(self, hand: HandModel, quiet: bool = False
                  ) -> AbstractContextManager[LiveView | None]:
        """The started live view these options ask for, or None
        (:func:`handcli.run.view.live_view`)."""
        return live_view(self.enabled, hand, self.port, quiet, wait=self.wait)


NOT_SHOWN = Shown(False, 0)


def shown(view: bool, port: int | None, wait: bool = False) -> Shown:
    """The checked view options; --view-port or --view-wait without --view is an error."""
    if wait and not view:
        raise InputError("--view-wait: only with --view")
    return Shown(view, view_port(view, port), wait)


def view_port(view: bool, port: int | None) -> int:
    """The port to serve on; --view-port without --view, or out of range, is an error."""
    if port is not None and not view:
        raise InputError(f"--view-port {port}: only with --view")
    port = DEFAULT_PORT if port is None else port
    if not 0 <= port <= 65535:
        raise InputError(f"--view-port: expected a TCP port in 0..65535, found {port}")
    return port
