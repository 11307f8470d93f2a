"""``handcli write``: move the POM through letter or text waypoints (Algorithm 3, Sec. 6.2).

``handcli write R --sim --hand model_o`` estimates the grasp first (Algorithm 2,
active twiddles), downsamples to a 100-particle tracker, lays the waypoints in a
plane through the current POM (normal to the hand's z axis) and runs the Jacobian
controller to each in turn, never commanding a finger motor outside the safe window.
Live: ``--port PORT --camera CAM`` (each may be ``virtual``) with the rest from the
setup file, as ``handcli twiddle``.

A waypoint is reached when the POM estimate the controller steers by (the fused POM)
is within ``--tol`` of it. When the backend knows the truth (``--sim``, the virtual
bus) the distance to the TRUE POM stands beside it, and the waypoints whose true error
exceeds the tolerance are flagged; on hardware only the perceived error is known
(``error_source`` says which ``error_mm`` is). ``-o FILE`` is the old spelling of
``--log FILE`` (one more version, with a note on stderr).

Exit codes: 0 done (unreachable waypoints are reported, not an error), 2 bad input,
4 device fault, 130 interrupted (motion stopped, the log closed).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import typer

from handcli.cli import live_options, view_options
from handcli.cli.common import (
    check_distinct_paths,
    check_late_amplitude,
    check_output_path,
    cli_errors,
    config_option,
    err_console,
    late_amplitude_option,
    note_first_compile,
    print_json,
    recording_path,
    sigint_as_keyboard_interrupt,
    world_option,
)
from handcli.cli.estimate_check import check_saved_estimate
from handcli.cli.recording import (
    announce_recording,
    deprecated_output_option,
    log_from_deprecated_output,
    log_option,
)
from handcli.control.placement import DEFAULT_MARGIN
from handcli.control.plot import plot_writing
from handcli.description import load_hand
from handcli.devices.setup import Setup, resolve_setup
from handcli.errors import InputError
from handcli.estimation.session import load_estimate
from handcli.files import PLOT_SUFFIXES
from handcli.logs.writer import LogWriter
from handcli.run.config import Config, config_metadata, load_config
from handcli.run.live import live_log_writer, open_live
from handcli.run.online import twiddle_metadata
from handcli.run.view import with_view
from handcli.run.worlds import make_world
from handcli.run.write import (
    REGRASP_SEED,
    Grasp,
    WriteResult,
    choose_grasp,
    start_session,
    text_path,
    write_path,
)

_CONTROLLERS = ("dls", "transpose")


WRITE_FLAGS = {"control.controller": "--controller", "control.max_iter": "--max-iter",
               "control.tol": "--tol", "writing.spacing": "--spacing",
               "writing.height": "--height", "writing.window": "--window",
               "writing.font": "--font", "writing.place": "--place",
               "writing.max_regrasps": "--regrasps",
               "twiddle.late_amplitude": "--late-amplitude", "particles": "--particles",
               "world.object": "--object", "world.kind": "--world"}
"""The configuration path each option of ``write`` sets (errors name the option)."""


def _progress(quiet: bool, n: int):  # -> Callable[[WaypointOutcome], None]
    """Progress on stderr: which waypoint is done, in how many moves (the errors and
    the verdicts are the result, on stdout)."""
    console = err_console()

    def show(o) -> None:
        if not quiet:
            console.print(f"writing: waypoint {o.index + 1}/{n} done "
                          f"({o.result.iterations} moves)")

    return show


def _verdict(r) -> str:
    return "reached" if r.reached else ("unreachable" if not r.reachable else "not reached")


def honest_summary(result, tol_m: float) -> dict:
    """What ``reached`` means and where the truth disagrees, for the output.

    A waypoint is reached when the POM estimate the controller steers by (the fused
    POM: the last perception fused with the model's prediction) is within ``tol_m``
    of it. Where a ground truth exists (a simulated world), the true error stands
    beside it and the waypoints whose true error exceeds the tolerance are listed
    (numbered from 1, as on stderr). Returns the keys added to the summary."""
    has_truth = any(o.true_error_m is not None for o in result.outcomes)
    over = [o.index + 1 for o in result.outcomes
            if o.true_error_m is not None and o.true_error_m > tol_m]
    steered = [o.perceived_error_m for o in result.outcomes]
    return {"tol_mm": tol_m * 1e3, "reached_on": "the fused POM the controller steers by",
            "steered_mean_error_mm": float(np.mean(steered)) * 1e3 if steered else None,
            "true_error_over_tol": over if has_truth else None,
            "true_error_over_tol_reached": [k for k in over
                                            if result.outcomes[k - 1].result.reached]}


def _print_table(result, summary: dict) -> None:
    truth = summary["error_source"] == "true"
    tol = summary["tol_mm"]
    print(f"{'#':>3} {'stroke':>6} {'pen':>4} {'steered mm':>10}"
          + (f" {'true mm':>8}" if truth else "") + f" {'moves':>5}  result")
    for o in result.outcomes:
        r = o.result
        flag = ""
        if truth and o.true_error_m is not None and o.true_error_m * 1e3 > tol:
            flag = f"  true error > {tol:.3g} mm"
        tail = f"  ({r.reason})" if r.reason and not r.reached else ""
        print(f"{o.index + 1:>3} {o.stroke + 1:>6} {'up' if o.pen_up else '':>4} "
              f"{o.perceived_error_m * 1e3:>10.3f}"
              + (f" {o.true_error_m * 1e3:>8.3f}" if truth and o.true_error_m is not None
                 else "") + f" {r.iterations:>5}  {_verdict(r)}{tail}{flag}")
    n, reached = summary["waypoints"], summary["reached"]
    print(f"{summary['text']!r}: {reached}/{n} waypoints reached ({summary['unreachable']} "
          f"unreachable): within {tol:.3g} mm on the fused POM the controller steers by "
          f"(steered error mean {summary['steered_mean_error_mm']:.3f} mm); "
          f"{summary['mean_iterations']:.2f} moves per waypoint")
    if truth:
        over = summary["true_error_over_tol"]
        print(f"truth (simulated world): error mean {summary['mean_error_mm']:.3f} mm, "
              f"max {summary['max_error_mm']:.3f} mm; {len(over)}/{n} waypoints off by "
              f"more than {tol:.3g} mm" + (f" (#{', #'.join(map(str, over))})" if over
                                           else ""))
    else:
        print("no ground truth here: the errors are the perceived POM's")
    if summary["compute_ms_per_iteration_median"] is not None:
        print(f"compute per move (Jacobian + step + tracking), median "
              f"{summary['compute_ms_per_iteration_median']:.2f} ms")


@cli_errors
def write(
    text: str = typer.Argument(..., help="What to write: I, J or R (the paper's Fig. 10 "
                               "letters) or any text (Hershey single-stroke font)."),
    hand_name: str = typer.Option(None, "--hand", help="Hand description: model_o, t42 or "
                                  "a YAML path (default model_o, or the setup's)."),
    sim: bool = typer.Option(False, "--sim", help="Run on the built-in simulator (the "
                             "default when no --port/--camera is given)."),
    port: str = live_options.PORT,
    camera: str = live_options.CAMERA,
    setup: Path = live_options.SETUP,
    calibration: Path = live_options.CALIBRATION,
    baud: int = live_options.BAUD,
    intrinsics: str = live_options.INTRINSICS,
    extrinsics: Path = live_options.EXTRINSICS,
    pom_tag_id: int = live_options.POM_TAG_ID,
    pom_tag_size: float = live_options.POM_TAG_SIZE,
    palm_tag_id: int = live_options.PALM_TAG_ID,
    palm_tag_size: float = live_options.PALM_TAG_SIZE,
    safe_state: str = live_options.SAFE_STATE,
    estimate_path: Path = typer.Option(None, "--estimate", help="Live: an estimate of THIS "
                                       "grasp (handcli estimate -o); default: estimate "
                                       "first. Not with --sim (each run is a new world). "
                                       "Refused unless it converged and the motors are "
                                       "where it ended (within 3 std)."),
    force: bool = typer.Option(False, "--force", help="With --estimate: write from it even "
                               "when the check refuses it (recorded in the log)."),
    controller: str = typer.Option(None, "--controller", help="dls (damped least squares, "
                                   "the default) or transpose (the paper's J^T step)."),
    max_iter: int = typer.Option(None, "--max-iter", help="Moves per waypoint at most "
                                 "(default 10, the paper's)."),
    spacing: float = typer.Option(None, "--spacing", help="Distance between waypoints, m "
                                  "(default 0.006, the paper's; 12 mm on the long edge of "
                                  "the J)."),
    height: float = typer.Option(None, "--height", help="Letter (cap) height, m (default "
                                 "0.012). The Model O's in-plane workspace is small: 12 mm "
                                 "fits most grasps with --window 1; the paper's 18 mm often "
                                 "does not."),
    window: float = typer.Option(None, "--window", help="Safe motor window: half-width "
                                 "around each finger motor's position at the start of "
                                 "writing, rad (default 1.0; live: also cut to the "
                                 "calibrated range)."),
    tol: float | None = typer.Option(None, "--tol", help="A waypoint is reached when the "
                                     "fused POM is this close, m (default 0.3 mm: one "
                                     "step's perception in the simulator is ~0.27 mm off, "
                                     "the fused POM ~0.17 mm)."),
    font: str = typer.Option(None, "--font", help="Hershey font for text: futural (the "
                             "default), futuram, timesr, scripts, ... (the 32 of the "
                             "hershey-fonts package)."),
    place: str = typer.Option(None, "--place", help="auto (the default): shift the text in "
                              "its plane (up to 6 mm each way) to where the model predicts "
                              "the hand can reach it; centre: centred on the POM."),
    regrasps: int = typer.Option(None, "--regrasps", help="--sim: when the model predicts "
                                 "the text does not fit the grasp, take a fresh grasp (a "
                                 "world of another seed) and estimate again, at most this "
                                 "many times (default 0)."),
    object_name: str = typer.Option(None, "--object", help="Object preset (default C / "
                                    "MC: the tag 50 / 40 mm above the grasp)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the simulated world and filter."),
    late_amplitude: float = late_amplitude_option(),
    particles: int = typer.Option(None, "--particles", hidden=True,
                                  help="Estimation particles (default 10000 / 1000)."),
    log_out: Path = log_option("Record the run (estimation and writing) to this MCAP "
                               "log (default: a temporary file, deleted)."),
    output: Path = deprecated_output_option("write"),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace existing files."),
    plot: Path = typer.Option(None, "--plot", help="Draw waypoints vs the POM's path "
                              "(true in simulation, perceived live) and the error per "
                              "waypoint to this PNG."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout: "
                                  "text, waypoints, reached, mean_error_mm, max_error_mm, "
                                  "mean_iterations, ..."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress lines on stderr."),
    world: str = world_option(),
    config_file: Path = config_option(),
    view: bool = view_options.VIEW,
    view_port: int = view_options.VIEW_PORT,
    view_wait: bool = view_options.VIEW_WAIT,
) -> None:
    """Write TEXT with the POM: Jacobian control through letter waypoints (Algorithm 3).

    Writes: stdout, the table of waypoints (reached or not on the fused POM the
    controller steers by, and the true error beside it in a simulated world);
    --log FILE, the MCAP recording; --plot FILE, the figure. stderr: progress.
    """


    cfg = load_config(config_file, {
        "control.controller": controller, "control.max_iter": max_iter, "control.tol": tol,
        "writing.spacing": spacing, "writing.height": height, "writing.window": window,
        "writing.font": font, "writing.place": place, "writing.max_regrasps": regrasps,
        "twiddle.late_amplitude": late_amplitude, "particles": particles,
        "world.object": object_name, "world.kind": world}, WRITE_FLAGS)
    check_late_amplitude(late_amplitude)
    if seed < 0:
        raise InputError(f"--seed: expected an integer >= 0, found {seed}")
    log_name = "-o" if output is not None else "--log"
    output, deprecation = log_from_deprecated_output("write", output, log_out)
    check_distinct_paths({"--estimate": estimate_path, "--config": config_file},
                         {log_name: output, "--plot": plot})
    check_output_path(output, log_name, overwrite)
    check_output_path(plot, "--plot", overwrite, PLOT_SUFFIXES)
    live = port is not None or camera is not None
    if live and sim:
        raise InputError("--sim cannot be combined with --port/--camera (live hardware)")
    live_setup = None
    if not sim:

        live_setup = resolve_setup(
            setup, hand=hand_name, port=port, baud=baud, camera=camera,
            intrinsics=intrinsics, calibration=calibration, extrinsics=extrinsics,
            pom_tag_id=pom_tag_id, pom_tag_size=pom_tag_size, palm_tag_id=palm_tag_id,
            palm_tag_size=palm_tag_size, safe_state=safe_state)
        live = live_setup.port is not None or live_setup.camera is not None
    if not live and estimate_path is not None:
        raise InputError("--estimate: a saved estimate describes the grasp it was made on, "
                         "and --sim builds a new simulated grasp each run; drop --estimate "
                         "(write estimates first) or use it with --port/--camera")
    if force and estimate_path is None:
        raise InputError("--force: only with --estimate (it overrides the estimate's check)")
    if live and cfg.writing.max_regrasps:
        raise InputError("--regrasps: regrasping needs a new grasp, which only the "
                         "simulator can make by itself (use --sim)")
    note_first_compile(quiet)
    path2d = text_path(text, cfg.writing)
    opts = dict(text=text, cfg=cfg, seed=seed, output=output, overwrite=overwrite,
                quiet=quiet, path2d=path2d,
                shown=view_options.shown(view, view_port, view_wait))
    # said once the world or the hardware is up, so that a bad option fails in one line
    opts["announce"] = lambda: announce_recording(output, quiet, deprecation)
    if live:
        summary, result = _run_live(live_setup, estimate_path, force, **opts)
    else:
        if not sim:
            print("handcli: no --port/--camera given: running on the simulator (--sim)",
                  file=sys.stderr, flush=True)
        summary, result = _run_sim(hand_name or "model_o", **opts)
    if plot is not None:
        _plot(plot, result, summary)
        summary["plot"] = str(plot)
    resets = summary.get("pom_filter_resets") or 0
    if resets >= 2:
        print(f"handcli: warning: the camera contradicted the model's prediction of {resets} "
              "moves; the joint estimate may be wrong (re-estimate if the errors are "
              "large)", file=sys.stderr, flush=True)
    if json_out:
        print_json(summary)
    else:
        _print_table(result, summary)
        if output is not None:
            print(f"log: {output}")
        if plot is not None:
            print(f"plot: {plot}")


def _show_iteration(quiet: bool):  # -> Callable[[IterationRecord], None]
    console = err_console()

    def show(rec) -> None:
        if not quiet:
            console.print(f"estimate: iteration {rec.iteration:>2}, largest std "
                          f"{rec.max_std:.4f} rad")

    return show


def _warn_unconverged(res, quiet: bool = False) -> None:
    """Say how the estimate ended: not converged (a warning), or converged at an
    iteration before the last one shown (the later moves took the motors back to the
    grasp's start, so that the text is placed from there)."""
    if not res.converged:
        err_console().print(f"handcli: warning: the estimate did not converge in "
                            f"{res.iterations} iterations (largest std "
                            f"{max(res.std):.4f} rad); writing from it anyway")
    elif len(res.per_iteration) > res.iterations and not quiet:
        err_console().print(f"estimate: converged at iteration {res.iterations}; "
                            f"iterations {res.iterations + 1}-{len(res.per_iteration)} "
                            "took the motors back to the grasp's start")


def _placement_info(pl, place: str, quiet: bool) -> dict:
    """What the placement chose, for the output (and its warnings on stderr)."""
    if pl is None:
        return {"mode": place}
    console = err_console()
    n = len(pl.waypoints)
    info = {"mode": "auto", "offset_mm": (np.asarray(pl.offset_2d) * 1e3).tolist(),
            "predicted_reachable": pl.reachable, "predicted_reachable_centred":
            pl.reachable_centred, "waypoints": n, "candidates": pl.candidates}
    if not quiet:
        console.print(f"placing: offset ({pl.offset_2d[0] * 1e3:+.0f}, "
                      f"{pl.offset_2d[1] * 1e3:+.0f}) mm; the model predicts {pl.reachable}"
                      f"/{n} waypoints reachable ({pl.reachable_centred}/{n} centred)")
    info["margin_rad"] = float(pl.margin)
    if pl.reasons:
        info["unreachable_reasons"] = pl.reasons
    for line in placement_warnings(pl):
        print(f"handcli: warning: {line}", file=sys.stderr, flush=True)
    return info


def placement_warnings(pl) -> list[str]:
    """What a careful user should hear about a placement (Placement) before writing: the
    waypoints the model predicts out of reach, or, when every one is predicted reached,
    a path that comes closer to a joint limit than the placement's margin (there the
    real hand can move very differently from its description: measured in simulation,
    a J placed at 0.079 rad went 30-50 mm off its path)."""

    n = len(pl.waypoints)
    if pl.reasons:
        return [f"from this grasp the model predicts {len(pl.reasons)} of {n} waypoints out "
                f"of reach ({pl.reasons[0]}); a smaller --height, a wider --window or a "
                "grasp with more room may fit"]
    if pl.margin < DEFAULT_MARGIN:
        return [f"the model predicts every waypoint reached, but its path comes within "
                f"{pl.margin:.3f} rad of a joint limit (less than {DEFAULT_MARGIN} rad); "
                "near a limit the hand can move very differently from its description, "
                "so a grasp with more room is safer"]
    return []


def _finish(result, est_info: dict, extra: dict, tol_m: float) -> dict:
    s = result.summary()
    s["estimate"] = est_info
    s.update(honest_summary(result, tol_m))
    for o, d in zip(result.outcomes, s["per_waypoint"], strict=True):
        d["number"] = o.index + 1
        d["true_error_over_tol"] = (None if o.true_error_m is None
                                    else bool(o.true_error_m > tol_m))
    s.update(extra)
    return s


def _meta(text: str, cfg: Config, seed: int) -> dict[str, str]:
    return {"command": "write", "text": text, "controller": cfg.control.controller,
            "window_rad": repr(cfg.writing.window), "seed": str(seed),
            **twiddle_metadata(cfg.twiddle), **config_metadata(cfg)}


def _run_sim(hand_name: str, *, text: str, cfg: Config, seed: int, output: Path | None,
             overwrite: bool, quiet: bool, path2d,
             shown: view_options.Shown = view_options.NOT_SHOWN,
             announce: Callable[[], object] = lambda: None) -> tuple[dict, WriteResult]:
    """Estimate and write on the model world (regrasping on worlds of other seeds; shown
    with --view)."""
    hand = load_hand(hand_name)
    w = cfg.world
    rng = np.random.default_rng(seed)

    def worlds():
        for k in range(cfg.writing.max_regrasps + 1):
            yield make_world(hand, w, seed + REGRASP_SEED * k, window=cfg.writing.window)

    grasps = worlds()
    first = next(grasps)

    def regrasp_note(k: int, why: str) -> None:
        if not quiet:
            err_console().print(f"handcli: {why}; regrasping ({k}/{cfg.writing.max_regrasps}"
                                f", world seed {seed + REGRASP_SEED * k})")

    with shown.live_view(hand, quiet) as viewer, \
            sigint_as_keyboard_interrupt(), recording_path(output, "handcli-write-") as log_path:
        writer = with_view(LogWriter(
            log_path, hand_yaml=Path(hand.source).read_text(encoding="utf-8"),
            sim_model=first.sim_model(), metadata=_meta(text, cfg, seed),
            overwrite=overwrite), viewer)
        announce()
        try:
            grasp = choose_grasp(itertools.chain([first], grasps), cfg, rng, writer, path2d,
                                 true_pom=lambda b: (lambda: b.pom_in_hand),
                                 on_iteration=_show_iteration(quiet), on_regrasp=regrasp_note)
            _warn_unconverged(grasp.estimate, quiet)
            placement = _placement_info(grasp.placement, cfg.writing.place, quiet)
            result = write_path(grasp, text, path2d, _progress(quiet, len(path2d.points)))
        finally:
            writer.close()
    res = grasp.estimate
    est = {"converged": res.converged, "status": res.status, "iterations": res.iterations,
           "iterations_shown": len(res.per_iteration),
           "max_abs_error_rad": res.max_abs_error_rad,
           "particles": res.settings.n_particles, "regrasps": grasp.regrasps}
    return _finish(result, est, {"backend": "sim", "controller": cfg.control.controller,
                                 "placement": placement,
                                 "log": None if output is None else str(output)},
                   cfg.control.tol), result


def _run_live(setup: Setup, estimate_path: Path | None, force: bool, *, text: str,
              cfg: Config, seed: int, output: Path | None, overwrite: bool, quiet: bool,
              path2d, shown: view_options.Shown = view_options.NOT_SHOWN,
              announce: Callable[[], object] = lambda: None) -> tuple[dict, WriteResult]:
    """Estimate (or load the estimate) and write on live hardware or the virtual bus."""
    hand = load_hand(setup.hand or "model_o")
    saved = load_estimate(estimate_path, hand) if estimate_path is not None else None
    rng = np.random.default_rng(seed)
    print(f"handcli: live write on port {setup.port}, camera {setup.camera}",
          file=sys.stderr, flush=True)
    with sigint_as_keyboard_interrupt(), contextlib.ExitStack() as stack:
        viewer = stack.enter_context(shown.live_view(hand, quiet))
        run = stack.enter_context(open_live(setup, hand, seed=seed,
                                            object_name=cfg.world.object,
                                            window=cfg.writing.window))
        backend = run.backend
        world = run.world
        meta = _meta(text, cfg, seed)
        if saved is not None:
            check = check_saved_estimate(saved, hand, backend.u0, estimate_path, force)
            meta["estimate_check"] = json.dumps(check)
            if check["forced"]:
                print(f"handcli: warning: --force: writing from {estimate_path} although "
                      f"{check['refused'][0]}", file=sys.stderr, flush=True)
        announce()
        log_path = stack.enter_context(recording_path(output, "handcli-write-"))
        writer = with_view(stack.enter_context(live_log_writer(run, log_path, hand, meta,
                                                               overwrite)), viewer)
        true_pom = None if world is None else (lambda: world.pom_in_hand)
        try:
            if saved is None:
                grasp = choose_grasp(iter([backend]), cfg, rng, writer, path2d,
                                     true_pom=lambda b: true_pom,
                                     u_range=lambda b: b.u_range,
                                     on_iteration=_show_iteration(quiet))
                res = grasp.estimate
                _warn_unconverged(res, quiet)
                est = {"converged": res.converged, "status": res.status,
                       "iterations": res.iterations,
                       "max_abs_error_rad": res.max_abs_error_rad,
                       "particles": res.settings.n_particles}
            else:
                session = start_session(backend, saved.particles, cfg.filter_for(hand), rng,
                                        cfg.writing.window, writer, u_range=backend.u_range,
                                        settings=cfg.control, true_pom=true_pom,
                                        point=saved.mean, n_track=cfg.tracking.particles,
                                        hand=saved.hand_for(hand))
                placement = None if cfg.writing.place == "centre" else \
                    session.place(path2d.points)
                grasp = Grasp(backend, None, session, placement, 0)
                est = {"file": str(estimate_path)}
            placement = _placement_info(grasp.placement, cfg.writing.place, quiet)
            result = write_path(grasp, text, path2d, _progress(quiet, len(path2d.points)))
        finally:
            run.safe_stop(writer)
    return _finish(result, est, {"backend": run.backend_name,
                                 "controller": cfg.control.controller,
                                 "placement": placement,
                                 "log": None if output is None else str(output)},
                   cfg.control.tol), result


def plot_title(summary: dict) -> str:
    """The write plot's title: the text, the estimate's status (converged, not
    converged, model mismatch; or the saved estimate's file), what was reached on the
    steered POM and, with a ground truth, how many waypoints are off by more than the
    tolerance."""
    est = summary.get("estimate", {})
    status = {"converged": "estimate converged", "not_converged": "estimate NOT converged",
              "model_mismatch": "estimate: MODEL MISMATCH"}.get(
        est.get("status", ""), f"estimate from {est['file']}" if "file" in est else
        "estimate converged" if est.get("converged") else "estimate NOT converged")
    src = "true" if summary["error_source"] == "true" else "perceived"
    line = (f"{summary['text']!r} ({summary['controller']}), {status}: "
            f"{summary['reached']}/{summary['waypoints']} reached on the steered POM")
    over = summary.get("true_error_over_tol")
    if over is not None:
        line += f", {len(over)} off by more than {summary['tol_mm']:g} mm in truth"
    return line + f"; bars: the {src} error"


def _plot(png: Path, result, summary: dict) -> None:
    path = result.true_path if result.true_path is not None else result.perceived_path
    errs = np.array([o.error_m for o in result.outcomes])
    steered = np.array([o.perceived_error_m for o in result.outcomes])
    its = np.array([o.result.iterations for o in result.outcomes])
    reached = np.array([o.result.reached for o in result.outcomes], dtype=bool)
    n = len(result.outcomes)
    plot_writing(png, result.waypoints_in_hand[:n], path, errs, result.pen_up[:n], its,
                 reached, title=plot_title(summary), steered_errors_m=steered,
                 tol_m=summary["tol_mm"] * 1e-3)
