"""``calibrate hand --from-log`` on a hand whose rest lean is far from its description
(``handcli.run.recorded.LEAN_SEARCH``): a lab's T42 whose fingers lean 0.7 rad further
out than the shipped description says (its open aperture implies 1.1 rad, the file
says 0.4). From the description's own start the fit cannot travel that far (prior
0.3 rad) and ends in a fit the noise model cannot explain; the search over the lean
finds the start from which the fit recovers the truth within its reported std.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.description import load_hand
from handcli.run.synthetic_recording import make_recording, true_hand_of

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_recorded_pipeline import _import_args

pytestmark = pytest.mark.long

runner = CliRunner()
LEAN = 0.7


@pytest.mark.parametrize("hand_name", ["t42"])
def test_a_lean_far_from_the_description_is_found(tmp_path, hand_name):
    hand = load_hand(hand_name)
    rec = make_recording(true_hand_of(hand, LEAN, 1.0), seconds=45.0, seed=3,
                         tag_pos_sigma=0.0001, tag_rot_sigma=0.002, window=0.35,
                         amplitude=0.1)
    csv = tmp_path / "rec.csv"
    csv.write_text(rec.csv_text)
    args = _import_args(csv, tmp_path / "rec.mcap", rec.truth)
    args[args.index("model_o")] = hand_name
    assert runner.invoke(app, args).exit_code == 0
    res = runner.invoke(app, ["calibrate", "hand", "--from-log", str(tmp_path / "rec.mcap"),
                              "--hand", hand_name, "-o", str(tmp_path / "fitted.yaml"),
                              "--sigma-pos", "0.0001", "--sigma-rot", "0.002", "--json"])
    assert res.exit_code == 0, res.output
    cal = json.loads(res.stdout)
    assert cal["fit_cost_per_residual"] < 2.0
    assert any("the fit started from every finger leaned" in n for n in cal["notes"])
    assert "starting also from 10 other leans" in res.stderr      # said before the search
    # with how long it expects (measured on the described lean's starts: not asserted)
    assert re.search(r"other leans \([^)]*\), about \d+ (s|minutes)", res.stderr), res.stderr
    by = {p["name"]: p for p in cal["parameters"]}
    for f in hand.finger_names:
        lean = by[f"{f}_lean"]
        assert lean["identified"]
        assert abs(lean["offset"] - LEAN) <= 3 * lean["std"], lean
        assert abs(lean["offset"] - LEAN) < 0.15, lean
    assert runner.invoke(app, ["hands", "check", str(tmp_path / "fitted.yaml")]).exit_code == 0
