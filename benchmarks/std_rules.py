"""Which rule for the reported std covers the error? Offline, on a coverage run.

Reads a ``std_coverage.py --json`` document (every run's error, reported std and the
last step's fits, ``EstimateResult.fits``) and scores candidate rules for the std
reported with the point, per status: the fraction of joints whose error lies within
2 std, the median std over the error's RMS spread, and the median error/std.

Rules (each a function of one run's record):

- ``reported``: what the run reported (the rule of the code that made the document);
- ``particles x cost``: the particles' std scaled by the fixed-hand fit's reduced
  chi-square (what a rejected fit did before the fits' own std counted);
- ``every fit``: at least each fit's std scaled by its reduced chi-square;
- ``every fit, prior when unexplained``: and at least the prior box's spread (uniform:
  range / sqrt(12)) when the run has not converged and no fit costs at most
  ``--fit-gate`` per residual (the code's prior is the tendon prior, whose spread the
  document does not record; the box stands in for it).

Usage (the settings of ``handcli.estimation.session`` were chosen on seeds 1000-1039
and reported on seeds 0-99)::

    python benchmarks/std_rules.py benchmarks/results/std_coverage_model_seeds1000.json
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable

import numpy as np

BOX_STD = (1.4 / np.sqrt(12.0), 1.2 / np.sqrt(12.0))   # proximal, distal: PriorBox()


def _scaled(fit: dict | None) -> np.ndarray | None:
    if fit is None:
        return None
    return np.asarray(fit["std"], dtype=float) * np.sqrt(max(1.0, fit["cost_per_residual"]))


def every_fit(r: dict) -> np.ndarray:
    s = [np.asarray(r["std"], dtype=float)]
    for key in ("hand_as_described", "hand_fitted"):
        v = _scaled(r["fits"].get(key))
        if v is not None:
            s.append(v)
    return np.maximum.reduce(s)


def particles_x_cost(r: dict) -> np.ndarray:
    f = r["fits"]
    fit = f.get("hand_as_described") or f.get("hand_fitted")
    cost = 1.0 if fit is None else fit["cost_per_residual"]
    std = np.asarray(f["particles"]["std"], dtype=float) * np.sqrt(max(1.0, cost))
    return std if r["crlb_std"] is None else np.maximum(std, r["crlb_std"])


def prior_when_unexplained(gate: float) -> Callable[[dict], np.ndarray]:
    def rule(r: dict) -> np.ndarray:
        s = every_fit(r)
        fits = [r["fits"].get(k) for k in ("hand_as_described", "hand_fitted")]
        explained = any(f is not None and f["cost_per_residual"] <= gate for f in fits)
        if r["status"] != "converged" and not explained:
            s = np.maximum(s, np.tile(BOX_STD, len(s) // 2))
        return s
    return rule


def score(rows: list[dict], rule: Callable[[dict], np.ndarray]) -> dict:
    E = np.concatenate([np.abs(r["error"]) for r in rows])
    S = np.concatenate([rule(r) for r in rows])
    return {"within_2std": float(np.mean(E <= 2 * S)),
            "std_over_spread": float(np.median(S) / np.sqrt(np.mean(E ** 2))),
            "median_error_over_std": float(np.median(E / S))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("document", help="a std_coverage.py --json document")
    ap.add_argument("--fit-gate", type=float, default=10.0)
    a = ap.parse_args()
    with open(a.document) as f:
        doc = json.load(f)
    rows = [r for r in doc.get("result", doc)["runs"] if r["error"] is not None]
    rules = {"reported": lambda r: np.asarray(r["std"], dtype=float),
             "particles x cost": particles_x_cost, "every fit": every_fit,
             "every fit, prior when unexplained": prior_when_unexplained(a.fit_gate)}
    print("| rule | runs | status | joints within 2 std | std / error spread | "
          "median error / std |")
    print("|---|---|---|---|---|---|")
    for name, rule in rules.items():
        for status in ("all", "converged", "not_converged", "model_mismatch"):
            sel = [r for r in rows if status == "all" or r["status"] == status]
            if sel:
                s = score(sel, rule)
                print(f"| {name} | {len(sel)} | {status} | {s['within_2std']:.2f} | "
                      f"{s['std_over_spread']:.2f} | {s['median_error_over_std']:.1f} |")


if __name__ == "__main__":
    main()
