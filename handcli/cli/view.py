"""``handcli view LOG [--speed X] [--view-port PORT]``: replay a log into the live 3-D
view (the same Foxglove WebSocket server and topics as ``--view``, docs/viewer.md).

Every recorded step is streamed (the replay waits for the view after each estimate);
``--speed`` scales the recorded time (0: as fast as the view takes it). The replay
starts when a viewer subscribes (``--no-wait``: at once); ``--hold`` keeps serving after
the last record until Ctrl-C.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import typer

from handcli.cli.common import cli_errors, print_json
from handcli.cli.samples import SAMPLE_LOG, log_or_sample, required_log
from handcli.cli.view_options import DEFAULT_PORT
from handcli.description import load_hand, parse_hand
from handcli.errors import HandDescriptionError, InputError
from handcli.logs.reader import read_log
from handcli.run.view import LiveView, replay


@cli_errors
def view(
    log_path: Path = typer.Argument(None, metavar="LOG", help="A handcli MCAP log (or "
                                    "--sample)."),
    sample_name: str = SAMPLE_LOG,
    speed: float = typer.Option(1.0, "--speed", metavar="X", help="Replay X times as fast "
                                "as recorded (0: as fast as the view takes it)."),
    view_port: int = typer.Option(DEFAULT_PORT, "--view-port", metavar="PORT",
                                  help="TCP port on 127.0.0.1 (0: any free port, printed on "
                                  "stderr)."),
    hand_name: str = typer.Option(None, "--hand", help="Hand description (default: the one "
                                  "stored in the log)."),
    hold: bool = typer.Option(False, "--hold", help="Keep serving after the last record "
                              "until Ctrl-C."),
    wait: bool = typer.Option(True, "--wait/--no-wait", help="Start the replay when a "
                              "viewer subscribes (the default), or at once."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress on stderr."),
) -> None:
    """Replay a log into the live 3-D view (Foxglove WebSocket), every recorded step.

    Writes: nothing; stdout, what was replayed.
    """
    log_path = required_log(log_or_sample(log_path, sample_name))
    if not math.isfinite(speed) or speed < 0:
        raise InputError(f"--speed: expected a finite number >= 0, found {speed}")
    if not 0 <= view_port <= 65535:
        raise InputError(f"--view-port: expected a TCP port in 0..65535, found {view_port}")
    log = read_log(log_path)
    if log.recovered and not quiet:
        print(f"handcli: {log_path}: {log.recovery_note}", file=sys.stderr)
    if hand_name is not None:
        hand = load_hand(hand_name)
    else:
        try:
            hand = parse_hand(log.hand_yaml, source=f"{log_path} (hand.yaml)")
        except HandDescriptionError as exc:
            raise InputError(f"{log_path}: the log's hand description does not load ({exc}); "
                             "pass --hand") from None
    with LiveView(hand, view_port) as live:
        if not quiet:
            print(f"handcli: live view on {live.url} (Foxglove: Open connection, Foxglove "
                  "WebSocket; layout docs/foxglove-layout.json); replaying "
                  f"{log_path} at speed {speed:g}"
                  + (" once a viewer connects" if wait else ""), file=sys.stderr, flush=True)
        if wait:
            live.wait_for_viewer()
        summary = replay(log, live, speed)
        if hold:
            if not quiet:
                print("handcli: replay done; serving until Ctrl-C", file=sys.stderr,
                      flush=True)
            try:
                while True:
                    time.sleep(0.5)
            except KeyboardInterrupt:
                pass
        published = dict(live.published)
    out = {"log": str(log_path), "hand": hand.name, "port": live.port,
           "records": summary.records, "steps": summary.steps,
           "estimates": summary.estimates, "truth_frames": summary.truth_frames,
           "tag_frames": summary.tag_frames, "published": published,
           "broken": live.broken}
    if json_out:
        print_json(out)
    else:
        print(f"replayed {log_path}: {summary.steps} steps, {summary.estimates} estimates, "
              f"{summary.truth_frames} truth frames, {summary.tag_frames} tag frames "
              f"({summary.records} records) on {live.url}")
    if live.broken:
        raise InputError(f"the live view stopped: {live.broken}")
