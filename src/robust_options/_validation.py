"""Argument checks shared across the package, so every module words its errors the same way."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["positive_int"]


def positive_int(value: Any, name: str, *, minimum: int = 1, allow_none: bool = False) -> Any:
    """``value`` as an ``int`` if it is an integer (not a bool) ``>= minimum``, else ``ValueError`` naming ``name``.

    With ``allow_none``, ``None`` passes through unchanged.
    """
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        rule = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
        raise ValueError(f"{name} must be {rule}{' or None' if allow_none else ''}, got {value!r}")
    return int(value)
