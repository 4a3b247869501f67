"""``mocap pipeline`` command line (being written)."""

from __future__ import annotations


def register(sub) -> None:
    """Add this module's sub-commands to the ``mocap`` parser."""
