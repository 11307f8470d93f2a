"""The hand a command on a recorded log runs with: ``--hand``, or the one the log stores.

Apart from :mod:`handcli.cli.common`, which ``handcli --help`` imports: reading a hand
description needs numpy.
"""

from __future__ import annotations

from typing import Any

from handcli.description import load_hand, parse_hand
from handcli.errors import InputError
from handcli.model.hand import HandModel


def hand_for_log(hand_name: str | None, log: Any, log_path: Any) -> HandModel:
    """The hand of a run on a recorded log: ``--hand`` when given, else the description
    the log stores (InputError naming the log when it stores none)."""
    if hand_name is not None:
        return load_hand(hand_name)
    if getattr(log, "hand_yaml", None):
        return parse_hand(log.hand_yaml, source=f"{log_path} (hand.yaml)")
    raise InputError(f"{log_path}: the log stores no hand description; pass --hand")
