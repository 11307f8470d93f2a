"""Bad-input corpus: every subcommand, every file argument, out-of-range options.

Each case asserts all three: the documented non-zero exit code (2 for bad input, 4 for a
missing device), exactly ONE line on stderr (``handcli: error: ...``) that names the
input (a needle: the path or the option) and no traceback anywhere in the output.
Commands run in-process with typer's CliRunner; a few run as real subprocesses.

The corpus is built from generated inputs in a temporary folder (``corpus`` fixture):
missing path, directory, empty file, random bytes, truncated file, an MCAP written by
another tool (other topics, JSON encoding), YAML syntax errors, wrong types,
out-of-range values, unknown names. ``CASES`` is the whole list;
tests/test_reliability_report.py counts it for docs/reliability.md.
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.description import shipped_hands_dir

runner = CliRunner()


@dataclass(frozen=True)
class Case:
    """One bad input. ``argv`` items of the form ``{kind}`` are corpus file names."""

    id: str
    argv: tuple[str, ...]
    needle: str          # must appear in the one stderr line ({kind} allowed)
    code: int = 2
    group: str = ""      # what the case exercises (for the report counts)
    progress: bool = False  # progress lines (one per image) may precede the error line


# --- the generated inputs -----------------------------------------------------------------

HAND_TEXT = (shipped_hands_dir() / "t42.yaml").read_text(encoding="utf-8")


def _hand_variant(change) -> str:
    d = yaml.safe_load(HAND_TEXT)
    change(d)
    return yaml.safe_dump(d, sort_keys=False)


def _build_corpus(root: Path) -> dict[str, Path]:
    """Every kind of bad (and a few good) input files; returns name -> path."""
    import cv2
    from mcap.writer import Writer

    from handcli.devices.calibration import HandCalibration, MotorCalibration, save_calibration
    from handcli.devices.intrinsics import Intrinsics

    rng = np.random.default_rng(7)
    f: dict[str, Path] = {}

    def put(name: str, data: bytes | str) -> Path:
        p = root / name
        p.write_bytes(data.encode() if isinstance(data, str) else data)
        f[name] = p
        return p

    f["missing.yaml"] = root / "missing.yaml"
    f["missing.mcap"] = root / "missing.mcap"
    f["missing.png"] = root / "missing.png"
    f["missing.npz"] = root / "missing.npz"
    f["adir"] = root / "adir"
    f["adir"].mkdir()
    f["adir.yaml"] = root / "adir.yaml"
    f["adir.yaml"].mkdir()
    f["adir.mcap"] = root / "adir.mcap"
    f["adir.mcap"].mkdir()
    put("empty.yaml", b"")
    put("empty.mcap", b"")
    put("empty.png", b"")
    put("empty.npz", b"")
    put("random.yaml", rng.bytes(512))
    put("random.mcap", rng.bytes(512))
    put("random.png", rng.bytes(512))
    put("random.npz", rng.bytes(512))
    put("text.mcap", "this is not a log\n")
    (root / "emptydir").mkdir()
    f["emptydir"] = root / "emptydir"
    (root / "junkimages").mkdir()
    for i in range(3):
        (root / "junkimages" / f"v{i}.png").write_bytes(rng.bytes(300))
    f["junkimages"] = root / "junkimages"
    (root / "plainimages").mkdir()
    for i in range(3):
        cv2.imwrite(str(root / "plainimages" / f"v{i}.png"), np.full((480, 640), 200, np.uint8))
    f["plainimages"] = root / "plainimages"

    # hand descriptions
    put("hand_truncated.yaml", HAND_TEXT[: len(HAND_TEXT) // 3])
    put("hand_syntax.yaml", "name: t42\npulleys: {motor: 0.004, proximal: [0.008\n")
    put("hand_types.yaml", _hand_variant(lambda d: d["links"].update(proximal="long")))
    put("hand_range.yaml", _hand_variant(lambda d: d["links"].update(distal=-0.05)))
    put("hand_limits.yaml", _hand_variant(
        lambda d: d["joint_limits"].update(proximal=[1.0, 0.5])))
    put("hand_list.yaml", "- just\n- a list\n")

    # intrinsics
    intr = Intrinsics.from_fov(640, 480, 60.0)
    intr.save(root / "intr.yaml")
    f["intr.yaml"] = root / "intr.yaml"
    good_intr = (root / "intr.yaml").read_text()
    put("intr_truncated.yaml", good_intr[: len(good_intr) // 3])
    put("intr_syntax.yaml", "K: [[1, 0, 2], [0, 1\nwidth: 640\n")
    put("intr_types.yaml", "K: hello\nwidth: 640\nheight: 480\n")
    put("intr_range.yaml", "K: [-500, 0, 320, 0, 500, 240, 0, 0, 1]\nwidth: 640\n"
        "height: 480\n")
    put("intr_size.yaml", "K: [500, 0, 320, 0, 500, 240, 0, 0, 1]\nwidth: -640\nheight: 480\n")

    # images
    img = np.full((480, 640), 200, np.uint8)
    cv2.imwrite(str(root / "plain.png"), img)
    f["plain.png"] = root / "plain.png"
    png = (root / "plain.png").read_bytes()
    put("truncated.png", png[: len(png) // 2])

    # hand calibration (t42 motors a, b)
    cal = HandCalibration("t42", {"a": MotorCalibration(1, 3.0, 1, 0.0, 2.5),
                                  "b": MotorCalibration(2, 3.0, 1, 0.0, 2.5)})
    save_calibration(cal, root / "cal.yaml")
    good_cal = (root / "cal.yaml").read_text()
    put("cal_truncated.yaml", good_cal[: len(good_cal) // 4])
    put("cal_syntax.yaml", "format: [x\n")
    put("cal_types.yaml", good_cal.replace("max_rad: 2.5", "max_rad: lots", 1))
    put("cal_range.yaml", good_cal.replace("max_rad: 2.5", "max_rad: -1.0", 1))
    # a valid file for the other hand: the motor names do not match
    cal_o = HandCalibration("model_o", {"x": MotorCalibration(9, 3.0, 1, 0.0, 2.5)})
    save_calibration(cal_o, root / "cal_wronghand.yaml")
    f["cal_wronghand.yaml"] = root / "cal_wronghand.yaml"

    # palm-tag pose files for calibrate extrinsics
    put("pose_syntax.yaml", "palm_tag: {position: [0, 0\n")
    put("pose_types.yaml", "palm_tag: {id: 1, size: 0.03, position: here, "
        "quaternion_xyzw: [0, 0, 0, 1]}\n")
    put("pose_range.yaml", "palm_tag: {id: 1, size: 0.03, position: [0, 0, 0], "
        "quaternion_xyzw: [0, 0, 0, 0]}\n")
    put("pose_ok.yaml", "palm_tag: {id: 1, size: 0.03, position: [0, 0, 0], "
        "quaternion_xyzw: [0, 0, 0, 1]}\n")

    # logs: a valid twiddle log, one cut inside its header, one from another tool
    res = runner.invoke(app, ["twiddle", "--sim", "--hand", "t42", "--object", "TC", "--steps",
                              "3", "--seed", "3", "-o", str(root / "good.mcap")])
    assert res.exit_code == 0, res.output
    f["good.mcap"] = root / "good.mcap"
    good = f["good.mcap"].read_bytes()
    put("truncated.mcap", good[:20])
    put("magic.mcap", good[:8])
    with open(root / "foreign.mcap", "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="another-tool 1.0")
        sid = w.register_schema("imu", "jsonschema", b'{"type": "object"}')
        for topic in ("/imu", "/camera/info"):
            cid = w.register_channel(topic, "json", sid)
            for k in range(5):
                w.add_message(cid, k, json.dumps({"k": k}).encode(), k)
        w.finish()
    f["foreign.mcap"] = root / "foreign.mcap"
    # a ros2-profile MCAP that has our required topics with the wrong encoding
    with open(root / "wrongenc.mcap", "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="another-tool 1.0")
        sid = w.register_schema("sensor_msgs/msg/JointState", "jsonschema", b"{}")
        for topic in ("/handcli/motor_command", "/handcli/pom_tag"):
            cid = w.register_channel(topic, "json", sid)
            w.add_message(cid, 1, b"{}", 1)
        w.finish()
    f["wrongenc.mcap"] = root / "wrongenc.mcap"

    # estimates for track: a good one from the log, a truncated copy
    est = root / "good.npz"
    res = runner.invoke(app, ["estimate", str(f["good.mcap"]), "--particles", "50",
                              "--no-refine", "-q", "-o", str(est)])
    assert res.exit_code in (0, 3), res.output
    f["good.npz"] = est
    put("truncated.npz", est.read_bytes()[: est.stat().st_size // 2])
    return f


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> dict[str, Path]:
    return _build_corpus(tmp_path_factory.mktemp("corpus"))


# --- the cases ----------------------------------------------------------------------------

HAND_FILES = ["missing.yaml", "adir.yaml", "empty.yaml", "random.yaml", "hand_truncated.yaml",
              "hand_syntax.yaml", "hand_types.yaml", "hand_range.yaml", "hand_limits.yaml",
              "hand_list.yaml"]
LOG_FILES = ["missing.mcap", "adir.mcap", "empty.mcap", "random.mcap", "text.mcap",
             "truncated.mcap", "magic.mcap", "foreign.mcap", "wrongenc.mcap"]
INTR_FILES = ["missing.yaml", "adir.yaml", "empty.yaml", "random.yaml", "intr_truncated.yaml",
              "intr_syntax.yaml", "intr_types.yaml", "intr_range.yaml", "intr_size.yaml"]
IMAGE_FILES = ["missing.png", "adir", "empty.png", "random.png", "truncated.png"]
CAL_FILES = ["missing.yaml", "adir.yaml", "empty.yaml", "random.yaml", "cal_truncated.yaml",
             "cal_syntax.yaml", "cal_types.yaml", "cal_range.yaml", "cal_wronghand.yaml"]
POSE_FILES = ["random.yaml", "pose_syntax.yaml", "pose_types.yaml", "pose_range.yaml"]
EST_FILES = ["missing.npz", "adir", "empty.npz", "random.npz", "truncated.npz"]


def _cases() -> list[Case]:
    c: list[Case] = []
    out = "{out}"
    # file arguments ------------------------------------------------------------------
    for h in [*HAND_FILES, "nohand"]:
        needle = h if h != "nohand" else "unknown hand 'nohand'"
        g = "hand file" if h != "nohand" else "unknown name"
        a = f"{{{h}}}" if h != "nohand" else "nohand"
        c.append(Case(f"hands-show-{h}", ("hands", "show", a), needle, group=g))
        c.append(Case(f"hands-check-{h}", ("hands", "check", a), needle, group=g))
        c.append(Case(f"twiddle-hand-{h}", ("twiddle", "--sim", "--hand", a, "-o", out),
                      needle, group=g))
        c.append(Case(f"estimate-hand-{h}", ("estimate", "{good.mcap}", "--hand", a,
                                             "--particles", "20"), needle, group=g))
        c.append(Case(f"estimate-sim-hand-{h}", ("estimate", "--sim", "--hand", a,
                                                 "--particles", "20"), needle, group=g))
        c.append(Case(f"calibrate-hand-hand-{h}", ("calibrate", "hand", "--port", "virtual",
                                                   "--hand", a, "-o", out), needle, group=g))
        c.append(Case(f"write-hand-{h}", ("write", "I", "--sim", "--hand", a, "-o", out),
                      needle, group=g))
        c.append(Case(f"track-hand-{h}", ("track", "{good.mcap}", "--hand", a,
                                          "--estimate", "{good.npz}"), needle, group=g))
    for lg in LOG_FILES:
        c.append(Case(f"log-info-{lg}", ("log", "info", f"{{{lg}}}"), lg, group="log file"))
        c.append(Case(f"estimate-{lg}", ("estimate", f"{{{lg}}}", "--particles", "20"), lg,
                      group="log file"))
        c.append(Case(f"track-{lg}", ("track", f"{{{lg}}}", "--estimate", "{good.npz}"), lg,
                      group="log file"))
    for i in INTR_FILES:
        c.append(Case(f"tags-intrinsics-{i}", ("tags", "{plain.png}", "--intrinsics",
                                               f"{{{i}}}", "--tag-size", "0.03"), i,
                      group="intrinsics file"))
        c.append(Case(f"extrinsics-intrinsics-{i}",
                      ("calibrate", "extrinsics", "{plain.png}", "--intrinsics", f"{{{i}}}",
                       "--palm-tag-in-hand", "{pose_ok.yaml}", "-o", out), i,
                      group="intrinsics file"))
    for im in IMAGE_FILES:
        c.append(Case(f"tags-image-{im}", ("tags", f"{{{im}}}", "--intrinsics", "{intr.yaml}",
                                           "--tag-size", "0.03"), im, group="image file"))
        c.append(Case(f"extrinsics-image-{im}",
                      ("calibrate", "extrinsics", f"{{{im}}}", "--intrinsics", "{intr.yaml}",
                       "--palm-tag-in-hand", "{pose_ok.yaml}", "-o", out), im,
                      group="image file"))
    for d in ["missing.yaml", "plain.png", "emptydir", "junkimages", "plainimages"]:
        c.append(Case(f"calibrate-camera-images-{d}",
                      ("calibrate", "camera", "--board", "chessboard", "--images", f"{{{d}}}",
                       "--square-size", "0.02", "-o", out),
                      d if d != "plainimages" else "0 usable board view(s)",
                      group="image folder", progress=d == "plainimages"))
    for cf in CAL_FILES:
        c.append(Case(f"twiddle-calibration-{cf}",
                      ("twiddle", "--sim", "--hand", "t42", "--object", "TC", "--steps", "1",
                       "--calibration", f"{{{cf}}}", "-o", out), cf,
                      group="calibration file"))
    for pf in POSE_FILES:
        c.append(Case(f"extrinsics-pose-{pf}",
                      ("calibrate", "extrinsics", "{plain.png}", "--intrinsics", "{intr.yaml}",
                       "--palm-tag-in-hand", f"{{{pf}}}", "-o", out), pf,
                      group="pose file"))
    for ef in EST_FILES:
        c.append(Case(f"track-estimate-{ef}", ("track", "{good.mcap}", "--estimate",
                                               f"{{{ef}}}"), ef, group="estimate file"))
    # output paths ----------------------------------------------------------------------
    for argv, needle in [
        (("twiddle", "--sim", "--steps", "1", "-o", "{adir}"), "adir"),
        (("twiddle", "--sim", "--steps", "1", "-o", "{good.mcap}"), "file exists"),
        (("estimate", "{good.mcap}", "--particles", "20", "-o", "{good.npz}"), "file exists"),
        (("estimate", "--sim", "--particles", "20", "--log", "{good.mcap}"), "file exists"),
        (("calibrate", "hand", "--port", "virtual", "--hand", "t42", "-o", "{adir}"), "adir"),
        (("calibrate", "hand", "--port", "virtual", "--hand", "t42", "-o",
          "{adir}/no/such/dir/cal.yaml"), "does not exist"),
    ]:
        c.append(Case(f"output-{argv[0]}-{needle.replace(' ', '_')}-{len(c)}", argv, needle,
                      group="output path"))
    # option values out of range ----------------------------------------------------------
    tw = ("twiddle", "--sim", "-o", out)
    for opt, val in [("--steps", "0"), ("--steps", "-3"), ("--amplitude", "-0.1"),
                     ("--amplitude", "0"), ("--amplitude", "7"), ("--amplitude", "nan"),
                     ("--window", "-1"), ("--window", "0"), ("--seed", "-1"),
                     ("--frame-rate", "0"), ("--frame-rate", "-30"), ("--settle", "-1"),
                     ("--dwell", "-1"), ("--tag-noise-pos", "-0.001"),
                     ("--tag-noise-rot", "-1"), ("--motor-noise", "-1"), ("--dropout", "1.5"),
                     ("--dropout", "-0.2"), ("--object", "banana"), ("--object", "LC")]:
        # every error names the option (an object preset: the word "object")
        c.append(Case(f"twiddle{opt}={val}", (*tw, opt, val),
                      "object" if opt == "--object" else opt, group="option range"))
    es = ("estimate", "{good.mcap}")
    for opt, val in [("--particles", "0"), ("--particles", "-5"), ("--particles", "1"),
                     ("--prior", "flat"), ("--frames", "some"), ("--resampling", "magic"),
                     ("--sigma-pos", "0"), ("--sigma-pos", "-1"), ("--sigma-rot", "-0.01"),
                     ("--sigma-rot", "inf"), ("--max-steps", "0"), ("--max-steps", "-1")]:
        needle = opt
        c.append(Case(f"estimate{opt}={val}", (*es, opt, val), needle,
                      group="option range"))
    ess = ("estimate", "--sim", "--particles", "20")
    for opt, val in [("--amplitude", "-0.1"), ("--amplitude", "3"), ("--twiddle", "wild"),
                     ("--object", "banana"), ("--max-steps", "0"),
                     ("--late-amplitude", "-0.1"), ("--late-amplitude", "1.5")]:
        c.append(Case(f"estimate-sim{opt}={val}", (*ess, opt, val),
                      opt if opt != "--object" else "object", group="option range"))
    c.append(Case("estimate-log-and-sim", ("estimate", "{good.mcap}", "--sim"), "not both",
                  group="option range"))
    c.append(Case("estimate-nothing", ("estimate",), "expected a LOG", group="option range"))
    tr = ("track", "{good.mcap}", "--estimate", "{good.npz}")
    for opt, val in [("--particles", "0"), ("--particles", "-1"), ("--start", "-1"),
                     ("--start", "999"), ("--frames", "some")]:
        c.append(Case(f"track{opt}={val}", (*tr, opt, val), opt, group="option range"))
    c.append(Case("track-no-estimate", ("track", "{good.mcap}"), "--estimate",
                  group="option range"))
    c.append(Case("track-sim-steps", ("track", "--sim", "--steps", "0"), "--steps",
                  group="option range"))
    c.append(Case("track-sim-late-amplitude", ("track", "--sim", "--late-amplitude", "2"),
                  "--late-amplitude", group="option range"))
    wr = ("write", "I", "--sim", "-o", out)
    for opt, val in [("--max-iter", "0"), ("--max-iter", "-2"), ("--spacing", "0"),
                     ("--spacing", "-0.006"), ("--height", "0"), ("--height", "-0.01"),
                     ("--window", "-1"), ("--window", "0"), ("--tol", "0"), ("--tol", "-1"),
                     ("--controller", "pid"), ("--late-amplitude", "-1"),
                     ("--object", "banana"), ("--estimate", "{good.npz}")]:
        c.append(Case(f"write{opt}={val}", (*wr, opt, val),
                      {"--font": "font", "--object": "object"}.get(opt, opt),
                      group="option range"))
    c.append(Case("write--font=nosuchfont", ("write", "hi", "--sim", "--font", "nosuchfont",
                                             "-o", out), "font", group="option range"))
    c.append(Case("write-empty-text", ("write", "", "--sim", "-o", out), "TEXT",
                  group="option range"))
    c.append(Case("write-output-exists", ("write", "I", "--sim", "-o", "{good.mcap}"),
                  "file exists", group="output path"))
    c.append(Case("write-plot-dir", ("write", "I", "--sim", "--plot", "{adir}"), "adir",
                  group="output path"))
    tg = ("tags", "{plain.png}", "--intrinsics", "{intr.yaml}")
    for val in ["0", "-0.03", "1000", "nan", "inf"]:
        c.append(Case(f"tags--tag-size={val}", (*tg, "--tag-size", val), "--tag-size",
                      group="option range"))
    ex = ("calibrate", "extrinsics", "{plain.png}", "--intrinsics", "{intr.yaml}",
          "--palm-tag-in-hand", "{pose_ok.yaml}", "-o", out)
    for val in ["0", "-1", "500"]:
        c.append(Case(f"extrinsics--palm-tag-size={val}", (*ex, "--palm-tag-size", val),
                      "--palm-tag-size", group="option range"))
    c.append(Case("extrinsics-pose-numbers", ("calibrate", "extrinsics", "{plain.png}",
                                              "--intrinsics", "{intr.yaml}",
                                              "--palm-tag-in-hand", "1 2 3", "-o", out),
                  "--palm-tag-in-hand", group="option range"))
    cc = ("calibrate", "camera", "--images", "{plainimages}", "-o", out, "--board",
          "chessboard")
    for opt, val in [("--square-size", "0"), ("--square-size", "-0.02"),
                     ("--squares", "axb"), ("--squares", "1x1"), ("--board", "round"),
                     ("--marker-size", "0.05"),
                     ("--min-views", "0")]:
        args = (*cc, opt, val) if opt == "--square-size" else (*cc, "--square-size", "0.02",
                                                                 opt, val)
        if opt == "--marker-size":  # a ChArUco marker must be smaller than a square
            args = (*cc[:-1], "charuco", "--square-size", "0.02", opt, val)
        c.append(Case(f"calibrate-camera{opt}={val}", args, opt, group="option range"))
    ch = ("calibrate", "hand", "--port", "virtual", "--hand", "t42", "-o", out)
    for opt, val in [("--speed", "-0.3"), ("--speed", "0"), ("--speed", "50"),
                     ("--current-limit", "0"), ("--current-threshold", "-1"),
                     ("--search", "0"), ("--max-close", "-1"), ("--abduction-range", "-1"),
                     ("--safe-state", "explode")]:
        c.append(Case(f"calibrate-hand{opt}={val}", (*ch, opt, val), opt,
                      group="option range"))
    hs = ("hands", "show", "model_o")
    for val in ["nan", "abc", "1,2", "bogus=1"]:
        c.append(Case(f"hands-show--motor={val}", (*hs, "--motor", val), "--motor",
                      group="option range"))
    # devices ---------------------------------------------------------------------------
    c.append(Case("calibrate-hand-no-port", ("calibrate", "hand", "--port",
                                             "/dev/handcli-no-such-port", "--hand", "t42",
                                             "-o", out), "/dev/handcli-no-such-port", code=4,
                  group="device"))
    return c


CASES = _cases()


def _argv(case: Case, corpus: dict[str, Path], out: Path) -> list[str]:
    subs = {f"{{{k}}}": str(v) for k, v in corpus.items()}
    subs["{out}"] = str(out)
    argv = []
    for a in case.argv:
        for k, v in subs.items():
            a = a.replace(k, v)
        argv.append(a)
    return argv


def _needle(case: Case, corpus: dict[str, Path]) -> str:
    return str(corpus[case.needle]) if case.needle in corpus else case.needle


def check_one_line(code: int, stdout: str, stderr: str, case: Case, needle: str) -> None:
    where = f"{case.id}: exit {code}, stderr {stderr!r}"
    assert "Traceback" not in stdout and "Traceback" not in stderr, where
    assert code == case.code, where
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    if case.progress:  # progress lines first, then the one error line
        assert sum(ln.startswith("handcli: error:") for ln in lines) == 1, where
        lines = lines[-1:]
    assert len(lines) == 1, where
    assert lines[0].startswith("handcli: error: "), where
    assert needle in lines[0], f"{where}: expected {needle!r} in the line"


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: Case, corpus: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "out.file"
    res = runner.invoke(app, _argv(case, corpus, out))
    assert res.exception is None or isinstance(res.exception, SystemExit), \
        f"{case.id}: escaped {res.exception!r}"
    check_one_line(res.exit_code, res.stdout, res.stderr, case, _needle(case, corpus))
    assert not out.exists(), f"{case.id}: wrote {out} although it failed"


def test_corpus_covers_every_subcommand() -> None:
    """Every registered subcommand (and sub-app command) has cases."""
    import typer.main

    group = typer.main.get_command(app)
    names = []
    for name, cmd in group.commands.items():
        sub = getattr(cmd, "commands", None)
        names += [f"{name} {s}" for s in sub] if sub else [name]
    covered = {" ".join(c.argv[:2]) if c.argv[0] in ("hands", "log", "calibrate")
               else c.argv[0] for c in CASES}
    missing = [n for n in names if n not in covered and n not in ("hands list",)]
    assert not missing, f"subcommands without bad-input cases: {missing}"


# --- a few as real processes (the console entry point, real stderr) -----------------------

SUBPROCESS_CASES = ["log-info-random.mcap", "hands-check-hand_syntax.yaml",
                    "twiddle--steps=0", "estimate-foreign.mcap", "tags-intrinsics-random.yaml",
                    "track-estimate-random.npz"]


def test_bad_input_as_subprocesses(corpus: dict[str, Path], tmp_path: Path) -> None:
    by_id = {c.id: c for c in CASES}
    procs = []
    for i, cid in enumerate(SUBPROCESS_CASES):
        case = by_id[cid]
        argv = _argv(case, corpus, tmp_path / f"out{i}")
        procs.append((case, subprocess.Popen(
            [sys.executable, "-m", "handcli.cli.app", *argv], stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True)))
    for case, p in procs:
        stdout, stderr = p.communicate(timeout=120)
        check_one_line(p.returncode, stdout, stderr, case, _needle(case, corpus))


# --- click's own usage errors: exit 2 and no traceback (3 lines: usage, hint, error) -----

USAGE_CASES = [("twiddle", "--sim", "--steps", "many", "-o", "x.mcap"),
               ("estimate", "--particles", "1.5"), ("tags",), ("calibrate", "camera"),
               ("hands", "show"), ("log", "info"), ("nosuchcommand",)]


@pytest.mark.parametrize("argv", USAGE_CASES, ids=[" ".join(a) for a in USAGE_CASES])
def test_usage_errors_exit_2_without_traceback(argv: tuple[str, ...]) -> None:
    res = runner.invoke(app, list(argv))
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output and "Traceback" not in res.stderr
    # click's own line, or ours for an argument a --sample option may stand in for
    assert res.stderr.strip().splitlines()[-1].startswith(("Error: ", "handcli: error: "))
