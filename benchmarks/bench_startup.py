"""Start-up of the ``handcli`` command, beside Python's own, in one run.

Each command is launched ``--launches`` times as a fresh process (round-robin over the
commands, so a change of the machine's load during the run touches all of them
alike), after one untimed launch that writes Python's bytecode and numba's kernel
cache, as a user's second run finds them. For each: the wall time (median, min, max)
and the CPU time the process used (user + system, from the OS), and both as ratios to
``python -c pass`` measured in the same run. The reference rows are ``python -c pass``
and ``python -c "import numpy"``.

On a machine shared with other jobs the wall time is mostly waiting for a core; the
CPU time is the better figure for what a quiet machine would show (there, wall is
CPU plus a little I/O), and the ratios to ``python -c pass`` the better one to compare
across runs. The load average is recorded before and after.

``start_ms`` of a simulator command is its wall time less the time the command itself
reports for its work (the ``time: ... s wall`` line of twiddle's summary): how long
after launch its work starts.

``--cold`` also runs ``handcli estimate sample_logs/model_o_C.mcap`` once with an empty
kernel cache (``NUMBA_CACHE_DIR`` pointing at a new temporary directory: the first run
after install) and then once more warm, and records what it said on stderr.

    python benchmarks/bench_startup.py [--launches 7] [--cold] [--json [PATH]]
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _results import add_json_option, emit  # benchmarks/_results.py

REPO = Path(__file__).resolve().parent.parent
SAMPLE_LOG = REPO / "sample_logs" / "model_o_C.mcap"


def _env(extra: dict[str, str] | None = None) -> dict[str, str]:
    """The children's environment: this checkout's handcli first on the path, bytecode
    written (as a normal install has it; some sandboxes set PYTHONDONTWRITEBYTECODE)."""
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"]
                                     if env.get("PYTHONPATH") else "")
    env.update(extra or {})
    return env


def launch(argv: list[str], env: dict[str, str]) -> tuple[float, float, str, str]:
    """Run argv to its end: (wall s, CPU s of the child (user + system), stdout, stderr)."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(argv, env=env, cwd=REPO, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise SystemExit(f"bench_startup: {' '.join(argv)} exited {p.returncode}:\n"
                         f"{p.stderr[-2000:]}")
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return wall, cpu, p.stdout, p.stderr


def _work_s(stdout: str, stderr: str) -> float | None:
    """The wall time a simulator command reports for its own work, s (None if absent)."""
    m = re.search(r"time:\s+[\d.]+ s simulated, ([\d.]+) s wall", stdout + stderr)
    return float(m.group(1)) if m else None


def commands(tmp: Path) -> dict[str, list[str]]:
    py = sys.executable
    hc = [py, "-m", "handcli"]
    return {
        "python -c pass": [py, "-c", "pass"],
        "python -c 'import numpy'": [py, "-c", "import numpy"],
        "handcli --version": [*hc, "--version"],
        "handcli hands show model_o": [*hc, "hands", "show", "model_o"],
        "handcli hands show t42": [*hc, "hands", "show", "t42"],
        "handcli twiddle --sim --steps 1": [*hc, "twiddle", "--sim", "--steps", "1", "-o",
                                            str(tmp / "tw.mcap"), "--overwrite"],
        "handcli estimate sample_logs/model_o_C.mcap": [*hc, "estimate", str(SAMPLE_LOG),
                                                        "-q"],
    }


def _stats(x: list[float]) -> dict[str, float]:
    a = np.array(x) * 1e3
    return {"median_ms": round(float(np.median(a)), 1), "min_ms": round(float(a.min()), 1),
            "max_ms": round(float(a.max()), 1)}


def warm(launches: int, env: dict[str, str]) -> dict:
    with tempfile.TemporaryDirectory() as d:
        cmds = commands(Path(d))
        for argv in cmds.values():                  # bytecode, numba's cache
            launch(argv, env)
        wall: dict[str, list[float]] = {k: [] for k in cmds}
        cpu: dict[str, list[float]] = {k: [] for k in cmds}
        start: dict[str, list[float]] = {k: [] for k in cmds}
        for _ in range(launches):
            for name, argv in cmds.items():
                w, c, out, err = launch(argv, env)
                wall[name].append(w)
                cpu[name].append(c)
                work = _work_s(out, err)
                if work is not None:
                    start[name].append(w - work)
    ref_w = float(np.median(wall["python -c pass"]))
    ref_c = float(np.median(cpu["python -c pass"]))
    rows = {}
    for name in cmds:
        row = {"wall": _stats(wall[name]), "cpu": _stats(cpu[name]),
               "wall_ratio_to_python_pass": round(float(np.median(wall[name])) / ref_w, 2),
               "cpu_ratio_to_python_pass": round(float(np.median(cpu[name])) / ref_c, 2)}
        if start[name]:
            row["start_ms"] = _stats(start[name])
        rows[name] = row
    return rows


def cold(env: dict[str, str]) -> dict:
    """The first estimate after install (empty kernel cache), then the same warm."""
    argv = [sys.executable, "-m", "handcli", "estimate", str(SAMPLE_LOG)]
    with tempfile.TemporaryDirectory() as cache:
        cold_env = dict(env, NUMBA_CACHE_DIR=cache)
        w0, c0, _, err0 = launch(argv, cold_env)
        w1, c1, _, _ = launch(argv, cold_env)
    said = [line for line in err0.splitlines() if "compil" in line]
    return {"command": "handcli estimate sample_logs/model_o_C.mcap",
            "cold": {"wall_s": round(w0, 1), "cpu_s": round(c0, 1), "stderr_notes": said},
            "warm": {"wall_s": round(w1, 2), "cpu_s": round(c1, 2)}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--launches", type=int, default=7, help="timed launches per command")
    ap.add_argument("--cold", action="store_true",
                    help="also the first estimate with an empty kernel cache (minutes)")
    add_json_option(ap, "the result as JSON")
    a = ap.parse_args()
    env = _env()
    load_before = os.getloadavg()
    result: dict = {"launches": a.launches, "cpus": os.cpu_count(),
                    "load_average_before": [round(x, 2) for x in load_before]}
    result["commands"] = warm(a.launches, env)
    if a.cold:
        result["first_run"] = cold(env)
    result["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
    for name, row in result["commands"].items():
        extra = f"  start {row['start_ms']['median_ms']:.0f} ms" if "start_ms" in row else ""
        print(f"{name:46s} wall {row['wall']['median_ms']:7.0f} ms "
              f"({row['wall_ratio_to_python_pass']:5.1f}x)  cpu {row['cpu']['median_ms']:6.0f}"
              f" ms ({row['cpu_ratio_to_python_pass']:5.1f}x){extra}", file=sys.stderr)
    if "first_run" in result:
        fr = result["first_run"]
        print(f"first estimate, empty cache: {fr['cold']['wall_s']} s wall, "
              f"{fr['cold']['cpu_s']} s CPU; then warm {fr['warm']['wall_s']} s wall",
              file=sys.stderr)
    print(f"load average {load_before[0]:.1f} before, {os.getloadavg()[0]:.1f} after "
          f"({os.cpu_count()} cores)", file=sys.stderr)
    emit(a.json, __file__, result)


if __name__ == "__main__":
    main()
