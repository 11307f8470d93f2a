"""``handcli log``: inspect handcli MCAP logs.

``handcli log info LOG [--json]`` summarises a log: hand, duration, topics and message
counts, ground truth, twiddle steps, metadata and attachments, and whether the file
was recovered from a truncation or damage (with the reader's note on how much was kept
and which bytes were skipped). A recovered log exits 0, with the note also as one
``handcli: note:`` line on stderr; a file that is no readable log exits 2.
"""

from __future__ import annotations

import sys
from typing import Any

import typer

from handcli.cli import log_import as _log_import
from handcli.cli.common import cli_errors, print_json
from handcli.cli.samples import SAMPLE_LOG, log_or_sample, required_log
from handcli.logs.reader import read_log

app = typer.Typer(
    name="log",
    help="Inspect handcli MCAP logs.",
    no_args_is_help=True,
    add_completion=False,
    rich_markup_mode=None,
)


def summarize(log: Any) -> dict[str, Any]:
    """The summary of a HandLog that ``log info`` prints (plain JSON types)."""
    return {
        "path": str(log.path),
        "hand": log.hand_name or None,
        "duration_s": log.duration_s,
        "start_ns": log.start_ns,
        "end_ns": log.end_ns,
        "message_count": log.message_count,
        "chunk_count": log.chunk_count,
        "topics": {t: {"type": log.topics[t], "count": log.topic_counts.get(t, 0)}
                   for t in log.topics},
        "ground_truth": log.has_truth,
        "steps": len(log.motor_command_t),
        "pom_frames": len(log.pom_t),
        "recovered": log.recovered,
        "damaged": log.damaged,
        "skipped_bytes": [list(r) for r in log.skipped_bytes],
        "recovery_note": log.recovery_note or None,
        "tool_version": log.metadata.get("handcli", {}).get("tool_version"),
        "command_line": log.command_line,
        "metadata": {name: sorted(rec) for name, rec in log.metadata.items()},
        "attachments": {name: len(data) for name, data in log.attachments.items()},
    }


@app.command("info")
@cli_errors
def info(
    log_path: str = typer.Argument(None, metavar="LOG", help="A handcli .mcap log (or "
                                   "--sample)."),
    sample_name: str = SAMPLE_LOG,
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Summarise a log: hand, duration, topics, ground truth, steps, recovery.

    Writes: stdout, the summary.
    """
    log_path = str(required_log(log_or_sample(log_path, sample_name)))

    log = read_log(log_path)
    s = summarize(log)
    if log.recovered:
        state = "damaged" if log.damaged else "recovered"
        print(f"handcli: note: log {log.path} is {state}: {log.recovery_note}", file=sys.stderr,
              flush=True)
    if json_out:
        print_json(s)
        return
    lines = [
        f"log:          {s['path']}",
        f"hand:         {s['hand'] or '(unnamed)'}",
        f"duration:     {s['duration_s']:.3f} s, {s['message_count']} messages "
        f"in {s['chunk_count']} chunks",
        f"steps:        {s['steps']} motor commands, {s['pom_frames']} POM tag frames",
        f"ground truth: {'yes' if s['ground_truth'] else 'no'}",
        "recovered:    " + (("yes, damaged: " if s["damaged"] else "yes: ") + s["recovery_note"]
                             if s["recovered"] else "no (complete file)"),
        f"written by:   handcli {s['tool_version'] or '?'}"
        + (f": {' '.join(s['command_line'])}" if s["command_line"] else ""),
        "topics:",
    ]
    width = max((len(t) for t in s["topics"]), default=0)
    for topic, t in s["topics"].items():
        lines.append(f"  {topic:<{width}}  {t['count']:>7}  {t['type']}")
    lines.append("metadata:     " + (", ".join(
        f"{name} ({', '.join(keys)})" for name, keys in s["metadata"].items()) or "none"))
    lines.append("attachments:  " + (", ".join(
        f"{name} ({n} B)" for name, n in s["attachments"].items()) or "none"))
    print("\n".join(lines))


app.command("import")(_log_import.import_command)
