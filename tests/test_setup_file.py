"""The setup file (handcli.yaml / --setup): parsing, path resolution, overrides, errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from handcli.devices.setup import (
    Setup,
    SetupError,
    TagSpec,
    apply_overrides,
    find_setup,
    load_setup,
    resolve_setup,
)
from handcli.errors import InputError


@pytest.fixture
def lab(tmp_path: Path) -> Path:
    """A lab folder with a setup file and the files it names (relative paths)."""
    (tmp_path / "cal").mkdir()
    (tmp_path / "cal" / "calibration.yaml").write_text("format: handcli-hand-calibration\n")
    (tmp_path / "camera.yaml").write_text("K: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n")
    (tmp_path / "extrinsics.yaml").write_text("camera_in_hand: {}\n")
    (tmp_path / "handcli.yaml").write_text(
        "hand: model_o\nport: /dev/ttyUSB0\nbaud: 1000000\ncamera: 2\n"
        "intrinsics: camera.yaml#cam0\ncalibration: cal/calibration.yaml\n"
        "extrinsics: extrinsics.yaml\npom_tag: {id: 5, size: 0.025}\n"
        "palm_tag: {id: 7, size: 0.04}\nsafe_state: release\n")
    return tmp_path


def test_full_file_parses_and_resolves_paths_against_its_directory(lab: Path) -> None:
    s = load_setup(lab / "handcli.yaml")
    assert s.hand == "model_o" and s.port == "/dev/ttyUSB0" and s.baud == 1000000
    assert s.camera == "2"  # an integer in YAML is a camera index
    assert s.intrinsics == f"{lab / 'camera.yaml'}#cam0"  # the group suffix is kept
    assert s.calibration == lab / "cal" / "calibration.yaml"
    assert s.extrinsics == lab / "extrinsics.yaml"
    assert s.pom_tag == TagSpec(5, 0.025) and s.palm_tag == TagSpec(7, 0.04)
    assert s.safe_state == "release"
    assert s.origin["port"] == str(lab / "handcli.yaml")
    assert not s.virtual


def test_empty_file_gives_defaults(tmp_path: Path) -> None:
    (tmp_path / "s.yaml").write_text("# nothing set\n")
    s = load_setup(tmp_path / "s.yaml")
    assert s == Setup(source=str(tmp_path / "s.yaml"))
    assert s.baud == 57600 and s.safe_state == "hold" and s.port is None


def test_find_setup_uses_handcli_yaml_in_the_working_directory(lab: Path, tmp_path_factory
                                                               ) -> None:
    assert find_setup(cwd=lab).port == "/dev/ttyUSB0"
    empty = tmp_path_factory.mktemp("empty")
    assert find_setup(cwd=empty) is None
    with pytest.raises(SetupError, match="no such setup file"):
        find_setup(empty / "missing.yaml", cwd=lab)


def test_command_line_overrides_the_file(lab: Path) -> None:
    s = resolve_setup(None, cwd=lab, port="virtual", camera="virtual", baud=57600,
                      pom_tag_size=0.03, safe_state="hold")
    assert s.port == "virtual" and s.camera == "virtual" and s.virtual
    assert s.baud == 57600 and s.safe_state == "hold"
    # the id comes from the file, the size from the command line
    assert s.pom_tag == TagSpec(5, 0.03)
    assert s.origin["pom_tag"] == "command line"
    assert s.origin["calibration"] == str(lab / "handcli.yaml")
    assert s.calibration == lab / "cal" / "calibration.yaml"


def test_overrides_without_a_file(tmp_path: Path) -> None:
    s = apply_overrides(None, port="virtual", camera="virtual", pom_tag_id=3,
                        pom_tag_size=0.02)
    assert s.pom_tag == TagSpec(3, 0.02) and s.source is None
    with pytest.raises(SetupError, match=r"--pom-tag-id given without --pom-tag-size"):
        apply_overrides(None, pom_tag_id=3)
    with pytest.raises(SetupError, match=r"^--pom-tag-size: expected a tag edge length"):
        apply_overrides(None, pom_tag_id=3, pom_tag_size=-1.0)
    with pytest.raises(SetupError, match=r"^--calibration: expected an existing file"):
        apply_overrides(None, calibration=tmp_path / "nope.yaml")
    with pytest.raises(SetupError, match=r"^--palm-tag-id: expected an id other than the "
                                         r"POM tag's \(3\), found 3"):
        apply_overrides(None, pom_tag_id=3, pom_tag_size=0.02, palm_tag_id=3,
                        palm_tag_size=0.03)


@pytest.mark.parametrize(("text", "message"), [
    ("ports: /dev/ttyUSB0\n", r"s\.yaml: ports: expected one of the keys hand, port"),
    ("baud: 12345\n", r"s\.yaml: baud: expected a Dynamixel baud rate .*, found 12345$"),
    ("baud: fast\n", r"s\.yaml: baud: expected a Dynamixel baud rate .*, found 'fast'$"),
    ("pom_tag: {id: 1}\n", r"s\.yaml: pom_tag\.size: expected a value, found nothing"),
    ("pom_tag: {id: 1, size: -0.02}\n",
     r"s\.yaml: pom_tag\.size: expected a tag edge length in m \(0 < size <= 1\), "
     r"found -0\.02$"),
    ("pom_tag: {id: 900, size: 0.02}\n", r"pom_tag\.id: expected a tag36h11 id 0\.\.586, "
                                         r"found 900"),
    ("pom_tag: {id: 1, size: 0.02, colour: red}\n", r"pom_tag\.colour: expected only the "
                                                    r"keys id and size"),
    ("pom_tag: 4\n", r"pom_tag: expected a mapping \{id: N, size: METRES\}, found 4"),
    ("pom_tag: {id: 1, size: 0.02}\npalm_tag: {id: 1, size: 0.03}\n",
     r"palm_tag\.id: expected an id other than the POM tag's \(1\), found 1"),
    ("safe_state: limp\n", r"safe_state: expected hold or release, found 'limp'"),
    ("calibration: cal.yaml\n", r"s\.yaml: calibration: expected an existing file, found "
                                r"'cal\.yaml' \(no such file: .*cal\.yaml\)$"),
    ("camera: -1\n", r"camera: expected a camera index >= 0, found -1"),
    ("camera: movie.mp4\n", r"camera: expected a camera index, a video file, an image "
                            r"folder or virtual, found 'movie\.mp4'"),
    ("port: ''\n", r"port: expected a non-empty string, found ''"),
    ("- a list\n", r"s\.yaml: expected a mapping of setup keys .*, found list"),
    ("hand: [model_o\n", r"s\.yaml: YAML syntax error at line \d+"),
])
def test_bad_setup_is_one_line_naming_file_key_expected_found(tmp_path: Path, text: str,
                                                              message: str) -> None:
    (tmp_path / "s.yaml").write_text(text)
    with pytest.raises(SetupError, match=message) as info:
        load_setup(tmp_path / "s.yaml")
    assert "\n" not in str(info.value)
    assert isinstance(info.value, InputError)  # exit 2


def test_a_directory_is_not_a_setup_file(tmp_path: Path) -> None:
    with pytest.raises(SetupError, match="expected a setup YAML file, found a directory"):
        load_setup(tmp_path)


def test_hand_path_resolves_relative_to_the_file(tmp_path: Path) -> None:
    (tmp_path / "hands").mkdir()
    (tmp_path / "hands" / "mine.yaml").write_text("name: mine\n")
    (tmp_path / "s.yaml").write_text("hand: hands/mine.yaml\n")
    assert load_setup(tmp_path / "s.yaml").hand == str(tmp_path / "hands" / "mine.yaml")
    (tmp_path / "s.yaml").write_text("hand: t42\n")  # a shipped name stays a name
    assert load_setup(tmp_path / "s.yaml").hand == "t42"
