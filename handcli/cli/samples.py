"""``handcli samples``: the example files shipped with handcli, by name.

The sample logs (``sample_logs/*.mcap`` in the repository) and a sample tag image with
its camera's intrinsics (``samples/``, rendered by ``samples/make_sample_tags.py``)
are installed as package data in ``handcli/samples/`` (pyproject.toml), so that

    handcli estimate --sample model_o_C
    handcli tags --sample tags_model_o

work after ``pip install`` from any folder; in a source checkout the same names find
the repository's files. ``handcli samples list`` lists them and ``handcli samples copy
NAME DIR`` copies a sample's files out (to edit, or to pass by path).
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import typer

from handcli.cli.common import cli_errors, print_json
from handcli.errors import InputError

PACKAGE_DIR = Path(__file__).resolve().parents[1] / "samples"
"""Where an installed wheel keeps the samples (``handcli/samples/``)."""

REPO = Path(__file__).resolve().parents[2]
"""The repository root of a source checkout (its ``sample_logs/`` and ``samples/``)."""


@dataclass(frozen=True)
class Sample:
    """One shipped sample: ``files`` (the first is the one commands read; file names,
    the same inside the package and in the repository folder ``repo_dir``)."""

    name: str
    kind: str          # "log" or "tag image"
    files: tuple[str, ...]
    repo_dir: str
    about: str
    tag_size: float | None = None   # "tag image": the POM tag's side, m

    def paths(self) -> list[Path]:
        """The sample's files, installed (``handcli/samples/``) or in the repository."""
        inside = [PACKAGE_DIR / f for f in self.files]
        if all(p.is_file() for p in inside):
            return inside
        return [REPO / self.repo_dir / f for f in self.files]

    @property
    def path(self) -> Path:
        return self.paths()[0]


SAMPLES: dict[str, Sample] = {s.name: s for s in (
    Sample("model_o_C", "log", ("model_o_C.mcap",), "sample_logs",
           "Model O holding the cylinder C: 30 random twiddles in the idealised model "
           "world, with ground truth (sample_logs/make_sample_logs.py)"),
    Sample("t42_MC", "log", ("t42_MC.mcap",), "sample_logs",
           "T42 holding the middle cuboid MC: 30 random twiddles in the idealised model "
           "world, with ground truth"),
    Sample("tags_model_o", "tag image", ("tags_model_o.png", "tags_model_o.yaml"), "samples",
           "a rendered 640x480 camera view of the POM tag (id 0, 20 mm) and the palm tag "
           "(id 1, 30 mm), with its intrinsics (samples/make_sample_tags.py)",
           tag_size=0.02),
)}
"""Every shipped sample by name."""


def sample(name: str, kind: str | None = None, option: str = "--sample") -> Sample:
    """The sample called ``name`` (of ``kind`` when given); InputError naming the known
    ones otherwise, or when its files are missing."""
    known = [s for s in SAMPLES.values() if kind is None or s.kind == kind]
    s = SAMPLES.get(name)
    if s is None or s not in known:
        what = f"{kind} " if kind else ""
        raise InputError(f"{option} {name}: expected a shipped {what}sample "
                         f"({', '.join(k.name for k in known)}; see 'handcli samples "
                         f"list'), found none of that name")
    missing = [p for p in s.paths() if not p.is_file()]
    if missing:
        raise InputError(f"{option} {name}: the sample's file {missing[0]} is missing from "
                         "this install")
    return s


def log_or_sample(log_path: Path | None, name: str | None) -> Path | None:
    """The log a command reads: ``LOG`` or the shipped log ``--sample NAME`` (not both)."""
    if name is None:
        return log_path
    if log_path is not None:
        raise InputError(f"--sample {name}: give either a LOG or --sample, not both "
                         f"(LOG {log_path})")
    return sample(name, "log").path


def required_log(log_path: Path | str | None) -> Path:
    """``LOG`` when a command cannot run without one (LOG or --sample)."""
    if log_path is None:
        raise InputError("LOG: expected a handcli MCAP log (a path, or --sample NAME: "
                         f"{', '.join(k for k, s in SAMPLES.items() if s.kind == 'log')}), "
                         "found none")
    if str(log_path) == "":
        raise InputError("LOG '': an empty path, expected a handcli MCAP log")
    return Path(log_path)


SAMPLE_LOG = typer.Option(None, "--sample", metavar="NAME", help="A shipped sample log "
                          "instead of LOG: model_o_C or t42_MC ('handcli samples list').")
"""``--sample NAME`` on every command that reads a log."""


app = typer.Typer(name="samples", help="List the shipped sample files (the same as "
                  "'samples list' when given alone); copy them out.",
                  invoke_without_command=True, add_completion=False, rich_markup_mode=None)


@app.callback()
def _samples(ctx: typer.Context,
             json_out: bool = typer.Option(False, "--json", help="Alone: print the list as "
                                           "one JSON object on stdout.")) -> None:
    """Plain ``handcli samples`` lists them, as ``handcli samples list``."""
    if ctx.invoked_subcommand is None:
        list_samples(json_out=json_out)


@app.command("list")
@cli_errors
def list_samples(json_out: bool = typer.Option(False, "--json", help="Print one JSON "
                                               "object on stdout.")) -> None:
    """List the shipped samples: name, kind, files and what each holds.

    Writes: stdout, the list.
    """
    rows = [{"name": s.name, "kind": s.kind, "files": [str(p) for p in s.paths()],
             "about": s.about, **({"tag_size_m": s.tag_size} if s.tag_size else {})}
            for s in SAMPLES.values()]
    if json_out:
        print_json({"samples": rows})
        return
    for r in rows:
        print(f"{r['name']:<13} {r['kind']:<10} {r['about']}")
        for f in r["files"]:
            print(f"{'':<24} {f}")


@app.command("copy")
@cli_errors
def copy(
    name: str = typer.Argument(..., metavar="NAME", help="The sample ('handcli samples "
                               "list')."),
    folder: Path = typer.Argument(..., metavar="DIR", help="An existing folder to copy its "
                                  "files into."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace existing files."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Copy a sample's files into DIR.

    Writes: the sample's files in DIR; stdout, their paths.
    """
    s = sample(name, option="NAME")
    if not folder.is_dir():
        raise InputError(f"DIR {folder}: expected an existing folder, found "
                         + ("a file" if folder.exists() else "nothing"))
    targets = [(p, folder / p.name) for p in s.paths()]
    for src, dst in targets:
        if dst.resolve() == src.resolve():
            raise InputError(f"DIR {folder}: is where the sample lives already")
        if dst.exists() and not overwrite:
            raise InputError(f"DIR {folder}: {dst.name} exists; pass --overwrite to "
                             "replace it")
    for src, dst in targets:
        shutil.copyfile(src, dst)
    if json_out:
        print_json({"sample": s.name, "files": [str(d) for _, d in targets]})
        return
    for _, dst in targets:
        print(f"wrote {dst}")
