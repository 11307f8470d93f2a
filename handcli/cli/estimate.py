"""``handcli estimate``: Algorithm 2 on a recorded log, or online on the simulator.

Offline: ``handcli estimate LOG --hand HAND [--particles N] [--prior box|tendon]
[--seed S] [--json] [-o OUT]``. Online: ``handcli estimate --sim --hand model_o
--object C`` twiddles the simulated hand itself (random or active moves), records a
log as it goes (``--log``), and stops at convergence.

Exit codes: 0 converged, 3 the log (or --max-steps) ran out before convergence,
6 model mismatch (the std is small but the data contradict the model), 2 bad input.
"""

from __future__ import annotations

import sys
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
from handcli.cli.recording import announce_recording, log_option
from handcli.cli.samples import SAMPLE_LOG, log_or_sample
from handcli.description import load_hand, parse_hand
from handcli.devices.setup import Setup, resolve_setup
from handcli.errors import EXIT_MODEL_MISMATCH, EXIT_NOT_CONVERGED, InputError
from handcli.estimation.plot import plot_estimation
from handcli.estimation.session import EstimateResult, run_data_from_log, save_estimate
from handcli.estimation.session import estimate as estimate_run
from handcli.files import PLOT_SUFFIXES
from handcli.logs.reader import read_log
from handcli.logs.writer import LogWriter
from handcli.run.config import Config, config_metadata, load_config
from handcli.run.live import live_log_writer, open_live
from handcli.run.online import estimate_online, twiddle_metadata
from handcli.run.view import with_view
from handcli.run.worlds import make_world
from handcli.sim.world import Mismatch


def _table_printer(has_truth: bool, quiet: bool):  # -> Callable[[IterationRecord], None]
    console = err_console()
    if not quiet:
        head = (f"{'iter':>4} {'ESS':>8} {'max std':>9} {'particle std':>12} "
                f"{'stages':>6}")
        console.print(head + (f" {'max err':>9}" if has_truth else "")
                      + "   (rad; particle std: the particles' own, before refinement)")

    def show(rec) -> None:
        if quiet:
            return
        line = (f"{rec.iteration:>4} {rec.ess:>8.0f} {rec.max_std:>9.4f} "
                f"{rec.particle_max_std:>12.4f} {rec.stages:>6}")
        if has_truth and rec.max_abs_error_rad is not None:
            line += f" {rec.max_abs_error_rad:>9.4f}"
        if not rec.observed:
            line += "  (no tag: predict only)"
        if rec.note:
            line += f"  ({rec.note})"
        console.print(line)

    return show


def _print_result(result, json_out: bool) -> None:
    if json_out:
        print_json(result.to_json())
        return
    names = result.hand.joint_names
    state = {"converged": "converged", "not_converged": "NOT converged",
             "model_mismatch": "MODEL MISMATCH"}[result.status]
    print(f"{state} after {result.iterations} iterations "
          f"({result.settings.n_particles} particles, prior {result.settings.prior}, "
          f"{'refined' if result.refined else 'particle mean'}, {result.elapsed_s:.1f} s)")
    # (title, values (2F,) or None, width, sign): a column only when it has values
    error = None if result.truth is None else result.mean - result.truth
    cols = [(t, v, w, sign) for t, v, w, sign in (
        ("estimate", result.mean, 9, ""), ("std", result.std, 8, ""),
        ("filter std", result.std_filter, 10, ""), ("bound", result.crlb_std, 8, ""),
        ("truth", result.truth, 9, ""), ("error", error, 8, "+")) if v is not None]
    print(f"{'joint':<18}" + "".join(f" {t:>{w}}" for t, _, w, _ in cols) + "   (rad)")
    for j, n in enumerate(names):
        print(f"{n:<18}" + "".join(f" {v[j]:>{sign}{w}.4f}" for _, v, w, sign in cols))
    if result.max_abs_error_rad is not None:
        print(f"max |error|: {result.max_abs_error_rad:.4f} rad")
    print("std: the reported uncertainty (with the hand's uncertain parameters when they "
          "were fitted, scaled by the fit's misfit, never below the bound); filter std: "
          "the fixed-hand std that judges convergence (Sec. 6.1)")
    if result.status_reason:
        print(f"status: {result.status} ({result.status_reason})")
    for note in result.notes:
        print(f"note: {note}")


