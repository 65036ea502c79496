"""Per-repeat seeds derived from one root seed and the names of what is run, never from task order."""

from __future__ import annotations

import hashlib

import numpy as np


def _name_words(name: str) -> list[int]:
    digest = hashlib.sha256(name.encode("utf-8")).digest()
    return [int.from_bytes(digest[i : i + 4], "little") for i in range(0, 16, 4)]


def repeat_seed(root_seed: int, problem: str, solver: str, index: int) -> int:
    """A 63-bit seed for repeat ``index`` of (problem, solver) under ``root_seed``."""
    if root_seed < 0 or index < 0:
        raise ValueError(f"root_seed and index must be >= 0, got {root_seed}, {index}")
    entropy = [root_seed, *_name_words(problem), *_name_words(solver), index]
    state = np.random.SeedSequence(entropy).generate_state(2, dtype=np.uint32)
    return int(state[0]) << 31 | int(state[1]) >> 1


def repeat_seeds(root_seed: int, problem: str, solver: str, count: int, start: int = 0) -> list[int]:
    return [repeat_seed(root_seed, problem, solver, i) for i in range(start, start + count)]


def candidate_seed(seed: int, candidate: int) -> int:
    """The initialisation seed of candidate ``candidate`` of a repeat seeded ``seed``: candidate 0 is the seed
    itself (so one candidate trains exactly what the seed alone would), the others a 63-bit hash of both."""
    if candidate == 0:
        return seed
    state = np.random.SeedSequence([seed, candidate]).generate_state(2, dtype=np.uint32)
    return int(state[0]) << 31 | int(state[1]) >> 1
