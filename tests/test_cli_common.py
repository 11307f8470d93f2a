"""Shared CLI helpers (handcli.cli.common): the first-run compile note."""

from __future__ import annotations


def test_first_compile_note(tmp_path, capsys, monkeypatch):
    """Said once the install has no kernel cache, not when it has, not with -q."""
    import numpy as np

    from handcli import _jit
    from handcli.cli.common import note_first_compile

    # the note's state is this test's: later compiles in this process say nothing
    monkeypatch.setattr(_jit, "_note", dict(_jit._note))
    from handcli.description import load_hand
    from handcli.model.motion import gamma

    model = tmp_path / "model"
    model.mkdir()
    assert note_first_compile(False, model)
    assert "compiling the numerical kernels" in capsys.readouterr().err
    assert not note_first_compile(True, model)
    (model / "__pycache__").mkdir()
    (model / "__pycache__" / "_kernels._gamma3_serial-118.py311.nbi").write_bytes(b"")
    assert not note_first_compile(False, model)
    assert capsys.readouterr().err == ""
    # the real install: once a kernel has run, its cache is there
    hand = load_hand("model_o")
    gamma(hand, np.array([[1.03, 0.56, 0.92, 0.68, 0.61, 0.55]]), np.zeros((1, 3)))
    assert not note_first_compile(False)


def test_compile_time_counts_the_compiles_not_the_run(monkeypatch, capsys):
    """The exit note sums the outermost compiles (nested ones inside them count once)
    and leaves out the time between them."""
    import time

    from handcli import _jit

    now = [100.0]
    monkeypatch.setattr(time, "perf_counter", lambda: now[0])
    monkeypatch.setattr(_jit, "_note", {"on": True, "said": True, "about": "",
                                        "depth": 0, "t0": 0.0, "total_s": 0.0})
    _jit._compile_started(None)         # kernel A: 5 s, with a nested compile inside
    now[0] += 2.0
    _jit._compile_started(None)
    now[0] += 1.0
    _jit._compile_ended(None)
    now[0] += 2.0
    _jit._compile_ended(None)
    now[0] += 300.0                     # the run goes on, nothing compiles
    _jit._compile_started(None)         # kernel B: 7 s
    now[0] += 7.0
    _jit._compile_ended(None)
    _jit._said_done()
    assert capsys.readouterr().err.strip() == "handcli: the kernels were compiled in 12 s, once"


def _big_batch_in_a_forked_child(q) -> None:
    import numpy as np

    from handcli import _jit

    out = np.zeros(_jit.PARALLEL_MIN * 2)

    def kernel(lo: int, hi: int, o: np.ndarray) -> None:
        o[lo:hi] = np.arange(lo, hi)

    _jit.run_rows(kernel, len(out), out)
    q.put(bool(np.array_equal(out, np.arange(len(out)))))


def test_a_forked_child_splits_a_batch_over_threads_of_its_own():
    """The parent's kernel threads are not in a forked child (a process pool of a
    sweep): a large batch there must run, not wait on the parent's executor."""
    import multiprocessing

    import numpy as np

    from handcli import _jit

    out = np.zeros(_jit.PARALLEL_MIN * 2)
    _jit.run_rows(lambda lo, hi, o: o.__setitem__(slice(lo, hi), 1.0), len(out), out)
    if _jit.n_threads() > 1:
        assert _jit._pool is not None          # the parent's executor exists
    ctx = multiprocessing.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_big_batch_in_a_forked_child, args=(q,))
    p.start()
    p.join(120)                                # a hang fails here, it does not block
    alive = p.is_alive()
    if alive:
        p.kill()
    assert not alive and p.exitcode == 0 and q.get(timeout=5)