ESTIMATE_FLAGS = {"particles": "--particles", "filter.prior": "--prior",
                  "filter.resampling": "--resampling", "filter.sigma_p": "--sigma-pos",
                  "filter.sigma_r": "--sigma-rot", "twiddle.frames": "--frames",
                  "twiddle.strategy": "--twiddle", "twiddle.amplitude": "--amplitude",
                  "twiddle.late_amplitude": "--late-amplitude",
                  "twiddle.max_steps": "--max-steps", "world.object": "--object",
                  "world.kind": "--world"}
"""The configuration path each option of ``estimate`` sets (errors name the option)."""


@cli_errors
def estimate(
    log_path: Path = typer.Argument(None, metavar="LOG", help="A handcli MCAP log "
                                    "(omit with --sim or --sample)."),
    sample_name: str = SAMPLE_LOG,
    hand_name: str = typer.Option(None, "--hand", help="Hand description: model_o, t42 or "
                                  "a YAML path (default: the one stored in the log)."),
    particles: int = typer.Option(None, "--particles", help="Number of particles (default "
                                  "10000 on the Model O, 1000 on the T42)."),
    prior: str = typer.Option(None, "--prior", help="tendon (the default: uses the "
                              "calibrated motor zeros, eq. 16) or box (the paper's uniform "
                              "box)."),
    frames: str = typer.Option(None, "--frames", help="all (the default): every frame after "
                               "the hand settled, averaged on SE(3); first: one frame per "
                               "step."),
    resampling: str = typer.Option(None, "--resampling", help="systematic (the default), "
                                   "stratified, multinomial or residual."),
    sigma_p: float = typer.Option(None, "--sigma-pos", help="Tag position noise per frame "
                                  "assumed by the likelihood, m (default 0.0005)."),
    sigma_r: float = typer.Option(None, "--sigma-rot", help="Tag orientation noise per frame "
                                  "assumed by the likelihood, rad (default 0.01)."),
    no_refine: bool = typer.Option(False, "--no-refine", help="Report the particle mean and "
                                   "std instead of the least-squares refinement (that std "
                                   "carries none of the hand's uncertain parameters)."),
    refine_model: bool = typer.Option(False, "--refine-model", help="Judge convergence on "
                                      "std+hand, the std that carries the uncertainty of "
                                      "the pulley ratios and contact points (honest, but "
                                      "it rarely reaches 0.01 rad)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the filter (and, with --sim, of the "
                             "simulated world)."),
    all_steps: bool = typer.Option(False, "--all-steps", help="Keep going after convergence "
                                   "until the log ends."),
    sim: bool = typer.Option(False, "--sim", help="Online on the simulator: twiddle and "
                             "estimate (Algorithm 2)."),
    object_name: str = typer.Option(None, "--object", help="--sim: object preset (C, SC, TTP, "
                                    "TP, DC; TC, MC, LC)."),
    twiddle: str = typer.Option(None, "--twiddle", help="--sim: random (the paper) or "
                                "active (the default: the most informative of 16 candidate "
                                "moves; once "
                                "the particles agree, moves of up to twice --amplitude "
                                "when small ones would teach little, always inside the "
                                "calibrated range)."),
    amplitude: float = typer.Option(None, "--amplitude", help="--sim: largest move per motor "
                                    "and step, rad (default 0.3; active twiddles: up to "
                                    "twice this once the estimate is sharp, see "
                                    "--twiddle)."),
    late_amplitude: float = late_amplitude_option(),
    max_steps: int = typer.Option(None, "--max-steps", help="Use at most this many steps of "
                                  "the log; with --sim, give up after this many (default "
                                  "30)."),
    no_mismatch: bool = typer.Option(False, "--no-mismatch", help="--sim: the true hand is "
                                     "exactly the description and the calibration (motor "
                                     "zeros, camera-to-hand) exact."),
    log_out: Path = log_option("--sim/live: record the run to this MCAP log (default: a "
                               "temporary file, deleted)."),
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
    output: Path = typer.Option(None, "-o", "--output", help="Save the estimate (the "
                                "particles, mean and std) to this .npz file, for track and "
                                "write."),
    plot: Path = typer.Option(None, "--plot", help="Draw the joint estimates with their "
                              "spread against the truth over iterations (like the paper's "
                              "Fig. 8) to this PNG."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace existing output files."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No per-iteration table."),
    world: str = world_option(),
    config_file: Path = config_option(),
    view: bool = view_options.VIEW,
    view_port: int = view_options.VIEW_PORT,
    view_wait: bool = view_options.VIEW_WAIT,
) -> None:
    """Estimate the hand's joint angles with the particle filter (Algorithm 2).

    Writes: stdout, the estimate table; -o FILE, the estimate (.npz) for track and
    write; --log FILE, the MCAP recording of an online run; --plot FILE, the figure.
    stderr: one line per iteration.
    """
    log_path = log_or_sample(log_path, sample_name)
    check_distinct_paths({"LOG": log_path, "--config": config_file},
                         {"-o": output, "--log": log_out, "--plot": plot})
    for p, name, suffixes in ((output, "-o", None), (log_out, "--log", None),
                              (plot, "--plot", PLOT_SUFFIXES)):
        check_output_path(p, name, overwrite, suffixes)
    if seed < 0:
        raise InputError(f"--seed: expected an integer >= 0, found {seed}")
    live_setup = None
    if (port is not None or camera is not None) and (sim or log_path is not None):
        raise InputError("--port/--camera (live) cannot be combined with a LOG or --sim")
    if sim and log_path is not None:
        raise InputError("give either a LOG or --sim, not both")
    if not sim and log_path is None:

        live_setup = resolve_setup(
            setup, hand=hand_name, port=port, baud=baud, camera=camera,
            intrinsics=intrinsics, calibration=calibration, extrinsics=extrinsics,
            pom_tag_id=pom_tag_id, pom_tag_size=pom_tag_size, palm_tag_id=palm_tag_id,
            palm_tag_size=palm_tag_size, safe_state=safe_state)
        if live_setup.port is None and live_setup.camera is None:
            raise InputError("expected a LOG to estimate from, --sim to run online, or "
                             "--port/--camera (or a setup file) for live hardware")
    if amplitude is not None and not (0.0 < amplitude <= 0.5):
        raise InputError(f"--amplitude: expected a move in (0, 0.5] rad, found {amplitude}")
    check_late_amplitude(late_amplitude)
    if max_steps is not None and max_steps <= 0:
        raise InputError(f"--max-steps: expected a number > 0, found {max_steps}")
    online = sim or live_setup is not None
    shown = view_options.shown(view, view_port, view_wait)
    if view and not online:
        raise InputError("--view: streams an online run (--sim or live hardware); replay "
                         "a log with 'handcli view LOG'")
    cfg = load_config(config_file, {
        "particles": particles, "filter.prior": prior, "filter.resampling": resampling,
        "filter.sigma_p": sigma_p, "filter.sigma_r": sigma_r, "twiddle.frames": frames,
        "twiddle.strategy": twiddle, "twiddle.amplitude": amplitude,
        "twiddle.late_amplitude": late_amplitude,
        "twiddle.max_steps": max_steps if online else None,
        "estimation.refine": False if no_refine else None,
        "estimation.refine_model": True if refine_model else None,
        "world.object": object_name, "world.kind": world,
        "world.mismatch": Mismatch.none() if no_mismatch else None}, ESTIMATE_FLAGS)
    rng = np.random.default_rng(seed)
    note_first_compile(quiet)
    if not online and log_out is not None:
        raise InputError(f"--log {log_out}: only an online run (--sim or live hardware) "
                         "records a log; estimating from LOG records nothing")
    if live_setup is not None:
        result = _online_live(live_setup, cfg, seed, log_out, overwrite, quiet, rng, shown)
    elif sim:
        result = _online(hand_name or "model_o", cfg, seed, log_out, overwrite, quiet, rng,
                         shown)
    else:
        result = _offline(log_path, hand_name, cfg, all_steps, max_steps, quiet, rng)
    if output is not None:

        save_estimate(output, result)
    if plot is not None:

        plot_estimation(result, plot)
    _print_result(result, json_out)
    if result.status == "model_mismatch":
        print(f"handcli: model mismatch: the std fell below {result.settings.converge_std} "
              f"rad, but {result.status_reason}; the estimate is not trusted",
              file=sys.stderr)
        raise typer.Exit(EXIT_MODEL_MISMATCH)
    if not result.converged:
        src = ("the simulated run reached --max-steps" if sim else "the log ran out"
               if live_setup is None else "the live run reached --max-steps")
        print(f"handcli: {src} before convergence (largest filter std "
              f"{np.max(result.std_filter):.4f} rad "
              f"> {result.settings.converge_std} rad after {result.iterations} iterations)",
              file=sys.stderr)
        raise typer.Exit(EXIT_NOT_CONVERGED)


