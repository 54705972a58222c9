"""The stages' typed settings (UpdateConfig, FuseConfig, SfmConfig): what their ``from_options`` share."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from typing import Any

from vict.errors import VictError

__all__ = ["known_options"]


def known_options(cls: type, values: Mapping[str, Any], what: str) -> dict[str, Any]:
    """``values`` without its None entries (None keeps a field's default), refusing a key that is not a field
    of the dataclass ``cls``, in one line naming the stage (``what``) and the known keys."""
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise VictError(f"unknown {what} option(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    return {k: v for k, v in values.items() if v is not None}
