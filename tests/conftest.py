"""Shared fixtures. Tests use seeded numpy Generators only."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import dynamixel_sdk.port_handler
import numpy as np
import pytest

from handcli.description import load_hand
from handcli.model.hand import HandModel
from handcli.run.warmup import warm_up

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = next((p / "shared" / "data" for p in REPO.parents
                    if (p / "shared" / "data").is_dir()), REPO.parent / "shared" / "data")
"""../shared/data of the checkout, or of a directory above it (a git worktree)."""


@pytest.fixture(scope="module")
def model_o() -> HandModel:
    """The shipped Model O description (one per test module)."""
    return load_hand("model_o")


@pytest.fixture(scope="module")
def t42() -> HandModel:
    """The shipped T42 description (one per test module)."""
    return load_hand("t42")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def sdk_reply_timeout(monkeypatch: pytest.MonkeyPatch) -> None:
    """Give the servo emulator's serving thread about 0.2 s to answer a status packet.

    dynamixel_sdk times a reply out after 2 x its USB latency timer + 2 ms (34 ms by
    default); the emulator serves the pty from a thread of the test process, which a
    loaded machine may not schedule that soon. 100 ms of latency keeps a test of a
    silent servo quick and lets a loaded one still hear every answering servo."""
    monkeypatch.setattr(dynamixel_sdk.port_handler, "LATENCY_TIMER", 100)


@pytest.fixture
def apriltag_photos() -> Path:
    """The real photos in ../shared/data/apriltag_photos (looked for above the checkout
    too); skip when absent."""
    path = SHARED_DATA / "apriltag_photos"
    if not path.is_dir():
        pytest.skip("../shared/data/apriltag_photos is not present on this machine")
    return path


def pytest_sessionstart(session: pytest.Session) -> None:
    """Compile the numerical kernels once, before the first test and outside every
    per-test time limit (a cold numba cache takes minutes on a loaded 2-core machine;
    a warm one, a few seconds).

    The first process of the run (pytest-xdist's controller, or pytest alone) compiles
    the elastic-tendon kernels in a second process meanwhile, on another core; the
    test workers start after it and load everything from numba's cache."""
    t0 = time.perf_counter()
    print("handcli tests: compiling (or loading) the numerical kernels once, before the "
          "first test...", file=sys.stderr, flush=True)
    if "PYTEST_XDIST_WORKER" in os.environ or len(os.sched_getaffinity(0)) < 2:
        warm_up(elastic=True)
    else:
        elastic = subprocess.Popen([sys.executable, "-c", "import handcli.run.warmup as w; "
                                    "w.warm_up_elastic()"], cwd=REPO)
        warm_up()
        if elastic.wait() != 0:
            raise pytest.UsageError("compiling the elastic-tendon kernels failed (see "
                                    "above)")
    print(f"handcli tests: kernels ready in {time.perf_counter() - t0:.0f} s",
          file=sys.stderr, flush=True)


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """``-n auto``: one test worker per core, and one more. Many tests wait (for the
    servo emulator's replies and read timeouts, for subprocesses to start), and the
    extra worker uses a core meanwhile."""
    return len(os.sched_getaffinity(0)) + 1


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The test files marked ``long`` first. Workers take whole files in the order
    they are collected; a long file taken last would keep one worker busy after the
    others have finished."""
    items.sort(key=lambda item: item.get_closest_marker("long") is None)


def _one_object(res) -> dict:
    """The single JSON object a CliRunner result printed on stdout."""
    out = res.stdout.strip()
    assert out, f"nothing on stdout (stderr: {res.stderr!r})"
    obj = json.loads(out)                      # exactly one JSON document
    assert isinstance(obj, dict), type(obj)
    return obj


@pytest.fixture
def one_object():
    """The --json tests' check: stdout holds exactly one JSON object (returned)."""
    return _one_object
