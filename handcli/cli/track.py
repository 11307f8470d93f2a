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

import typer

from handcli.cli.common import cli_errors, err_console, print_json


def _print_summary(summary: dict, json_out: bool) -> None:
    if json_out:
        print_json(summary)
        return
    print(f"tracked {summary['steps']} steps with {summary['particles']} particles: "
          f"latency median {summary['latency_ms_median']:.2f} ms, "
          f"p95 {summary['latency_ms_p95']:.2f} ms, max {summary['latency_ms_max']:.2f} ms")
    if summary["max_abs_error_rad_median"] is not None:
        print(f"tracking error (max over joints): median "
              f"{summary['max_abs_error_rad_median']:.4f} rad, worst "
              f"{summary['max_abs_error_rad_max']:.4f} rad")
    for name, v in summary["joints"].items():
        print(f"{name:<18} {v:>9.4f} rad")


@cli_errors
def track(
    log_path: Path = typer.Argument(None, metavar="[LOG]", help="A handcli MCAP log."),
    hand_name: str = typer.Option(None, "--hand", help="Hand description (default: the "
                                  "log's)."),
    estimate_path: Path = typer.Option(None, "--estimate", help="An estimate file written by "
                                       "`handcli estimate -o`."),
    particles: int = typer.Option(100, "--particles", help="Tracking particles (Sec. 4: 100)."),
    start: int = typer.Option(None, "--start", help="First step of LOG to track (default: "
                              "after the estimate's last step if it came from this log, "
                              "else 0)."),
    frames: str = typer.Option("all", "--frames", help="all or first (see estimate)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the filter (and the simulator)."),
    sim: bool = typer.Option(False, "--sim", help="Estimate online on the simulator, then "
                             "track further twiddles."),
    object_name: str = typer.Option(None, "--object", help="--sim: object preset."),
    steps: int = typer.Option(30, "--steps", help="--sim: twiddles to track after "
                              "convergence."),
    amplitude: float = typer.Option(0.3, "--amplitude", help="--sim: twiddle amplitude, rad."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No per-step lines."),
) -> None:
    """Track the hand configuration with ~100 particles, reporting latency and error."""
    import numpy as np

    from handcli.errors import InputError

    if particles < 2:
        raise InputError(f"--particles: expected an integer >= 2, found {particles}")
    if sim == (log_path is not None):
        raise InputError("expected either a LOG (with --estimate) or --sim")
    rng = np.random.default_rng(seed)
    console = err_console()

    def show(rec) -> None:
        if not quiet:
            err = "" if rec.max_abs_error_rad is None else f"  error {rec.max_abs_error_rad:.4f}"
            console.print(f"step {rec.step:>4}  {rec.latency_ms:7.2f} ms  std "
                          f"{rec.max_std:.4f}{err}")

    if sim:
        summary = _track_sim(hand_name or "model_o", object_name, particles, seed, steps,
                             amplitude, frames, rng, show)
    else:
        if estimate_path is None:
            raise InputError("--estimate: expected an estimate file (handcli estimate -o)")
        summary = _track_log(log_path, hand_name, estimate_path, particles, start, frames,
                             rng, show)
    _print_summary(summary, json_out)


def _track_log(log_path: Path, hand_name: str | None, estimate_path: Path, particles: int,
               start: int | None, frames: str, rng, show) -> dict:
    from handcli.errors import InputError
    from handcli.estimation.filter import FilterSettings
    from handcli.estimation.session import load_estimate, run_data_from_log
    from handcli.estimation.tracking import Tracker
    from handcli.logs.reader import read_log
    from handcli.model.hand import load_hand, parse_hand

    log = read_log(log_path)
    if hand_name is not None:
        hand = load_hand(hand_name)
    elif log.hand_yaml:
        hand = parse_hand(log.hand_yaml, source=f"{log_path} (hand.yaml)")
    else:
        raise InputError(f"{log_path}: the log stores no hand description; pass --hand")
    est = load_estimate(estimate_path, hand)
    s = est.meta.get("settings", {})
    settings = FilterSettings(n_particles=particles, prior="box",
                              sigma_p=float(s.get("sigma_p", 0.0005)),
                              sigma_r=float(s.get("sigma_r", 0.01)))
    data = run_data_from_log(log, hand, settings.sigma_p, settings.sigma_r, frames)
    if start is None:
        same = Path(est.meta.get("source", "")).resolve() == Path(log_path).resolve()
        start = int(est.meta.get("steps_used", 0)) if same else 0
    if not 0 <= start < len(data.steps):
        raise InputError(f"--start: expected a step in 0..{len(data.steps) - 1} of "
                         f"{log_path}, found {start}")
    anchor = data.initial if start == 0 else next(
        (d.obs for d in reversed(data.steps[:start]) if d.obs is not None), data.initial)
    tracker = Tracker(hand, est.particles, anchor, settings, rng, particles)
    for st in data.steps[start:]:
        show(tracker.step(st))
    return tracker.summary()


def _track_sim(hand_name: str, object_name: str | None, particles: int, seed: int,
               steps: int, amplitude: float, frames: str, rng, show) -> dict:
    import os
    import tempfile

    import numpy as np

    from handcli.errors import InputError
    from handcli.estimation.filter import FilterSettings
    from handcli.estimation.online import _observation, estimate_online
    from handcli.estimation.session import StepData
    from handcli.estimation.tracking import Tracker
    from handcli.logs.writer import LogWriter
    from handcli.model.hand import load_hand
    from handcli.sim.twiddle import random_twiddle
    from handcli.sim.world import SimWorld

    if steps <= 0:
        raise InputError(f"--steps: expected a number > 0, found {steps}")
    hand = load_hand(hand_name)
    n = 10_000 if hand.n_fingers == 3 else 1_000
    settings = FilterSettings(n_particles=n)
    world = SimWorld(hand, object_name, seed=seed)
    fd, tmp = tempfile.mkstemp(suffix=".mcap")
    os.close(fd)
    os.unlink(tmp)
    try:
        with LogWriter(tmp, hand_yaml=Path(hand.source).read_text(encoding="utf-8")) as wr:
            res = estimate_online(world, settings, rng, wr, amplitude=amplitude,
                                  strategy="active", frames=frames)
    finally:
        Path(tmp).unlink(missing_ok=True)
    if not res.converged:
        err_console().print(f"handcli: the estimate did not converge in {res.iterations} "
                            "iterations; tracking from it anyway")
    cam = world.camera_in_hand
    now = world.initial_frames(3).frames
    anchor_obs = _observation(now, cam, settings, frames)
    if anchor_obs is None:
        raise InputError("the simulated camera did not see the POM tag after estimation")
    tracker = Tracker(hand, res.particles, anchor_obs, settings, rng, particles)
    fi = [hand.motor_names.index(m) for m in hand.finger_motor]
    u_prev = np.asarray(now[-1].motor_position, dtype=float)[fi]
    for _ in range(steps):
        du = random_twiddle(rng, world.u0, world.u_command, amplitude)
        tl = world.step_frames(du)
        if not tl.ok:
            continue
        obs = _observation(tl.usable(), cam, settings, frames)
        u_new = np.asarray(tl.frames[-1].motor_position)[fi]
        show(tracker.step(StepData(u_new - u_prev, obs, tl.frames[-1].c_true, u_new)))
        u_prev = u_new
    return tracker.summary()
