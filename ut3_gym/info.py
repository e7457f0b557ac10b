"""``ut3-gym info``: what this install would stamp on a board, and which tables it holds."""

from __future__ import annotations


def print_info(as_json: bool = False) -> int:
    """Print the install's provenance stamp and tables (``as_json``: one JSON object)."""
    raise NotImplementedError("ut3-gym info is being written")
