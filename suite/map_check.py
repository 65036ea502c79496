"""The map contract checked once per repeat, wherever repeats are scored (``obsbench run``, the pipeline,
``obsbench solve``): a plug-in's map of the wrong shape or with non-finite values becomes a failed repeat with the
reason, never an "ok" row with NaN norms or a traceback."""

from __future__ import annotations

import dataclasses

import numpy as np

from solvers.base import Status
from suite.core.grids import evaluation_grid


def map_fault(problem, solution) -> str | None:
    """Why a usable repeat's map breaks the contract, as a sentence, or None: T_hat must take the (P, n) points of
    the problem's test grid to (P, n) finite values (solvers.base.Solution). Checked once per repeat, so that a
    plug-in's wrong shape is a failed repeat with its reason, never an "ok" row with NaN norms."""
    if not solution.status.usable or solution.T_hat is None:
        return None
    points = evaluation_grid(problem.box)
    try:
        with np.errstate(all="ignore"):
            values = np.asarray(solution.T_hat(points), dtype=np.float64)
    except Exception as error:
        return f"the map raised {type(error).__name__} on the test grid's points ({error})"
    if values.shape != points.shape:
        return (
            f"the map returned shape {values.shape} for {len(points)} points of {problem.name!r} (n = {problem.n}): a "
            f"map must return (P, n) = {points.shape}, one value of T per component per point; fix its output's shape"
        )
    bad = ~np.all(np.isfinite(values), axis=1)
    if bad.any():
        first = tuple(float(v) for v in points[np.argmax(bad)])
        return (
            f"the map is not finite at {int(bad.sum())} of the {len(points)} test-grid points of the domain (first "
            f"x = {first}): a usable map must be finite on its domain; report the repeat as non_finite instead"
        )
    return None


def checked(problem, solution):
    """``solution``, or where its map breaks the contract (``map_fault``) the same repeat as failed with why."""
    fault = map_fault(problem, solution)
    if fault is None:
        return solution
    return dataclasses.replace(solution, status=Status.FAILED, T_hat=None, message=fault, parameters=None)
