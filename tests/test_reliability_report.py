"""docs/reliability.md quotes how many bad inputs, fuzz examples, kill points and random
runs the reliability tests try; this test recomputes the table from the test modules
themselves and checks that the document carries it unchanged.

Regenerate the table after changing a test: ``HANDCLI_UPDATE_DOCS=1 python -m pytest
tests/test_reliability_report.py``.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from collections import Counter
from pathlib import Path
from types import ModuleType

HERE = Path(__file__).resolve().parent
DOC = HERE.parent / "docs" / "reliability.md"
BEGIN, END = "<!-- counts: begin (tests/test_reliability_report.py) -->", "<!-- counts: end -->"


def _load(name: str) -> ModuleType:
    key = f"_reliability_{name}"
    if key in sys.modules:
        return sys.modules[key]
    spec = importlib.util.spec_from_file_location(key, HERE / f"test_reliability_{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[key] = mod
    spec.loader.exec_module(mod)
    return mod


def counts_table() -> str:
    inputs, props = _load("inputs"), _load("properties")
    crash, faults = _load("crash"), _load("faults")
    groups = Counter(c.group for c in inputs.CASES)
    commands = sorted({" ".join(c.argv[:2]) if c.argv[0] in ("hands", "log", "calibrate")
                       else c.argv[0] for c in inputs.CASES})
    rows = [("bad-input cases (CliRunner), all subcommands", len(inputs.CASES))]
    rows += [(f"  {g}", n) for g, n in sorted(groups.items())]
    rows += [
        ("bad-input cases re-run as real processes", len(inputs.SUBPROCESS_CASES)),
        ("click usage errors (exit 2, no traceback)", len(inputs.USAGE_CASES)),
        ("subcommands covered", len(commands)),
        ("hypothesis examples, loaders (total)", sum(props.EXAMPLES.values())),
    ]
    rows += [(f"  {k}", v) for k, v in props.EXAMPLES.items()]
    rows += [
        ("SIGKILL trials of twiddle --sim (forked + real processes)",
         crash.KILL_TRIALS + crash.KILL_TRIALS_EXEC),
        ("SIGINT: commands interrupted (exit 130, MCAP summary readable)",
         len(crash.SIGINT_COMMANDS)),
        ("seeded random estimation runs (no NaN/inf)", faults.RANDOM_RUNS),
        ("motor-range examples (twiddle + candidates), controller examples",
         f"{faults.MOTOR_RANGE_EXAMPLES} + 25"),
    ]
    lines = ["| what was tried | count |", "|---|---|"]
    lines += [f"| {name} | {n} |" for name, n in rows]
    lines.append("")
    lines.append("Subcommands in the corpus: " + ", ".join(f"`{c}`" for c in commands) + ".")
    return "\n".join(lines)


def test_docs_carry_the_current_counts() -> None:
    table = counts_table()
    text = DOC.read_text(encoding="utf-8")
    assert BEGIN in text and END in text, f"{DOC}: the counts markers are missing"
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    current = rest.split(END, 1)[0].strip()
    if os.environ.get("HANDCLI_UPDATE_DOCS"):
        DOC.write_text(f"{head}{BEGIN}\n{table}\n{END}{tail}", encoding="utf-8")
        current = table
    assert current == table, ("docs/reliability.md is out of date; run HANDCLI_UPDATE_DOCS=1 "
                              "python -m pytest tests/test_reliability_report.py")
