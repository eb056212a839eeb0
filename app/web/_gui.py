"""Small helpers around viser's GUI handles."""

from __future__ import annotations

from typing import Any

from viser._gui_api import LiteralColor

__all__ = ["LiteralColor", "set_value"]


def set_value(handle: Any, value: Any) -> None:
    """``handle.value = value`` (viser's asymmetric property setter, which mypy cannot see)."""
    handle.value = value
