"""Render the README's measured figures from the committed benchmark results.

Each block of README.md between ``<!-- BEGIN name -->`` and ``<!-- END name -->`` is
rendered from one JSON document under ``benchmarks/results/`` (written by the
benchmark scripts' ``--json PATH``), so a figure in the README is always one that a
committed result holds, with the command that produced it:

- ``sample-logs``: ``results/sample_logs.json`` (``benchmarks/sample_logs.py``);
- ``table1``: ``results/table1.json`` (``benchmarks/table1.py``);
- ``table2``: ``results/table2.json`` (``benchmarks/table2.py``);
- ``table1-physics``, ``table2-physics``: ``results/table1_physics.json`` and
  ``results/table2_physics.json`` (the same scripts with ``--world physics``): the
  tables in the MuJoCo physics world, each right after its model-world block. These
  two are optional: when the README does not hold one and its document exists, the
  block is added after the model world's (so a physics table appears once its result
  is committed);
- ``speed``: ``results/bench_filter.json``, ``results/bench_control.json`` and the
  write loop's compute in ``results/table2.json``.

A block whose document is missing is an error, and so is a block name the README
does not hold.

    python benchmarks/render_readme.py           # rewrite the blocks of README.md
    python benchmarks/render_readme.py --check   # exit 1 with a diff when they differ
"""

from __future__ import annotations

import argparse
import difflib
import json
import re
import statistics
import sys
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
README = ROOT / "README.md"
HAND_NAMES = {"model_o": "Model O", "t42": "T42"}
CONFIG_NAMES = {"active": "active", "random": "random (baseline)",
                "active-fixed": "active, no larger moves",
                "active-ensemble": "active, no lookahead",
                "random-small": "random, 0.15 rad", "random-1frame": "random, 1 frame a step"}


class RenderError(Exception):
    """The README or a result document is not what the renderer expects."""


# --------------------------------------------------------------------------- helpers


def _load(name: str) -> dict:
    path = RESULTS / name
    if not path.is_file():
        raise RenderError(f"{path.relative_to(ROOT)}: expected a committed result document "
                          "(run the benchmark with --json PATH), found no file")
    return json.loads(path.read_text(encoding="utf-8"))


def _command(doc: dict) -> str:
    """The command line that produced doc, as a user would type it: from the repository
    root, or from ``benchmarks/`` when its ``--json`` path was relative to that folder."""
    argv = doc["argv"]
    out = argv[argv.index("--json") + 1] if "--json" in argv[:-1] else ""
    if out.startswith("results/"):
        return " ".join(["cd benchmarks && python", Path(doc["script"]).name, *argv])
    return " ".join(["python", doc["script"], *argv])


def _provenance(doc: dict) -> str:
    commit = doc.get("git_commit")
    at = f" at commit `{commit[:7]}`" if commit else ""
    dirty = " (with uncommitted changes)" if commit and commit.endswith("+dirty") else ""
    return (f"`{_command(doc)}`, run {doc['date']} on handcli {doc['handcli_version']}"
            f"{at}{dirty}")


def _g(x: float, digits: int = 3) -> str:
    return f"{x:.{digits}f}"


def _it(x: float) -> str:
    """An iteration count: integral values without decimals, others with one."""
    return f"{x:.0f}" if float(x).is_integer() else f"{x:.1f}"


def _dist(values: list[float], fmt: Callable[[float], str],
          fmt_mean: Callable[[float], str] | None = None) -> str:
    """mean / median / worst of values (the mean with fmt_mean when given)."""
    mean = (fmt_mean or fmt)(statistics.fmean(values))
    return " / ".join([mean, fmt(statistics.median(values)), fmt(max(values))])


def _seeds(seeds: list[int]) -> str:
    if seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"seeds {seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else f"seed {seeds[0]}"
    return "seeds " + ", ".join(map(str, seeds))


