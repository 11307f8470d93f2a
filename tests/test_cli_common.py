"""Shared CLI helpers (handcli.cli.common): the first-run compile note."""

from __future__ import annotations


def test_first_compile_note(tmp_path, capsys):
    """Said once the install has no kernel cache, not when it has, not with -q."""
    import numpy as np

    from handcli.cli.common import note_first_compile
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
