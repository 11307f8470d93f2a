"""``handcli track``: keep the configuration current with 100 particles (Sec. 4).

``handcli track LOG --hand HAND --estimate EST``: starts from the estimate's particles
and tracks the log's steps (those after the estimate's last step when the estimate
was made from this same log, else all of them), reporting the compute latency of
every step and, with ground truth, the tracking error over time.
``handcli track --sim``: estimates online on the simulator, then keeps twiddling
and tracks for ``--steps`` more moves.
"""

from __future__ import annotations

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
from handcli.errors import InputError
from handcli.estimation.filter import FilterSettings
from handcli.estimation.session import load_estimate, run_data_from_log
from handcli.estimation.tracking import REJUVENATION_STD, Tracker, model_share
from handcli.logs.reader import read_log
from handcli.logs.writer import LogWriter
from handcli.run.config import Config, config_metadata, load_config
from handcli.run.live import live_log_writer, open_live
from handcli.run.online import twiddle_metadata
from handcli.run.track import TrackRun, check_track_steps, track_online
from handcli.run.view import with_view
from handcli.run.worlds import make_world


def _print_summary(summary: dict, json_out: bool) -> None:
    if json_out:
        print_json(summary)
        return
    moves = summary.get("moves", summary["steps"])
    refused = summary.get("refused_moves", 0)
    print(f"tracked {summary['steps']} of {moves} moves"
          + (f" ({refused} refused: {summary['refusal_reasons'][0]})" if refused else "")
          + f" with {summary['particles']} particles: latency median "
          f"{summary['latency_ms_median']:.2f} ms, p95 {summary['latency_ms_p95']:.2f} ms, "
          f"max {summary['latency_ms_max']:.2f} ms")
    if summary["max_abs_error_rad_median"] is not None:
        print(f"tracking error (max over joints): median "
              f"{summary['max_abs_error_rad_median']:.4f} rad, worst "
              f"{summary['max_abs_error_rad_max']:.4f} rad; within 2 reported std on "
              f"{summary['within_2std']:.0%} of the tracked steps (std median "
              f"{summary['max_std_rad_median']:.4f} rad)")
    for name, v in summary["joints"].items():
        print(f"{name:<18} {v:>9.4f} rad")


TRACK_FLAGS = {"tracking.particles": "--particles", "twiddle.frames": "--frames",
               "twiddle.amplitude": "--amplitude",
               "twiddle.late_amplitude": "--late-amplitude", "world.object": "--object",
               "world.kind": "--world"}
"""The configuration path each option of ``track`` sets (errors name the option)."""


