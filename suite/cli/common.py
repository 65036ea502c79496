"""Helpers shared by the commands: warnings on stderr, JSON for numpy values."""

from __future__ import annotations

import sys

import numpy as np


def warn(message: str) -> None:
    print(f"obsbench: warning: {message}", file=sys.stderr)


def json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple | list):
        return list(value)
    return str(value)
