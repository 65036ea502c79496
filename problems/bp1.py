"""Benchmark problem 1 of the paper (eq. ``benchmark1``): T1 = ln(1 + x1 + x2), T2 = x2.

Singular at x1 + x2 = -1; the domain [-0.495, 0]^2 stops just short of the corner (-0.5, -0.5).
"""

import numpy as np

from problems.base import Array, ModelProblem, array_namespace, as_black_box


def phi(x: Array) -> Array:
    xp = array_namespace(x)
    x1, x2 = x[..., 0], x[..., 1]
    s = 1 + x1 + x2
    return xp.stack(
        [
            xp.exp(0.2 * x2 / (1 + x2)) * xp.sqrt(s) - 1 - 0.4 * x2 - 0.5 * xp.log(s),
            0.5 * xp.log(s) + 0.4 * x2,
        ],
        axis=-1,
    )


def h(x: Array) -> Array:
    return x[..., 1]


def b(y: Array) -> Array:
    xp = array_namespace(y)
    return xp.stack([0.2 * y / (1 + y) - 0.3 * y, 0 * y], axis=-1)


def T(x: Array) -> Array:
    xp = array_namespace(x)
    return xp.stack([xp.log(1 + x[..., 0] + x[..., 1]), x[..., 1]], axis=-1)


def T_inverse(z: Array) -> Array:
    xp = array_namespace(z)
    return xp.stack([xp.exp(z[..., 0]) - z[..., 1] - 1, z[..., 1]], axis=-1)


SCHEDULE = tuple(
    [round(-0.1 * k, 10) for k in range(1, 5)]
    + [round(-0.4 - 0.01 * k, 10) for k in range(1, 10)]
    + [round(-0.49 - 0.001 * k, 10) for k in range(1, 6)]
)

BP1 = ModelProblem(
    name="bp1",
    description="paper benchmark 1: exp/sqrt/log map, y = x2, T1 = ln(1+x1+x2), T2 = x2",
    n=2,
    A=np.array([[0.5, 0.3], [0.5, 0.4]]),
    domain_lower=-0.495,
    greedy_schedule=SCHEDULE,
    observer_initial_state=(-0.495, 0.35),  # the paper's Fig. 5d run
    observer_analytic_start=(0.0, 0.0),
    notes="A's eigenvalues are 0.8405 and 0.0595 (the paper prints 0.0515); nearly resonant at degree 4",
    phi=phi, h=h, b=b, T=T, T_inverse=T_inverse,  # the maps
)  # fmt: skip

PROBLEMS = (BP1, as_black_box(BP1))
