"""The observers under measurement noise and from initial states outside the training domain.

Every estimator (the KKL observer with each map, and the Kalman filters) is fed the same outputs
y + sigma * N(0, 1) for a given noise seed (``suite.observer.add_noise``), from two sets of initial states:
an equispaced grid over the domain ("inside") and the points of the same grid over the domain widened by
``outside_margin`` widths on each side that lie outside the domain ("outside": where learned maps
extrapolate). The score of a run is the steady error of each trajectory (its largest estimation error over
the horizon's last ``STEADY_TAIL`` steps), its median over the set's trajectories along which the system
stays finite; tables give its median and 5th/95th percentiles over noise seeds.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from problems.base import ProblemBase
from suite.core.errors import ConfigError, require_integer
from suite.core.grids import equispaced_grid
from suite.filter_kinds import FILTER_TITLES
from suite.kalman import KalmanOptions, run_filter
from suite.observer import NewtonOptions, check_noise, estimation_error, run_observer, steady_errors

STARTS = ("inside the domain", "outside the domain")


def initial_states(problem: ProblemBase, points_per_axis: int, outside_margin: float) -> dict[str, np.ndarray]:
    """The two sets of initial states (see the module's docstring)."""
    require_integer("points_per_axis", points_per_axis)
    if not (math.isfinite(outside_margin) and outside_margin > 0):
        raise ConfigError(f"outside_margin must be a finite number > 0 (domain widths), got {outside_margin!r}")
    inside = equispaced_grid(problem.box, points_per_axis)
    wide = equispaced_grid(problem.box.widened(outside_margin), points_per_axis)
    out = wide[~problem.box.contains(wide)]
    return dict(zip(STARTS, (inside, out)))


def robustness_study(
    problem: ProblemBase,
    maps: Mapping[str, Callable],
    filters: Sequence[str],
    *,
    noise_levels: Sequence[float],
    noise_seeds: int,
    points_per_axis: int = 3,
    outside_margin: float = 0.5,
    horizon: int = 60,
    inverse: NewtonOptions = NewtonOptions(),
    kalman: KalmanOptions = KalmanOptions(),
    root_seed: int = 0,
) -> pd.DataFrame:
    """One row per (estimator, start set, noise level, noise seed): the median steady error, the trajectories
    scored and those left out because the system itself is not finite along them.

    Per noise level every estimator runs once on all seeds' trajectories together (the initial states
    repeated per seed), fed the same noisy outputs: one generator seeded by (root_seed, level index) draws
    them, so the noise does not depend on the estimator. A noiseless level runs one seed (it is
    deterministic). The filters assume the injected variance (R = sigma^2) where sigma > 0."""
    require_integer("noise_seeds", noise_seeds)
    for sigma in noise_levels:
        check_noise(sigma)
    sets = initial_states(problem, points_per_axis, outside_margin)
    base = np.concatenate(list(sets.values()))
    base_labels = np.repeat(list(sets), [len(v) for v in sets.values()])

    def observer(mapping):
        def estimate(states, sigma, seed):
            run = run_observer(
                problem, mapping, states, horizon, options=inverse, noise=sigma, noise_seed=seed, exact_reference=False
            )
            return run.x, run.x_hat

        return estimate

    def kalman_filter(kind):
        def estimate(states, sigma, seed):
            options = dataclasses.replace(kalman, measurement_noise=sigma**2) if sigma > 0 else kalman
            run = run_filter(problem, kind, states, horizon, options=options, noise=sigma, noise_seed=seed)
            return run.x, run.x_hat

        return estimate

    estimators = {f"KKL, {name}": observer(mapping) for name, mapping in maps.items()}
    estimators |= {FILTER_TITLES[kind]: kalman_filter(kind) for kind in filters}
    rows = []
    for level, sigma in enumerate(noise_levels):
        seeds = noise_seeds if sigma > 0 else 1
        states = np.tile(base, (seeds, 1))
        seed_of = np.repeat(np.arange(seeds), len(base))
        labels = np.tile(base_labels, seeds)
        generator_seed = int(np.random.SeedSequence([root_seed, level]).generate_state(1)[0])
        for name, estimate in estimators.items():
            x, x_hat = estimate(states, float(sigma), generator_seed)
            steady = steady_errors(estimation_error(x_hat, x))
            finite = np.all(np.isfinite(x), axis=(0, 2))
            for seed in range(seeds):
                for start in sets:
                    members = (seed_of == seed) & (labels == start)
                    chosen = members & finite
                    rows.append(
                        {
                            "problem": problem.name,
                            "estimator": name,
                            "start": start,
                            "noise": float(sigma),
                            "seed": seed,
                            "median_steady_error": float(np.median(steady[chosen])) if chosen.any() else math.nan,
                            "trajectories": int(chosen.sum()),
                            "system_non_finite": int((members & ~finite).sum()),
                        }
                    )
    return pd.DataFrame(rows)


def percentile(values: np.ndarray, q: float) -> float:
    """numpy's linear percentile, except that between two infinite errors it is infinite (not inf - inf)."""
    values = np.asarray(values, dtype=np.float64)
    low, high = np.percentile(values, q, method="lower"), np.percentile(values, q, method="higher")
    if np.isinf(low) and np.isinf(high):
        return float(low)
    return float(np.percentile(values, q))


def summarize(frame: pd.DataFrame) -> pd.DataFrame:
    """Per (problem, estimator, start set, noise level): the median and 5th/95th percentiles over seeds."""
    rows = []
    for key, group in frame.groupby(["problem", "estimator", "start", "noise"], sort=False):
        values = group["median_steady_error"].to_numpy()
        values = values[~np.isnan(values)]
        stats = [percentile(values, q) if len(values) else math.nan for q in (50, 5, 95)]
        columns = dict(zip(["problem", "estimator", "start", "noise"], key))
        rows.append(columns | dict(zip(["median", "p5", "p95"], stats)) | {"seeds": len(group)})
    return pd.DataFrame(rows)
