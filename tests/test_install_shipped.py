"""The shipped hand descriptions are found after a normal (non-editable) install.

Builds the wheel with the installed hatchling (no build isolation, so no network),
checks its listing, installs it into a private --target folder and runs it from a
folder outside the repository, so that nothing can fall back to the repo's hands/.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if importlib.util.find_spec("hatchling") is None:
        pytest.skip("hatchling is not installed (pip install -e '.[dev]'); cannot build offline")
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(REPO), "--no-deps", "--no-build-isolation",
         "--no-index", "-q", "-w", str(out)],
        capture_output=True, text=True, timeout=120)
    if proc.returncode != 0:
        pytest.skip(f"could not build the wheel offline: {proc.stderr.strip()[-300:]}")
    wheels = list(out.glob("handcli-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


def _install_elsewhere(wheel: Path, tmp_path: Path) -> tuple[Path, Path, dict[str, str]]:
    """Install the wheel into a fresh folder: that folder, a working folder outside the
    repository, and the environment that imports the installed copy."""
    site = tmp_path / "site"
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q", "--target",
         str(site), str(wheel)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    return site, elsewhere, {**os.environ, "PYTHONPATH": str(site)}


def test_wheel_contains_shipped_hands(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "handcli/hands/model_o.yaml" in names
    assert "handcli/hands/t42.yaml" in names
    # the files in the wheel are the repository's files, byte for byte
    with zipfile.ZipFile(wheel) as z:
        for stem in ("model_o", "t42"):
            assert z.read(f"handcli/hands/{stem}.yaml") == (REPO / "hands" / f"{stem}.yaml"
                                                             ).read_bytes()
    assert any(n.endswith("entry_points.txt") for n in names)


def test_installed_wheel_finds_shipped_hands(wheel: Path, tmp_path: Path) -> None:
    site, elsewhere, env = _install_elsewhere(wheel, tmp_path)
    script = (
        "import json, handcli\n"
        "from handcli.description import shipped_hands, shipped_hands_dir, load_hand\n"
        "print(json.dumps({'pkg': handcli.__file__, 'dir': str(shipped_hands_dir()),\n"
        "  'names': shipped_hands(), 'fingers': [load_hand(n).n_fingers\n"
        "  for n in shipped_hands()]}))\n")
    proc = subprocess.run([sys.executable, "-c", script], cwd=elsewhere, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert Path(info["pkg"]).resolve().is_relative_to(site.resolve())
    assert Path(info["dir"]).resolve() == (site / "handcli" / "hands").resolve()
    assert info["names"] == ["model_o", "t42"]
    assert info["fingers"] == [3, 2]
    # and the CLI of the installed copy names hands by their shipped names
    proc = subprocess.run([sys.executable, "-m", "handcli.cli.app", "hands", "check", "t42"],
                          cwd=elsewhere, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "ok: t42 (hand t42, 2 fingers)"


SAMPLE_FILES = {"model_o_C.mcap": "sample_logs", "t42_MC.mcap": "sample_logs",
                "tags_model_o.png": "samples", "tags_model_o.yaml": "samples"}


def test_wheel_contains_the_samples(wheel: Path) -> None:
    """The sample logs and the sample tag image are package data, byte for byte the
    repository's files (force-included, not copied in git)."""
    with zipfile.ZipFile(wheel) as z:
        for name, folder in SAMPLE_FILES.items():
            assert z.read(f"handcli/samples/{name}") == (REPO / folder / name).read_bytes()


def test_installed_wheel_reaches_the_samples_by_name(wheel: Path, tmp_path: Path) -> None:
    site, elsewhere, env = _install_elsewhere(wheel, tmp_path)

    def cli(*args: str) -> dict:
        p = subprocess.run([sys.executable, "-m", "handcli.cli.app", *args, "--json"],
                           cwd=elsewhere, env=env, capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr
        return json.loads(p.stdout)

    listed = cli("samples", "list")["samples"]
    assert [s["name"] for s in listed] == ["model_o_C", "t42_MC", "tags_model_o"]
    for s in listed:
        for f in s["files"]:
            assert Path(f).resolve().is_relative_to((site / "handcli" / "samples").resolve())
    assert cli("log", "info", "--sample", "model_o_C")["hand"] == "model_o"
    tags = cli("tags", "--sample", "tags_model_o")["images"][0]["tags"]
    assert [t["id"] for t in tags] == [0, 1]
    copied = cli("samples", "copy", "t42_MC", str(elsewhere))["files"]
    assert [Path(f).name for f in copied] == ["t42_MC.mcap"]
    assert (elsewhere / "t42_MC.mcap").read_bytes() == (REPO / "sample_logs" / "t42_MC.mcap"
                                                        ).read_bytes()