def _offline(log_path: Path, hand_name: str | None, cfg: Config, all_steps: bool,
             max_steps: int | None, quiet: bool, rng: np.random.Generator) -> EstimateResult:
    """Algorithm 2 over a recorded log."""

    log = read_log(log_path)
    if log.recovered and not quiet:
        print(f"handcli: {log_path}: {log.recovery_note}", file=sys.stderr)
    if len(log.motor_command_t) == 0:  # e.g. a run killed before its first move
        raise InputError(f"{log_path}: no motor commands recorded"
                         + (" before the file was cut off" if log.recovered else "")
                         + "; nothing to estimate from")
    if hand_name is not None:
        hand = load_hand(hand_name)
    elif log.hand_yaml:
        hand = parse_hand(log.hand_yaml, source=f"{log_path} (hand.yaml)")
    else:
        raise InputError(f"{log_path}: the log stores no hand description; pass --hand")
    if log.hand_name and log.hand_name != hand.name and not quiet:
        print(f"handcli: warning: the log was recorded with hand {log.hand_name!r}, "
              f"estimating with {hand.name!r}", file=sys.stderr)
    settings = cfg.filter_for(hand)
    data = run_data_from_log(log, hand, settings.sigma_p, settings.sigma_r, cfg.twiddle.frames)
    if max_steps is not None:
        data.steps = data.steps[:max_steps]
    has_truth = any(s.truth is not None for s in data.steps)
    result = estimate_run(hand, data, settings, rng,
                          estimation=cfg.estimation,
                          stop_at_convergence=not all_steps,
                          on_iteration=_table_printer(has_truth, quiet))
    result.source = str(log_path)
    return result