def _sim_model(noise: dict, mismatch: dict) -> str:
    frames = round(noise["frame_rate"] * noise["dwell_s"])
    lab = ""
    if "motor_zero_sigma" in mismatch:
        lab = (f"; a lab's calibration errors: motor zeros {mismatch['motor_zero_sigma']:g} rad, "
               f"the camera-to-hand transform {mismatch['camera_pos_error'] * 1e3:g} mm and "
               f"{mismatch['camera_rot_error_deg']:g} degree off, "
               + ("mismatch drawn per finger, " if mismatch.get("per_finger") else "")
               + ("grasps screened to survive the twiddles" if mismatch.get("screen_grasp")
                  else "grasps not screened"))
    return (f"tag noise {noise['tag_pos_sigma'] * 1e3:g} mm and {noise['tag_rot_sigma']:g} rad "
            f"per frame at {noise['frame_rate']:g} Hz, {frames} frames after each move "
            f"settles, motor noise {noise['motor_sigma']:g} rad; the true hand's pulley radii "
            f"{mismatch['pulley_rel'] * 100:g} %, springs {mismatch['spring_rel'] * 100:g} % "
            f"and contact points {mismatch['contact_sigma'] * 1e3:g} mm off its description"
            f"{lab}")


# --------------------------------------------------------------------------- blocks


def render_sample_logs(doc: dict) -> str:
    lines = ["| log | hand, object | exit code | iterations to convergence | largest std, rad "
             "| largest error, rad |", "|---|---|---|---|---|---|"]
    for r in doc["result"]["logs"]:
        it = r["iterations"] if r["converged"] else f"not converged ({r['iterations']})"
        lines.append(f"| `{r['log']}` | {HAND_NAMES[r['hand']]}, {r['object']} | "
                     f"{r['exit_code']} | {it} | {_g(r['max_std_rad'], 4)} | "
                     f"{_g(r['max_abs_error_rad'], 4)} |")
    lines += ["", f"From {_provenance(doc)}."]
    return "\n".join(lines)


TABLE1_TARGET_MEDIAN = 5       # iterations, per object
TABLE1_TARGET_ERROR = 0.03     # rad, mean over the seeds of the largest joint error


def _table1_met(summary: dict, objects: list[str], config: str) -> int:
    """How many objects meet both Table 1 targets with config."""
    return sum(summary[(o, config)]["iterations_median"] <= TABLE1_TARGET_MEDIAN
               and summary[(o, config)]["error_mean"] <= TABLE1_TARGET_ERROR for o in objects)


def _world(kind: str) -> str:
    return "physics" if kind == "physics" else "model"


def _sim_physics(noise: dict, physics: dict | None) -> str:
    """The physics world's settings and sensor noise, in words."""
    frames = round(noise["frame_rate"] * noise["dwell_s"])
    if physics is None:
        params = "at its default settings"
    else:
        params = (f"tendon stiffness {physics['tendon_stiffness']:g} N/m, friction "
                  f"{physics['friction']:g}, grip force {physics['grip_force']:g} N")
    return (f"the MuJoCo physics world ([docs/physics-world.md](docs/physics-world.md)), "
            f"{params}, built from the hand's description (the estimator's motion model is "
            "not what moves it: springs, a stretching tendon, round fingertips that roll "
            f"and slide, a free object under gravity); tag noise "
            f"{noise['tag_pos_sigma'] * 1e3:g} mm and {noise['tag_rot_sigma']:g} rad per "
            f"frame at {noise['frame_rate']:g} Hz, {frames} frames after each move settles, "
            f"motor noise {noise['motor_sigma']:g} rad")