@cli_errors
def track(
    log_path: Path = typer.Argument(None, metavar="LOG", help="A handcli MCAP log (omit "
                                    "with --sim or --sample)."),
    sample_name: str = SAMPLE_LOG,
    hand_name: str = typer.Option(None, "--hand", help="Hand description (default: the "
                                  "log's)."),
    estimate_path: Path = typer.Option(None, "--estimate", help="An estimate file written by "
                                       "`handcli estimate -o`."),
    particles: int = typer.Option(None, "--particles", help="Tracking particles (default "
                                  "100, Sec. 4)."),
    start: int = typer.Option(None, "--start", help="First step of LOG to track (default: "
                              "after the estimate's last step if it came from this log, "
                              "else 0)."),
    frames: str = typer.Option(None, "--frames", help="all (the default) or first (see "
                               "estimate)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the filter (and the simulator)."),
    sim: bool = typer.Option(False, "--sim", help="Estimate online on the simulator, then "
                             "track further twiddles."),
    object_name: str = typer.Option(None, "--object", help="--sim: object preset."),
    steps: int = typer.Option(30, "--steps", help="--sim: twiddles to track after "
                              "convergence."),
    amplitude: float = typer.Option(None, "--amplitude", help="--sim: twiddle amplitude, "
                                    "rad (default 0.3; the first estimate's active twiddles "
                                    "may move up to twice this once the estimate is "
                                    "sharp)."),
    late_amplitude: float = late_amplitude_option(),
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
    log_out: Path = log_option("--sim/live: record the run (estimation and tracking) to "
                               "this MCAP log (default: a temporary file, deleted)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --log."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No per-step lines."),
    world: str = world_option(),
    config_file: Path = config_option(),
    view: bool = view_options.VIEW,
    view_port: int = view_options.VIEW_PORT,
    view_wait: bool = view_options.VIEW_WAIT,
) -> None:
    """Track the hand configuration with ~100 particles, reporting latency and error.

    Writes: stdout, the tracking summary (moves tracked and refused, latency, error
    and how often the reported std covers it); --log FILE, the MCAP recording of an
    online run. stderr: one line per move, refused moves flagged.
    """
    log_path = log_or_sample(log_path, sample_name)
    cfg = load_config(config_file, {
        "tracking.particles": particles, "twiddle.frames": frames,
        "twiddle.amplitude": amplitude, "twiddle.late_amplitude": late_amplitude,
        "world.object": object_name, "world.kind": world}, TRACK_FLAGS)
    if seed < 0:
        raise InputError(f"--seed: expected an integer >= 0, found {seed}")
    check_late_amplitude(late_amplitude)
    if log_path is None:
        check_track_steps(steps)
    live_setup = None
    if not sim and log_path is None:

        live_setup = resolve_setup(
            setup, hand=hand_name, port=port, baud=baud, camera=camera,
            intrinsics=intrinsics, calibration=calibration, extrinsics=extrinsics,
            pom_tag_id=pom_tag_id, pom_tag_size=pom_tag_size, palm_tag_id=palm_tag_id,
            palm_tag_size=palm_tag_size, safe_state=safe_state)
        if live_setup.port is None and live_setup.camera is None:
            live_setup = None
    elif port is not None or camera is not None:
        raise InputError("--port/--camera (live) cannot be combined with a LOG or --sim")
    check_distinct_paths({"LOG": log_path, "--estimate": estimate_path, "--config": config_file},
                         {"--log": log_out})
    check_output_path(log_out, "--log", overwrite)
    if log_out is not None and live_setup is None and not sim:
        raise InputError(f"--log {log_out}: only an online run (--sim or live hardware) "
                         "records a log; tracking LOG records nothing")
    if live_setup is None and sim == (log_path is not None):
        raise InputError("expected either a LOG (with --estimate), --sim, or --port/--camera "
                         "(or a setup file) for live hardware")
    shown = view_options.shown(view, view_port, view_wait)
    if view and live_setup is None and not sim:
        raise InputError("--view: streams an online run (--sim or live hardware); replay "
                         "a log with 'handcli view LOG'")
    note_first_compile(quiet)
    rng = np.random.default_rng(seed)
    console = err_console()
    moves: list[dict] = []    # every move tried, in order: tracked or refused

    def show(rec) -> None:
        moves.append({"move": len(moves) + 1, "refused": False, "step": rec.step})
        if not quiet:
            err = "" if rec.max_abs_error_rad is None else f"  error {rec.max_abs_error_rad:.4f}"
            console.print(f"move {len(moves):>4}  {rec.latency_ms:7.2f} ms  std "
                          f"{rec.max_std:.4f}{err}")

    def refused(k: int, reason: str) -> None:
        moves.append({"move": len(moves) + 1, "refused": True, "reason": reason})
        if not quiet:
            console.print(f"move {len(moves):>4}  REFUSED (not tracked): {reason}")

    if live_setup is not None:
        summary = _track_live(live_setup, cfg, seed, steps, log_out, overwrite, rng, show,
                              refused, shown, quiet)
    elif sim:
        summary = _track_sim(hand_name or "model_o", cfg, seed, steps, log_out, overwrite,
                             rng, show, refused, shown, quiet)
    else:
        if estimate_path is None:
            raise InputError("--estimate: expected an estimate file (handcli estimate -o)")
        summary = _track_log(log_path, hand_name, estimate_path, cfg.tracking.particles,
                             start, cfg.twiddle.frames, rng, show)
    summary["moves"] = len(moves)
    summary["refused_moves"] = sum(m["refused"] for m in moves)
    summary["per_move"] = moves
    _print_summary(summary, json_out)


def _track_log(log_path: Path, hand_name: str | None, estimate_path: Path, particles: int,
               start: int | None, frames: str, rng, show) -> dict:

    log = read_log(log_path)
    if hand_name is not None:
        hand = load_hand(hand_name)
    elif log.hand_yaml:
        hand = parse_hand(log.hand_yaml, source=f"{log_path} (hand.yaml)")
    else:
        raise InputError(f"{log_path}: the log stores no hand description; pass --hand")
    est = load_estimate(estimate_path, hand)
    hand = est.hand_for(hand)
    s = est.meta.get("settings", {})
    settings = FilterSettings(n_particles=particles, prior="box",
                              sigma_p=float(s.get("sigma_p", 0.0005)),
                              sigma_r=float(s.get("sigma_r", 0.01)))
    data = run_data_from_log(log, hand, settings.sigma_p, settings.sigma_r, frames)
    defaulted = start is None
    if start is None:
        same = Path(est.meta.get("source", "")).resolve() == Path(log_path).resolve()
        start = int(est.meta.get("steps_used", 0)) if same else 0
    if defaulted and start == len(data.steps) and start > 0:
        raise InputError(f"{estimate_path}: the estimate used all {start} steps of "
                         f"{log_path}, so none are left to track (estimate with "
                         "--max-steps N, or track another log)")
    if not 0 <= start < len(data.steps):
        raise InputError(f"--start: expected a step in 0..{len(data.steps) - 1} of "
                         f"{log_path}, found {start}")
    anchor = data.initial if start == 0 else next(
        (d.obs for d in reversed(data.steps[:start]) if d.obs is not None), data.initial)
    tracker = Tracker(hand, est.particles, anchor, settings, rng, particles,
                      point=est.mean, rejuvenation_std=REJUVENATION_STD,
                      model_std=model_share(est.std, est.particles.std(axis=0)))
    for st in data.steps[start:]:
        show(tracker.step(st))
    return tracker.summary()


def _track_sim(hand_name: str, cfg: Config, seed: int, steps: int, log_out: Path | None,
               overwrite: bool, rng: np.random.Generator, show, refused,
               shown: view_options.Shown = view_options.NOT_SHOWN, quiet: bool = False) -> dict:
    """Estimate online on the model world, then track ``steps`` twiddles (logged with
    --log, shown with --view)."""
    hand = load_hand(hand_name)
    world = make_world(hand, cfg.world, seed)
    with shown.live_view(hand, quiet) as viewer, \
            recording_path(log_out, "handcli-track-") as path, \
            sigint_as_keyboard_interrupt(), LogWriter(
                path, hand_yaml=Path(hand.source).read_text(encoding="utf-8"),
                sim_model=world.sim_model(), metadata=_meta(cfg, seed),
                overwrite=overwrite) as writer:
        announce_recording(log_out, quiet)
        run = track_online(world, cfg, rng, with_view(writer, viewer), steps, on_step=show,
                           on_refused=refused)
    _warn_unconverged(run)
    out = run.summary()
    out["log"] = None if log_out is None else str(log_out)
    return out


def _track_live(setup: Setup, cfg: Config, seed: int, steps: int, log_out: Path | None,
                overwrite: bool, rng: np.random.Generator, show, refused,
                shown: view_options.Shown = view_options.NOT_SHOWN, quiet: bool = False) -> dict:
    """Estimate online on live hardware (or virtual), then track ``steps`` twiddles;
    everything recorded to one log (and shown with --view); the motors end in the safe
    state."""
    hand = load_hand(setup.hand or "model_o")
    with shown.live_view(hand, quiet) as viewer, \
            recording_path(log_out, "handcli-track-") as path, \
            sigint_as_keyboard_interrupt(), open_live(
                setup, hand, seed=seed, object_name=cfg.world.object,
                window=cfg.twiddle.half_window()) as live:
        b = live.backend
        announce_recording(log_out, quiet)
        with live_log_writer(live, path, hand, _meta(cfg, seed), overwrite) as writer:
            try:
                run = track_online(b, cfg, rng, with_view(writer, viewer), steps,
                                   u_range=b.u_range,
                                   on_step=show, on_refused=refused)
            finally:
                live.safe_stop(writer)
    _warn_unconverged(run)
    out = run.summary()
    out["backend"] = live.backend_name
    out["log"] = None if log_out is None else str(log_out)
    return out


def _meta(cfg: Config, seed: int) -> dict[str, str]:
    return {"command": "track", "seed": str(seed), **twiddle_metadata(cfg.twiddle),
            **config_metadata(cfg)}


def _warn_unconverged(run: TrackRun) -> None:
    if not run.estimate.converged:
        err_console().print(f"handcli: the estimate did not converge in "
                            f"{run.estimate.iterations} iterations; tracked from it anyway")
