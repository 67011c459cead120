"""The error type of sweep specs and the checks of their numbers."""

from __future__ import annotations

import math

import numpy as np


class SweepSpecError(ValueError):
    """A sweep spec (or its file) is invalid; the message names the problem."""


def _number(where: str, name: str, v, *, required: bool = True) -> float | None:
    if v is None:
        if required:
            raise SweepSpecError(f"{where}: missing '{name}'")
        return None
    if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
        raise SweepSpecError(f"{where}: '{name}' must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise SweepSpecError(f"{where}: '{name}' must be finite, got {v!r}")
    return v


def _integer(where: str, name: str, v, *, minimum: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int | np.integer):
        raise SweepSpecError(f"{where}: '{name}' must be an integer, got {v!r}")
    if v < minimum:
        raise SweepSpecError(f"{where}: '{name}' must be >= {minimum}, got {v!r}")
    return int(v)