def render_table1(doc: dict) -> str:
    res = doc["result"]
    runs = res["runs"]
    physics = _world(runs[0].get("world", "model")) == "physics"
    configs = list(dict.fromkeys(r["config"] for r in runs))
    objects = list(dict.fromkeys(r["object"] for r in runs))
    summary = {(s["object"], s["config"]): s for s in res["summary"]}
    with_status = all("status" in r for r in runs)
    lines = ["| object (hand) | twiddles | converged" + (" / not / mismatch" if with_status
                                                      else "") +
             " | iterations: mean / median / worst | "
             "max joint error, rad: mean / median / worst | error / bound, median |" +
             (" joints within 2 std |" if with_status else ""),
             "|---|---|---|---|---|---|" + ("---|" if with_status else "")]

    def row(label: str, config: str, rs: list[dict], bound: str) -> str:
        it = [r["iterations"] for r in rs]
        er = [r["max_abs_error_rad"] for r in rs]
        conv = sum(r["converged"] for r in rs)
        if with_status:
            n = {st: sum(r["status"] == st for r in rs)
                 for st in ("converged", "not_converged", "model_mismatch")}
            cov = sum(r["covered_2std"] for r in rs) / len(rs)
            status = f"{n['converged']} / {n['not_converged']} / {n['model_mismatch']}"
            tail = f" {cov:.2f} |"
        else:
            status, tail = f"{conv}/{len(rs)}", ""
        return (f"| {label} | {CONFIG_NAMES.get(config, config)} | {status} | "
                f"{_dist(it, _it, lambda x: f'{x:.1f}')} | {_dist(er, _g)} | {bound} |{tail}")

    for obj in objects:
        first = True
        for config in configs:
            rs = [r for r in runs if r["object"] == obj and r["config"] == config]
            s = summary[(obj, config)]
            label = f"{obj} ({HAND_NAMES[s['hand']]})" if first else ""
            first = False
            b = s.get("error_to_bound_median")
            lines.append(row(label, config, rs, "-" if b is None else f"{b:.1f}"))
        s = summary[(obj, configs[0])]
        (pi, pis), (pe, pes) = s["paper_iterations"], s["paper_error"]
        lines.append(f"| | paper (hardware) | - | {pi} ± {pis} (mean ± std) | "
                     f"{pe} ± {pes} (mean ± std) | - |" + (" - |" if with_status else ""))
    for config in configs:
        rs = [r for r in runs if r["config"] == config]
        lines.append(row(f"all {len(objects)} objects" if config == configs[0] else "",
                         config, rs, "-"))
    particles = res["particles"]
    lines += ["", "Against the targets (a median of at most "
              f"{TABLE1_TARGET_MEDIAN} iterations and a mean error of at most "
              f"{TABLE1_TARGET_ERROR} rad on every object): " + "; ".join(
                  f"{CONFIG_NAMES.get(c, c)} meets both on {_table1_met(summary, objects, c)} "
                  f"of {len(objects)} objects" for c in configs) + "."]
    lines += ["",
              f"{len(objects)} objects, {_seeds(res['seeds'])} each, configurations "
              f"{', '.join(f'`{c}`' for c in configs)}; "
              f"{particles['model_o']:,} particles on the Model O and "
              f"{particles['t42']:,} on the T42; twiddles of {res['amplitude_rad']:g} rad "
              "per motor (active twiddles: up to twice that once the estimate is sharp); "
              f"a run that has not converged after {res['max_steps']} "
              f"iterations counts at {res['max_steps']}, with its error then. Simulation: "
              + (_sim_physics(res["sim_noise"], res.get("physics")) if physics else
                 _sim_model(res["sim_noise"], res["mismatch"])) + ".",
              "", f"From {_provenance(doc)}."]
    if physics:
        lines[:0] = ["In the MuJoCo physics world, on the same objects "
                     f"({_seeds(res['seeds'])}, every configuration of the script; the "
                     "estimator of the commit named below the table):", ""]
    return "\n".join(lines)


TABLE2_TARGET_MM = 0.3          # mean error over a letter's waypoints
TABLE2_TARGET_ITERATIONS = 3    # mean moves per waypoint
TABLE2_TARGET_SE3_MM = 0.5
TABLE2_TARGET_SE3_RAD = 0.02
TABLE2_PHYSICS_TARGET_MM = 0.5          # the physics world's letters (issue 16)
TABLE2_PHYSICS_TARGET_ITERATIONS = 4


