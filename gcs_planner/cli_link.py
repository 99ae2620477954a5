"""CLI commands of the MAVLink transport and the simulation (registered by cli.build_parser)."""

from __future__ import annotations


def add_link_commands(add) -> None:
    """Register upload / download / start / simulate (added as their issues land)."""
    return None
