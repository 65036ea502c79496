"""A learned inverse: a decoder network T_hat* with T_hat*(T_hat(x)) = x, the KKL-learning codes' alternative to
inverting T_hat by Newton's method at every step of the observer.

After a map T_hat is trained, ``fit_decoder`` fits a network z -> x (the PINNs' network family, ``widths`` wide)
on the pairs (T_hat(x_i), x_i) over a Chebyshev-Lobatto grid of the domain (its edges included, where T_hat is
steepest), or on given pairs (for ``kkl-regression``, its own (z, x) data), by the suite's batched
Levenberg-Marquardt on the regression residual with the compiled kernel's exact Jacobian (the points are the
z_i, A = 0, the forcing x_i), pinned at T_hat*(0) = 0. Its linear part is held at the inverse of T_hat's
Jacobian at 0, so the network learns what the linearisation misses. The observer then estimates
x_hat = T_hat*(z) in one evaluation per step: no iterations, no failure to converge, and no guarantee either where
z leaves the set the decoder saw (states outside the domain, or near T's singular set).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from solvers.levenberg_marquardt import LMOptions, levenberg_marquardt
from solvers.network import Architecture, NetworkMap
from solvers.pinn import LossRows, single_threaded
from suite.core.box import Box
from suite.core.errors import ConfigError
from suite.core.grids import box_grid, lobatto_nodes


@dataclass(frozen=True)
class DecoderOptions:
    widths: tuple[int, ...] = (10, 10)
    points_per_axis: int | None = None  # None: about TARGET_POINTS in all (25 per axis in 2-D, 9 in 3-D)
    iterations: int = 400
    seed: int = 0

    def per_axis(self, n: int) -> int:
        return self.points_per_axis or max(3, round(TARGET_POINTS ** (1 / n)))


TARGET_POINTS = 625  # a decoder's LM costs ~ points x parameters^2 per iteration: the same budget in every dimension


def _jacobian_at_zero(T_hat: Callable, n: int, step: float = 1e-6) -> np.ndarray:
    """dT_hat/dx(0) by central differences (every map evaluates on numpy arrays)."""
    columns = []
    for i in range(n):
        e = np.zeros((1, n))
        e[0, i] = step
        columns.append((np.asarray(T_hat(e)) - np.asarray(T_hat(-e)))[0] / (2 * step))
    return np.stack(columns, axis=-1)


def fit_decoder(
    T_hat: Callable,
    domain: Box,
    options: DecoderOptions = DecoderOptions(),
    pairs: tuple[np.ndarray, np.ndarray] | None = None,
) -> NetworkMap:
    """A decoder of ``T_hat`` on ``domain`` (or on ``pairs`` = (z, x)); see the module's docstring."""
    n = domain.n
    if pairs is None:
        x = box_grid(domain, options.per_axis(n), lobatto_nodes)
        z = np.asarray(T_hat(x), dtype=np.float64)
    else:
        z, x = (np.asarray(values, dtype=np.float64) for values in pairs)
    finite = np.all(np.isfinite(z), axis=1) & np.all(np.isfinite(x), axis=1)
    z, x = z[finite], x[finite]
    jacobian = _jacobian_at_zero(T_hat, n)
    try:
        linear = np.linalg.inv(jacobian)
    except np.linalg.LinAlgError:
        raise ConfigError("T_hat's Jacobian at 0 is singular: no decoder has a linear part to start from") from None
    architecture = Architecture(n, options.widths, "sigmoid", tuple(map(tuple, linear)))
    if len(z) * n < architecture.parameter_count:
        raise ConfigError(f"{len(z)} pairs are too few for a decoder of {architecture.parameter_count} parameters")
    kernel = LossRows(z, z, x, np.zeros((n, n)), linear, (1.0, 1.0, 0.0)).kernel(architecture)
    theta = torch.as_tensor(architecture.initial_parameters(options.seed, "glorot")[None])
    with single_threaded():
        result = levenberg_marquardt(
            theta, kernel.residual_and_normal_equations, LMOptions(max_iterations=options.iterations)
        )
    return NetworkMap(architecture, np.asarray(result.theta[0]))