def render_table2(doc: dict) -> str:
    res = doc["result"]
    noise = res["noise_model"]
    physics = _world(noise.get("world", "model")) == "physics"
    target_mm = TABLE2_PHYSICS_TARGET_MM if physics else TABLE2_TARGET_MM
    target_it = TABLE2_PHYSICS_TARGET_ITERATIONS if physics else TABLE2_TARGET_ITERATIONS
    by_c = res["letters"]["by_controller"]
    controllers = list(by_c)
    names = {"dls": "damped least squares", "transpose": "Jacobian transpose (baseline)"}
    lines = ["| goal | controller | waypoints reached / given up / all | error, mm: mean / "
             "median / worst | iterations per waypoint: mean / median / worst | trials written "
             "/ refused | regrasps | paper (hardware): error / iterations |",
             "|---|---|---|---|---|---|---|---|"]

    def row(label: str, c: str, v: dict, trials: str, regrasps: str, paper: str,
            rad: bool) -> str:
        if not v["waypoints"]:          # every trial refused: nothing written
            return (f"| {label} | {names.get(c, c)} | 0 / 0 / 0 | - | - | {trials} | "
                    f"{regrasps} | {paper} |")
        err = " / ".join(_g(v[k], 2) for k in ("mean_error_mm", "median_error_mm",
                                                "max_error_mm"))
        if rad:
            err += " mm; " + " / ".join(_g(v[k], 3) for k in ("mean_error_rad",
                                                               "median_error_rad",
                                                               "max_error_rad")) + " rad"
        its = (f"{v['mean_iterations']:.2f} / {_it(v['median_iterations'])} / "
               f"{v['max_iterations']}")
        return (f"| {label} | {names.get(c, c)} | {v['reached']} / {v['unreachable']} / "
                f"{v['waypoints']} | {err} | {its} | {trials} | {regrasps} | {paper} |")

    for L in by_c[controllers[0]]:
        for k, c in enumerate(controllers):
            v = by_c[c][L]
            paper = f"{v['paper_error_mm']} mm / {v['paper_iterations']}" if k == 0 else ""
            refused = v.get("refused_trials", 0)
            trials = f"{res['trials'] - refused} / {refused}" if k == 0 else ""
            rg = str(v["regrasps"])
            if v.get("regrasps_in_refused_trials"):
                rg += f" (+ {v['regrasps_in_refused_trials']} in the refused trials)"
            lines.append(row(f'letter "{L}"' if k == 0 else "", c, v, trials,
                             rg if k == 0 else "", paper, False))
    se3 = res["se3"]
    for mode, label in (("reachable", "SE(3), reachable goals"
                         + (" (driven)" if physics else "")),
                        ("paper", "SE(3), paper-style goals")):
        for k, c in enumerate(controllers):
            v = se3[mode][c]
            if not v["waypoints"]:
                continue
            paper = (f"{v['paper_error_mm']} mm, {v['paper_error_rad']} rad"
                     if k == 0 and mode == "paper" else "")
            lines.append(row(label if k == 0 else "", c, v, "-", "-", paper, True))
    lines.append("")
    first = by_c[controllers[0]]
    met = [L for L, v in first.items() if v["waypoints"]
           and v["mean_error_mm"] <= target_mm
           and v["mean_iterations"] <= target_it
           and not v.get("refused_trials", 0)]
    refused = sum(v.get("refused_trials", 0) for v in first.values())
    se3_met = [label for mode, label in (("reachable", "the reachable"),
                                         ("paper", "the paper-style"))
               if se3[mode][controllers[0]]["waypoints"]
               and se3[mode][controllers[0]]["mean_error_mm"] <= TABLE2_TARGET_SE3_MM
               and se3[mode][controllers[0]]["mean_error_rad"] <= TABLE2_TARGET_SE3_RAD]
    se3_target = "" if physics else (f"; on SE(3) goals at most {TABLE2_TARGET_SE3_MM:g} "
                                     f"mm and {TABLE2_TARGET_SE3_RAD:g} rad")
    se3_verdict = "" if physics else (" and on " + (" and ".join(se3_met) if se3_met
                                                    else "none of the") + " SE(3) goals")
    lines.append(f"Against the targets (on each letter a mean of at most {target_mm:g} "
                 f"mm in at most {target_it:g} iterations per waypoint{se3_target}), "
                 f"{names.get(controllers[0])} meets them on "
                 f"{len(met)} of {len(first)} letters"
                 + (f" ({', '.join(met)})" if met and len(met) < len(first) else "")
                 + se3_verdict
                 + " (a letter with a refused trial does not meet them). A "
                 "waypoint not reached and not given up stopped after the moves allowed per "
                 "waypoint (the paper's maxIter). "
                 + ("Both controllers write on the same grasps and estimates. "
                    if len(controllers) > 1 else "")
                 + (f"`write` refused {refused} of {res['trials'] * len(first)} letter "
                    "trials: after its regrasps the estimate had not converged, or the data "
                    "contradicted the model (status model_mismatch); such a trial writes "
                    "nothing, and its letter's figures are over the trials written."
                    if refused else "`write` wrote every letter trial."))
    statuses = [v["estimate_statuses"] for v in first.values() if "estimate_statuses" in v]
    if statuses:
        n = {k: sum(st[k] for st in statuses) for k in statuses[0]}
        grasp = sum(v.get("grasp_error_trials", 0) for v in first.values())
        lines[-1] += (f" The estimates the letter trials ended on: {n['converged']} "
                      f"converged, {n['not_converged']} not converged, "
                      f"{n['model_mismatch']} model mismatch"
                      + (f"; {grasp} trials found no grasp that held" if grasp else "") + ".")
    if noise.get("require_converged") is False:
        lines[-1] += (" Run with `--force`: `write` wrote on estimates that had not "
                      "converged, to measure the steering there.")
    lines.append("")
    if "oracle_note" in se3:
        st = se3.get("estimate_statuses", {})
        lines.append("SE(3) here: the reachable goals are the true POM after a random move "
                     "of a copy of the world, driven by its own physics; the estimates they "
                     f"start from: {st.get('converged', 0)} converged, "
                     f"{st.get('not_converged', 0)} not converged, "
                     f"{st.get('model_mismatch', 0)} model mismatch. No best-possible "
                     "search is reported: it would search with the paper's motion model, "
                     "which is not what moves this world.")
        lines.append("")
    oracle = [o for o in se3.get("oracle_paper", []) if o["controller_weight"]]
    if oracle:
        o = oracle[0]
        lines.append(f"The best any controller could do on the paper-style goals (scipy's "
                     f"Nelder-Mead on the true hand, without noise, at the controller's "
                     f"weighting of {o['rot_weight_m_per_rad']:g} m/rad): "
                     f"{_g(o['mean_error_mm'], 2)} mm and {_g(o['mean_error_rad'], 3)} rad "
                     "on average.")
        check = se3.get("oracle_reachable")
        if check:
            lines.append(f"On the reachable goals the same search ends "
                         f"{check['mean_error_mm']:.4f} mm from them on average (its check).")
        lines.append("")
    world = (_sim_physics(noise["sim_noise"], noise.get("physics")) if physics else
             _sim_model(noise["sim_noise"], noise["mismatch"]))
    lines.append(f"{res['trials']} trials per letter (seeds from {res['seed']}) and "
                 f"{res['se3_trials']} SE(3) goals, on the Model O holding the object "
                 f"{noise['object']}. Letters {noise['height_m'] * 1e3:g} mm high, a fresh "
                 "grasp and online "
                 f"estimate ({noise['particles']:,} particles, then "
                 f"{noise['tracking_particles']} for tracking) per trial; a waypoint is reached "
                 f"within {noise['tol_m'] * 1e3:g} mm of the fused POM; errors are true "
                 f"errors, and a waypoint given up counts at its distance. Simulation: {world}.")
    lines += ["", f"From {_provenance(doc)}."]
    if physics:
        lines[:0] = ["In the MuJoCo physics world, where the controller steers by the "
                     "estimate and the observed tag alone, as on hardware, and `write` "
                     "refuses to start on an estimate that has not converged:", ""]
    return "\n".join(lines)


