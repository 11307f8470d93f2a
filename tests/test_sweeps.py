"""A sweep's runs give the same results in this process, in local processes and on a
Dask cluster (benchmarks/_parallel.py, used by table1.py, table2.py and
std_coverage.py)."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.long

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture(scope="module")
def bench():
    sys.path.insert(0, str(BENCH))
    try:
        yield importlib.import_module("_parallel"), importlib.import_module("std_coverage")
    finally:
        sys.path.remove(str(BENCH))


def _specs(coverage, tmp_path: Path) -> list[dict]:
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text("particles: 200\ntwiddle:\n  max_steps: 2\n  strategy: random\n")
    todo = coverage.specs(["model"], 2, 7, [1.0], [2e5])
    for s in todo:
        s["config"] = str(cfg)
    return todo


def _same(got: list[dict], want: list[dict]) -> bool:
    """The same runs: objects, seeds, statuses and iterations exactly; the std and error
    to 1e-8 rad (in a long-lived process the compiled kernels have been seen to round
    differently at the 1e-10 rad level, with the same moves and statuses)."""
    return len(got) == len(want) and all(
        (g["object"], g["seed"], g["status"], g["iterations"]) ==
        (w["object"], w["seed"], w["status"], w["iterations"])
        and np.allclose(g["std"], w["std"], rtol=0, atol=1e-8)
        and np.allclose(g["error"], w["error"], rtol=0, atol=1e-8)
        for g, w in zip(got, want, strict=True))


def test_local_processes_and_dask_match_a_serial_run(bench, tmp_path: Path) -> None:
    parallel, coverage = bench
    pytest.importorskip("dask.distributed")
    todo = _specs(coverage, tmp_path)
    with parallel.Runner() as serial:
        want = list(serial.map(coverage.run_one, todo))
    with parallel.Runner(jobs=2) as pool:
        assert _same(list(pool.map(coverage.run_one, todo)), want)
    with parallel.Runner(jobs=2, scheduler="local") as cluster:
        assert _same(list(cluster.map(coverage.run_one, todo)), want)


def test_table2_trials_match_a_serial_run_in_local_processes(bench) -> None:
    """Table 2's SE(3) trial (a fresh estimate, then a paper-style and a reachable goal)
    gives the same outcomes in local processes as in this process (one controller:
    the processes' determinism is the point, not the controllers; trial 5, whose estimate
    converges in a few twiddles, where trial 0 twiddles 30 times at 200 particles)."""
    import argparse

    parallel, _ = bench
    table2 = importlib.import_module("table2")
    a = argparse.Namespace(seed=0, object="C", window=1.0, particles=200, tol=3e-4,
                           oracle_weights="")
    todo = [(5, ["dls"], a)]

    def figures(runs: list[dict]) -> list:
        return [(r["seed"], r["skipped"], [(m, c, o.result.iterations, o.result.reached,
                                             round(o.error_m, 10))
                                            for m, by_c in r["outcomes"].items()
                                            for c, o in by_c.items()]) for r in runs]

    with parallel.Runner() as serial:
        want = figures(list(serial.map(table2.se3_run, todo)))
    with parallel.Runner(jobs=2) as pool:
        assert figures(list(pool.map(table2.se3_run, todo))) == want
    assert sum(len(x[2]) for x in want) >= 2      # both goals were reached for


def test_bad_jobs_is_one_line(bench) -> None:
    parallel, _ = bench
    with pytest.raises(SystemExit, match="--jobs: expected an integer >= 1, found 0"):
        parallel.Runner(jobs=0)
