"""handcli's MCAP log format: writer, reader and the format's definition.

- :class:`handcli.logs.writer.LogWriter` writes a run (ros2 profile, CDR, standard
  ROS 2 types, crash-safe small chunks).
- :func:`handcli.logs.reader.read_log` reads one into a :class:`HandLog` of arrays,
  recovering every complete chunk of a truncated file.
- :mod:`handcli.logs.schema` holds topics, message definitions, QoS and the CDR codec.

The names are imported lazily so that importing this package stays cheap.
"""

from __future__ import annotations

from typing import Any

__all__ = ["HandLog", "LogWriter", "Step", "read_log"]


def __getattr__(name: str) -> Any:
    if name == "LogWriter":
        from handcli.logs.writer import LogWriter

        return LogWriter
    if name in ("HandLog", "Step", "read_log"):
        from handcli.logs import reader

        return getattr(reader, name)
    raise AttributeError(f"module 'handcli.logs' has no attribute {name!r}")