def render_speed(filt: dict, control: dict, table2: dict) -> str:
    rows = {r["bench"]: r for r in filt["result"]["rows"] if "median_ms" in r}
    names = {"filter_step": "one filter iteration, at iteration 4 (tempered)",
             "filter_step_first": "the first iteration, from the prior (tempered)",
             "filter_step_1stage": "the paper's one-stage step, same state as iteration 4",
             "track_step": "one tracking step"}
    lines = ["| what | particles | wall ms: median (p10-p90) | CPU ms, median | target ms | "
             "the same one particle at a time (extrapolated) |", "|---|---|---|---|---|---|"]
    for key, label in names.items():
        r = rows[key]
        target = f"{r['target_ms']:g}" if "target_ms" in r else "-"
        lines.append(f"| {label} | {r['particles']:,} | {r['median_ms']:.2f} "
                     f"({r['p10_ms']:.2f}-{r['p90_ms']:.2f}) | {r['cpu_ms_median']:.2f} | "
                     f"{target} | {r['naive_ms'] / 1e3:,.1f} s |")
    c = control["result"]
    w = table2["result"]["compute_per_iteration"]["dls"]
    lines.append(f"| one controller move (damped least squares, checked on the model) and "
                 f"the tracker's update | 100 | {c['iteration_write_dls']['median_ms']:.2f} | "
                 f"- | {c['target_ms']:g} | - |")
    lines.append(f"| the same inside the whole write loop of Table 2, over its "
                 f"{w['iterations']:,} moves | 100 | {w['median_ms']:.2f} (p95 "
                 f"{w['p95_ms']:.2f}) | - | {c['target_ms']:g} | - |")
    load = [d.get("load_average_1min_at_start") for d in (filt, control, table2)]
    lines += ["", "Wall-clock timings on a machine with "
              f"{filt['cpus']} CPUs shared with other jobs, whose load average was "
              + ", ".join("-" if x is None else f"{x:.1f}" for x in load)
              + " when these three runs started: on a loaded machine they are upper bounds, "
              "and they move from run to run by more than most code changes. CPU time sums "
              "the process's threads. \"One particle at a time\" is the same algorithm with "
              "scipy's SLSQP for Gamma and the likelihood in plain Python, timed on a "
              "subsample.",
              "", f"From {_provenance(filt)}, {_provenance(control)} and "
              f"{_provenance(table2)}."]
    return "\n".join(lines)


