"""Helpers shared by the commands: warnings on stderr, JSON for numpy values."""

from __future__ import annotations

import sys

import numpy as np


def warn(message: str) -> None:
    print(f"obsbench: warning: {message}", file=sys.stderr)


def finite_or_null(value):
    """``value`` with every non-finite float (NaN, inf) as None: JSON has no NaN or Infinity, so the CLI's
    JSON writes them as null."""
    if isinstance(value, dict):
        return {key: finite_or_null(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [finite_or_null(item) for item in value]
    if isinstance(value, float | np.floating):
        return float(value) if np.isfinite(value) else None
    return value


def json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple | list):
        return list(value)
    return str(value)
