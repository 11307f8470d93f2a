"""``handcli config``: the configuration tree's settings, defaults and meaning."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from handcli.cli.common import cli_errors, print_json
from handcli.run.config import describe, load_config
from handcli.settings import to_mapping

app = typer.Typer(help="Show the configuration tree: every setting, its value and its "
                  "meaning.", no_args_is_help=True, add_completion=False,
                  rich_markup_mode=None)


@app.command("show")
@cli_errors
def show(
    config_file: Path = typer.Option(None, "--config", metavar="FILE", help="Show this "
                                     "file's configuration (default: the defaults)."),
    json_out: bool = typer.Option(False, "--json", help="Print the tree as one JSON "
                                  "object."),
) -> None:
    """Every setting with its value (the defaults, or FILE's) and one line of help.

    Writes: stdout, the tree.
    """
    cfg = load_config(config_file)
    if json_out:
        print_json(to_mapping(cfg))
        return
    for path, value, doc in describe(cfg):
        shown = json.dumps(value) if not hasattr(value, "__dataclass_fields__") else value
        print(f"{path:<34} {shown!s:<14} {doc}")