def render_coverage(model: dict, physics: dict) -> str:
    """The honest-uncertainty table: per world, the statuses, the fraction of joints
    whose error lies within 2 reported std, the reported std over the error's spread,
    and the accuracy of the runs that report converged."""
    lines = ["| world | runs | converged / not / mismatch | joints within 2 std | "
             "std / error spread | max joint error, converged runs: median / p90 / max | "
             "iterations, converged runs: median | max joint error, all runs: median |",
             "|---|---|---|---|---|---|---|---|"]
    for name, doc in (("model (a lab's errors)", model), ("physics (MuJoCo)", physics)):
        for s in doc["result"]["summary"].values():
            st = s["statuses"]
            e, it, a = s["max_error_converged"], s["iterations_converged"], s["max_error_all"]
            lines.append(
                f"| {name} | {s['runs']} | {st['converged']} / {st['not_converged']} / "
                f"{st['model_mismatch']} | {_g(s['coverage_2std'], 2)} | "
                f"{_g(s['std_over_spread'], 2)} | "
                + ("-" if e is None else f"{_g(e['median'])} / {_g(e['p90'])} / {_g(e['max'])}")
                + f" | {'-' if it is None else _g(it['median'], 1)} | "
                f"{'-' if a is None else _g(a['median'])} |")
    lines += ["", "Targets: at least 0.90 of the joints within 2 reported std in every "
              "world, with the reported std at most 3 times the error's spread (RMS).",
              "", f"From {_provenance(model)}; {_provenance(physics)}."]
    return "\n".join(lines)


BOUND_ROWS = {"contacts-3mm": "3 mm (the model world's default)",
              "contacts-1mm": "1 mm (contacts calibrated)"}