def _online(hand_name: str, cfg: Config, seed: int, log_out: Path | None, overwrite: bool,
            quiet: bool, rng: np.random.Generator,
            shown: view_options.Shown = view_options.NOT_SHOWN
            ) -> EstimateResult:
    """Algorithm 2 online on the model world, logged (and shown with --view)."""
    hand = load_hand(hand_name)
    settings = cfg.filter_for(hand)
    world = make_world(hand, cfg.world, seed)
    with shown.live_view(hand, quiet) as viewer, \
            recording_path(log_out, "handcli-estimate-") as path, \
            sigint_as_keyboard_interrupt(), LogWriter(
                path, hand_yaml=Path(hand.source).read_text(encoding="utf-8"),
                sim_model=world.sim_model(), overwrite=overwrite,
                metadata={"twiddle": cfg.twiddle.strategy, **twiddle_metadata(cfg.twiddle),
                          "seed": str(seed), **config_metadata(cfg)}) as writer:
        announce_recording(log_out, quiet)
        result = estimate_online(world, settings, rng, with_view(writer, viewer),
                                 twiddle=cfg.twiddle, estimation=cfg.estimation,
                                 on_iteration=_table_printer(True, quiet))
    result.source = str(log_out) if log_out is not None else "simulator"
    return result


def _online_live(setup: Setup, cfg: Config, seed: int, log_out: Path | None,
                 overwrite: bool, quiet: bool, rng: np.random.Generator,
                 shown: view_options.Shown = view_options.NOT_SHOWN) -> EstimateResult:
    """Algorithm 2 online on live hardware (or the virtual bus + camera), logged (and
    shown with --view)."""

    hand = load_hand(setup.hand or "model_o")
    settings = cfg.filter_for(hand)
    tw = cfg.twiddle
    print(f"handcli: live estimate on port {setup.port}, camera {setup.camera}"
          + (f" (setup {setup.source})" if setup.source else ""), file=sys.stderr, flush=True)
    with shown.live_view(hand, quiet) as viewer, \
            recording_path(log_out, "handcli-estimate-") as path, \
            sigint_as_keyboard_interrupt(), open_live(
                setup, hand, seed=seed, object_name=cfg.world.object,
                no_mismatch=cfg.world.mismatch == Mismatch.none(),
                window=tw.half_window()) as run:
        meta = {"twiddle": tw.strategy, **twiddle_metadata(tw), "seed": str(seed),
                **config_metadata(cfg)}
        announce_recording(log_out, quiet)
        with live_log_writer(run, path, hand, meta, overwrite) as writer:
            try:
                result = estimate_online(
                    run.backend, settings, rng, with_view(writer, viewer), twiddle=tw,
                    estimation=cfg.estimation,
                    u_range=run.backend.u_range,
                    on_iteration=_table_printer(run.backend.has_truth, quiet))
            finally:
                run.safe_stop(writer)
    if not quiet:
        print(f"handcli: motors {run.describe_stop()}", file=sys.stderr)
    result.source = str(log_out) if log_out is not None else f"live ({setup.port})"
    return result
