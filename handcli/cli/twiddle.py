"""``handcli twiddle``: grasp an object, make small random motor moves, record everything.

``handcli twiddle --sim --hand model_o --object C --steps 30 --amplitude 0.15 --seed 1
--log run.mcap`` runs on the built-in simulator (:mod:`handcli.sim`); with no backend
option at all it also runs on the simulator and says so on stderr. The hand and the
tag-pose source are a :class:`~handcli.run.backend.Backend`. Live hardware:
``--port PORT --camera CAM`` (each may be ``virtual``: the servo emulator and a
rendered camera on the simulated hand), with the rest from the setup file
(``handcli.yaml`` or ``--setup FILE``, docs/setup.md); same log format. ``-o FILE``
is the old spelling of ``--log FILE`` (one more version, with a note on stderr).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import typer

from handcli.cli import live_options, view_options
from handcli.cli.common import (
    check_output_path,
    cli_errors,
    config_option,
    err_console,
    print_json,
    sigint_as_keyboard_interrupt,
    world_option,
)
from handcli.cli.recording import (
    announce_recording,
    deprecated_output_option,
    log_from_deprecated_output,
    log_option,
)
from handcli.description import load_hand
from handcli.devices.calibration import load_calibration
from handcli.devices.live import LiveTiming
from handcli.devices.setup import Setup, resolve_setup
from handcli.errors import InputError
from handcli.logs.writer import LogWriter
from handcli.run.config import Config, config_metadata, load_config
from handcli.run.live import live_log_writer, open_live
from handcli.run.twiddle import record_twiddle
from handcli.run.view import with_view
from handcli.run.worlds import make_world
from handcli.sim.world import Mismatch


@cli_errors
def twiddle(
    log_out: Path = log_option("The MCAP log to record the run to (required: it is "
                               "what twiddle makes)."),
    output: Path = deprecated_output_option("twiddle"),
    sim: bool = typer.Option(False, "--sim", help="Run on the built-in simulator (the "
                             "default when no --port/--camera is given)."),
    hand_name: str = typer.Option(None, "--hand", help="Hand description: model_o, t42 "
                                  "or a YAML path (default model_o, or the setup's)."),
    object_name: str = typer.Option(None, "--object", help="Object preset: C, SC, TTP, TP, DC "
                                    "(Model O), TC, MC, LC (T42). Default C / MC."),
    steps: int = typer.Option(30, "--steps", help="Number of twiddle steps."),
    amplitude: float = typer.Option(None, "--amplitude", help="Largest move per motor and "
                                    "step, rad (uniform in [-a, a]; default 0.3); at most "
                                    "0.5."),
    window: float = typer.Option(None, "--window", help="Half-width of the safe motor window "
                                 "around the grasp's start, rad. Default 2 x amplitude."),
    seed: int = typer.Option(0, "--seed", help="Seed of the simulated world and the moves."),
    frame_rate: float = typer.Option(None, "--frame-rate", help="Camera frames per second "
                                     "(default 30)."),
    settle: float = typer.Option(None, "--settle", help="Seconds from a command to the "
                                 "settled event (default 0.3; the hand moves during the "
                                 "first 0.2 s, or all of it when shorter)."),
    dwell: float = typer.Option(None, "--dwell", help="Seconds of frames after settled "
                                "(default 0.3)."),
    tag_noise_pos: float = typer.Option(None, "--tag-noise-pos", help="Tag position noise "
                                        "per frame, m (isotropic sigma; default 0.0005)."),
    tag_noise_rot: float = typer.Option(None, "--tag-noise-rot", help="Tag rotation noise per "
                                        "frame, rad (sigma of a random rotation vector; "
                                        "default 0.01)."),
    motor_noise: float = typer.Option(None, "--motor-noise", help="Motor position noise, rad "
                                      "(the motor reaches the command plus this; default "
                                      "0.002)."),
    dropout: float = typer.Option(None, "--dropout", help="Probability that a frame misses a "
                                  "tag (default 0)."),
    no_mismatch: bool = typer.Option(False, "--no-mismatch", help="The true hand is exactly the "
                                     "hand description and the calibration exact (default: "
                                     "a lab's errors, drawn from the seed: pulleys 2 % and "
                                     "springs 10 % per finger, contacts 3 mm, motor zeros "
                                     "0.02 rad, camera 1 mm / 0.5 deg; docs/simulator.md)."),
    no_palm_tag: bool = typer.Option(False, "--no-palm-tag", help="Do not observe the palm "
                                     "tag."),
    calibration: Path = live_options.CALIBRATION,
    port: str = live_options.PORT,
    camera: str = live_options.CAMERA,
    setup: Path = live_options.SETUP,
    baud: int = live_options.BAUD,
    intrinsics: str = live_options.INTRINSICS,
    extrinsics: Path = live_options.EXTRINSICS,
    pom_tag_id: int = live_options.POM_TAG_ID,
    pom_tag_size: float = live_options.POM_TAG_SIZE,
    palm_tag_id: int = live_options.PALM_TAG_ID,
    palm_tag_size: float = live_options.PALM_TAG_SIZE,
    safe_state: str = live_options.SAFE_STATE,
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --log."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    world: str = world_option(),
    config_file: Path = config_option(),
    view: bool = view_options.VIEW,
    view_port: int = view_options.VIEW_PORT,
    view_wait: bool = view_options.VIEW_WAIT,
) -> None:
    """Twiddle a grasped object with small random motor moves and record an MCAP log.

    Writes: --log FILE, the recording (every command, frame and event); stdout: what
    was recorded (steps, frames, refused moves).
    """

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
    hand_name = hand_name or "model_o"
    cfg = load_config(config_file, {
        "twiddle.amplitude": amplitude, "twiddle.window": window, "world.object": object_name,
        "world.noise.motion_s": None if settle is None else min(0.2, settle),
        "world.noise.settle_s": settle, "world.noise.dwell_s": dwell,
        "world.noise.frame_rate": frame_rate, "world.noise.tag_pos_sigma": tag_noise_pos,
        "world.noise.tag_rot_sigma": tag_noise_rot, "world.noise.motor_sigma": motor_noise,
        "world.noise.dropout": dropout,
        "world.mismatch": Mismatch.none() if no_mismatch else None, "world.kind": world},
        TWIDDLE_FLAGS)
    amplitude = cfg.twiddle.amplitude
    if not 0 < steps <= 10_000:
        raise InputError(f"--steps: expected a number of steps in 1..10000, found {steps}")
    if not (0.0 < amplitude <= 0.5):
        raise InputError(f"--amplitude: expected a move in (0, 0.5] rad, found {amplitude}")
    output, deprecation = log_from_deprecated_output("twiddle", output, log_out)
    if output is None:
        raise InputError("--log: expected the MCAP file to record the run to "
                         "(e.g. --log run.mcap), found none")
    check_output_path(output, "--log" if log_out is not None else "-o", overwrite)
    shown = view_options.shown(view, view_port, view_wait)
    def announce() -> None:  # once the world or the hardware is up: no error after it
        announce_recording(output, deprecation=deprecation)

    if live:
        _run_live(live_setup, output, cfg, steps, seed, overwrite, json_out, shown, announce)
        return
    if not sim:
        print("handcli: no --port/--camera given: running on the simulator (--sim)",
              file=sys.stderr, flush=True)
    _run_sim(output, hand_name, cfg, steps, seed, no_palm_tag, calibration, overwrite,
             json_out, shown, announce)


TWIDDLE_FLAGS = {"twiddle.amplitude": "--amplitude", "twiddle.window": "--window",
                 "world.object": "--object", "world.noise.tag_pos_sigma": "--tag-noise-pos",
                 "world.noise.tag_rot_sigma": "--tag-noise-rot",
                 "world.noise.motor_sigma": "--motor-noise", "world.noise.dropout": "--dropout",
                 "world.noise.frame_rate": "--frame-rate", "world.noise.settle_s": "--settle",
                 "world.noise.dwell_s": "--dwell", "world.noise.motion_s": "--settle",
                 "world.kind": "--world"}
"""The configuration path each option of ``twiddle`` sets (errors name the option)."""


def _run_sim(output: Path, hand_name: str, cfg: Config, steps: int, seed: int,
             no_palm_tag: bool, calibration: Path | None, overwrite: bool,
             json_out: bool, shown: view_options.Shown = view_options.NOT_SHOWN,
             announce: Callable[[], None] = lambda: None) -> None:
    """Twiddle the model world and record the log (and show it with --view)."""
    hand = load_hand(hand_name)
    amplitude = cfg.twiddle.amplitude
    win = cfg.twiddle.half_window()
    cal_text, u_range = None, None
    if calibration is not None:

        cal = load_calibration(calibration)
        missing = [m for m in hand.finger_motor if m not in cal.motors]
        if missing:
            raise InputError(f"--calibration {calibration}: no calibration for motor "
                             f"{missing[0]!r} of hand {hand.name}")
        u_range = np.array([[cal.motors[m].min_rad, cal.motors[m].max_rad]
                            for m in hand.finger_motor])
        cal_text = calibration.read_text(encoding="utf-8")
    if seed < 0:
        raise InputError(f"--seed: expected an integer >= 0, found {seed}")
    world = make_world(hand, cfg.world, seed, window=win, palm_tag=not no_palm_tag)
    if u_range is not None and (np.any(world.u0 < u_range[:, 0]) or
                                np.any(world.u0 > u_range[:, 1])):
        raise InputError(f"--calibration {calibration}: the grasp's motor positions "
                         f"{np.round(world.u0, 3).tolist()} rad are outside its safe range")
    rng = np.random.default_rng([seed, 1])
    hand_yaml = Path(hand.source).read_text(encoding="utf-8") if hand.source else ""
    meta = {"object": world.object.name, "seed": str(seed), "steps": str(steps),
            "amplitude_rad": repr(amplitude), "window_rad": repr(win), "backend": "sim",
            **config_metadata(cfg)}
    tty = sys.stderr.isatty()
    progress_cb = None
    bar = None
    if tty:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

        bar = Progress("twiddle", BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                       "{task.fields[note]}", console=err_console(), transient=True)
        task = bar.add_task("twiddle", total=steps, note="")

        def progress_cb(k: int, n: int, s: object) -> None:
            bar.update(task, completed=k, note=f"refused {s.refused}")  # type: ignore[attr-defined]

    with shown.live_view(hand) as viewer, \
            sigint_as_keyboard_interrupt(), \
            LogWriter(output, hand_yaml=hand_yaml, metadata=meta, overwrite=overwrite,
                      calibration_yaml=cal_text, sim_model=world.sim_model()) as log_writer:
        announce()
        writer = with_view(log_writer, viewer)
        if bar is not None:
            with bar:
                summary = record_twiddle(world, writer, steps, amplitude, rng, window=win,
                                         u_range=u_range, progress=progress_cb)
        else:
            summary = record_twiddle(world, writer, steps, amplitude, rng, window=win,
                                     u_range=u_range)
    out = {"log": str(output), "output": str(output), "backend": "sim", "hand": hand.name,
           "object": world.object.name, "seed": seed, "amplitude_rad": amplitude,
           "window_rad": win, **summary.to_dict()}
    if json_out:
        print_json(out)
        return
    lines = [
        f"wrote {output} (simulator, hand {hand.name}, object {world.object.name}, "
        f"seed {seed})",
        f"steps:   {summary.steps_done} of {steps} (amplitude {amplitude} rad, window "
        f"+-{win:g} rad, largest excursion {summary.max_excursion_rad:.3f} rad)",
        f"frames:  {summary.pom_frames} POM tag frames ({summary.dwell_frames} after settled), "
        f"{summary.palm_frames} palm tag frames, {summary.dropped_frames} dropped",
        f"refused: {summary.refused} moves (the grasp would break)",
        f"time:    {summary.sim_duration_s:.1f} s simulated, {summary.wall_s:.2f} s wall, "
        f"{summary.messages} messages",
    ]
    if summary.stopped_early:
        lines.append(f"stopped early: {summary.stopped_early}")
    print("\n".join(lines))


def _run_live(setup: Setup, output: Path, cfg: Config, steps: int, seed: int,
              overwrite: bool, json_out: bool, shown: view_options.Shown = view_options.NOT_SHOWN,
              announce: Callable[[], None] = lambda: None) -> None:
    """Twiddle on live hardware (or the virtual bus + camera) and record the log (and
    show it with --view)."""
    noise, amplitude = cfg.world.noise, cfg.twiddle.amplitude


    if seed < 0:
        raise InputError(f"--seed: expected an integer >= 0, found {seed}")
    hand = load_hand(setup.hand or "model_o")
    win = cfg.twiddle.half_window()
    timing = LiveTiming(frame_rate=noise.frame_rate, settle_s=noise.settle_s,
                        dwell_s=noise.dwell_s)
    rng = np.random.default_rng([seed, 1])
    meta = {"seed": str(seed), "steps": str(steps), "amplitude_rad": repr(amplitude),
            "window_rad": repr(win), **config_metadata(cfg)}
    print(f"handcli: live twiddle on port {setup.port}, camera {setup.camera}"
          + (f" (setup {setup.source})" if setup.source else ""), file=sys.stderr, flush=True)
    with shown.live_view(hand) as viewer, \
            sigint_as_keyboard_interrupt(), \
            open_live(setup, hand, timing=timing, seed=seed, object_name=cfg.world.object,
                      no_mismatch=cfg.world.mismatch == Mismatch.none(), window=win) as run:
        backend = run.backend
        announce()
        with live_log_writer(run, output, hand, meta, overwrite) as log_writer:
            writer = with_view(log_writer, viewer)
            try:
                summary = record_twiddle(backend, writer, steps, amplitude, rng, window=win,
                                         u_range=backend.u_range)
            finally:
                run.safe_stop(writer)
    out = {"log": str(output), "output": str(output), "backend": run.backend_name,
           "hand": hand.name,
           "port": setup.port, "camera": setup.camera, "seed": seed,
           "amplitude_rad": amplitude, "window_rad": win, "motors": run.motors,
           "safe_stop": backend.stopped, **backend.describe(), **summary.to_dict()}
    if json_out:
        print_json(out)
        return
    lines = [
        f"wrote {output} ({run.backend_name}, hand {hand.name}, port {setup.port}, "
        f"camera {setup.camera})",
        f"steps:   {summary.steps_done} of {steps} (amplitude {amplitude} rad, window "
        f"+-{win:g} rad, largest excursion {summary.max_excursion_rad:.3f} rad)",
        f"frames:  {summary.pom_frames} POM tag frames ({summary.dwell_frames} after settled), "
        f"{summary.palm_frames} palm tag frames, {summary.dropped_frames} without the POM tag",
        f"camera:  camera_in_hand from the {backend.camera_source}"
        + (f" ({backend.registration_views} views)" if backend.camera_source == "palm tag"
           else ""),
        f"refused: {summary.refused} moves (outside the calibrated safe range)",
        f"time:    {summary.sim_duration_s:.1f} s, {summary.messages} messages",
        f"motors:  {run.describe_stop()}",
    ]
    if summary.stopped_early:
        lines.append(f"stopped early: {summary.stopped_early}")
    print("\n".join(lines))