def render_bound(doc: dict) -> str:
    """What the data can fix: per contact error and iteration, the medians of the
    largest joint std of the whole-history fit from the truth with the hand's
    parameters marginalised and with the hand as described, and of the estimator's
    own largest error (benchmarks/hand_parameter_bound.py)."""
    r = doc["result"]
    at = r["args"]["at"].split(",")
    lines = ["| contact points off by | " + " | ".join(f"after {k}" for k in at) + " |",
             "|---|" + "---|" * len(at)]
    def fmt(x: float | None) -> str:
        return "-" if x is None else _g(x)

    for row, s in r["summary"].items():
        cells = [f"{fmt(s[k]['bound_with_parameters_max_std_median'])} / "
                 f"{fmt(s[k]['bound_as_described_max_std_median'])} / "
                 f"{fmt(s[k]['estimate_max_abs_error_median'])} ({s[k]['runs']})" for k in at]
        lines.append(f"| {BOUND_ROWS.get(row, row)} | " + " | ".join(cells) + " |")
    a = r["args"]
    lines += ["", "Each cell: the median over the runs that reached that iteration (their "
              "number in brackets) of the largest joint std, rad, with the hand's parameters "
              "marginalised / with the hand as described, and of the estimator's own largest "
              f"joint error. Model world with a lab's calibration errors, {a['per_object']} "
              "seeds per object (both hands, every object), active twiddles; convergence is "
              "judged on the std with the hand's parameters, so a run ends when that is below "
              "0.01 rad, on a model mismatch, or after "
              f"{a['steps']} iterations; the fits start from the true joints.", "",
              f"From {_provenance(doc)}."]
    return "\n".join(lines)


BLOCKS: dict[str, tuple[tuple[str, ...], Callable[..., str]]] = {
    "hand-bound": (("hand_parameter_bound.json",), render_bound),
    "coverage": (("std_coverage_model.json", "std_coverage_physics.json"), render_coverage),
    "sample-logs": (("sample_logs.json",), render_sample_logs),
    "table1": (("table1.json",), render_table1),
    "table2": (("table2.json",), render_table2),
    "table1-physics": (("table1_physics.json",), render_table1),
    "table2-physics": (("table2_physics.json",), render_table2),
    "speed": (("bench_filter.json", "bench_control.json", "table2.json"), render_speed),
}


OPTIONAL: dict[str, str] = {"table1-physics": "table1", "table2-physics": "table2"}
"""Blocks added when their documents exist: name -> the block they follow."""


# --------------------------------------------------------------------------- README


def block_names(text: str) -> list[str]:
    """The names of the blocks text holds, in order."""
    return re.findall(r"<!-- BEGIN ([\w-]+) -->", text)


def add_optional_blocks(text: str) -> str:
    """text with the empty markers of each optional block it does not hold but whose
    result documents exist, right after the block it follows (when text holds that)."""
    names = block_names(text)
    for name, after in OPTIONAL.items():
        end = f"<!-- END {after} -->\n"
        if name in names or after not in names or end not in text or not all(
                (RESULTS / f).is_file() for f in BLOCKS[name][0]):
            continue
        text = text.replace(end, f"{end}\n<!-- BEGIN {name} -->\n<!-- END {name} -->\n", 1)
    return text


def render(text: str) -> str:
    """text with every block it holds rendered from its result document (and the
    optional blocks whose documents exist added: :func:`add_optional_blocks`)."""
    text = add_optional_blocks(text)
    for name in block_names(text):
        if name not in BLOCKS:
            raise RenderError(f"README.md: block {name!r}: expected one of "
                              f"{', '.join(BLOCKS)}, found no renderer")
        pattern = re.compile(rf"(<!-- BEGIN {name} -->\n).*?(<!-- END {name} -->)", re.S)
        if not pattern.search(text):
            raise RenderError(f"README.md: block {name!r}: expected '<!-- END {name} -->' "
                              "on a line of its own after its BEGIN marker, found none")
        files, fn = BLOCKS[name]
        body = fn(*(_load(f) for f in files))
        text = pattern.sub(lambda m, body=body: m.group(1) + body + "\n" + m.group(2), text,
                           count=1)
    return text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true",
                    help="do not write; exit 1 with a diff when README.md differs")
    a = ap.parse_args()
    old = README.read_text(encoding="utf-8")
    try:
        new = render(old)
    except RenderError as exc:
        sys.exit(f"render_readme: error: {exc}")
    if a.check:
        if new != old:
            sys.stdout.writelines(difflib.unified_diff(
                old.splitlines(keepends=True), new.splitlines(keepends=True),
                "README.md", "README.md (rendered from benchmarks/results)"))
            sys.exit(1)
        print(f"README.md: {len(block_names(old))} blocks agree with benchmarks/results")
        return
    if new != old:
        README.write_text(new, encoding="utf-8")
    print(f"README.md: {len(block_names(new))} blocks rendered")


if __name__ == "__main__":
    main()
