"""Result files shared by the benchmark scripts: ``--json`` alone prints JSON on stdout
(as before), ``--json PATH`` writes one JSON document to PATH, with what produced it.

The committed documents under ``benchmarks/results/`` are what ``render_readme.py``
turns into the README's tables; each one records the command line that produced it,
so it can be regenerated.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import handcli

STDOUT = "-"


def add_json_option(ap: argparse.ArgumentParser, help_stdout: str) -> None:
    """``--json`` (stdout, as described by help_stdout) or ``--json PATH`` (one document)."""
    ap.add_argument("--json", nargs="?", const=STDOUT, default=None, metavar="PATH",
                    help=f"alone: {help_stdout}; with PATH: one JSON document written to "
                         "PATH (the results and the command that produced them)")


# what a result depends on: a change elsewhere (the README, docs) leaves it clean
CODE_PATHS = ("handcli", "hands", "benchmarks", ":!benchmarks/results", "pyproject.toml")


def _git_commit() -> str | None:
    """The checkout's HEAD commit, with "+dirty" when the code (CODE_PATHS) differs from
    it (None outside a git checkout)."""
    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no",
                                "--", *CODE_PATHS], cwd=root, capture_output=True, text=True,
                               check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return head + ("+dirty" if dirty else "")


# taken when the script starts: a run that takes hours records the code it started on,
# and a timing the load it started under (other jobs on a shared machine)
GIT_COMMIT = _git_commit()
LOAD_AVERAGE_1MIN = os.getloadavg()[0] if hasattr(os, "getloadavg") else None


def document(script: str, result: dict) -> dict:
    """The result with its provenance: script, arguments, date, git commit, the machine's
    load when the script started and its CPU count, handcli version, Python."""
    return {"script": f"benchmarks/{Path(script).name}",
            "argv": sys.argv[1:],
            "date": datetime.date.today().isoformat(),
            "git_commit": GIT_COMMIT,
            "load_average_1min_at_start": LOAD_AVERAGE_1MIN,
            "cpus": os.cpu_count(),
            "handcli_version": handcli.__version__,
            "python": platform.python_version(),
            "result": result}


def write_document(path: str, script: str, result: dict) -> None:
    """Write document(script, result) to path (indented, keys in order, newline at end)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(p.suffix + ".tmp")
    tmp.write_text(json.dumps(document(script, result), indent=1) + "\n", encoding="utf-8")
    tmp.replace(p)


def emit(path: str | None, script: str, result: dict) -> None:
    """The ``--json`` option's output: the result on stdout (``-``), as a document at
    ``path``, or nothing (None)."""
    if path == STDOUT:
        print(json.dumps(result, indent=1))
    elif path:
        write_document(path, script, result)


def print_world_row(r: dict, body: str | None) -> None:
    """One line of a physics-world study: the object, friction and tendon stiffness,
    then ``body`` (None when the row records a grasp that failed: its error instead)."""
    head = f"{r['object']:>3} mu {r['friction']:<4g} k {r['tendon_stiffness']:<7.0e}"
    print(f"{head} grasp failed: {r['error']}" if "error" in r else f"{head} {body}")
