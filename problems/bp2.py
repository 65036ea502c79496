"""Benchmark problem 2 of the paper (eq. ``Benchmark2``, from Xiao et al. 2003).

x2 is an unknown constant; F has the eigenvalue 1 on the unit circle, so the problem is admitted by
the Siegel-type condition, not the Poincare one. T1 = s + 0.9 x2, T2 = 2.5 (s + x2), s = x1/(1+x1).
"""

import numpy as np

from problems.base import Array, ModelProblem, array_namespace, as_black_box


def phi(x: Array) -> Array:
    xp = array_namespace(x)
    x1, x2 = x[..., 0], x[..., 1]
    q = 0.5 * x1 / (1 + x1)
    return xp.stack([(q - 0.9 * x2) / (1 - q + 0.9 * x2), x2 + 0 * x1], axis=-1)


def phi_inverse(x: Array) -> Array:
    """Phi^-1: with u = Phi_1 and c = 0.9 x2, q = c + u / (1 + u) and x1 = 2q / (1 - 2q) (x2 is kept)."""
    xp = array_namespace(x)
    u, x2 = x[..., 0], x[..., 1]
    q = 0.9 * x2 + u / (1 + u)
    return xp.stack([2 * q / (1 - 2 * q), x2 + 0 * u], axis=-1)


def h(x: Array) -> Array:
    return x[..., 0]


def b(y: Array) -> Array:
    xp = array_namespace(y)
    s = y / (1 + y)
    return xp.stack([0.5 * s, s], axis=-1)


def T(x: Array) -> Array:
    xp = array_namespace(x)
    s = x[..., 0] / (1 + x[..., 0])
    return xp.stack([s + 0.9 * x[..., 1], 2.5 * (s + x[..., 1])], axis=-1)


def T_inverse(z: Array) -> Array:
    xp = array_namespace(z)
    s = 10 * z[..., 0] - 3.6 * z[..., 1]
    return xp.stack([s / (1 - s), 4 * z[..., 1] - 10 * z[..., 0]], axis=-1)


SCHEDULE = tuple([round(-0.1 * k, 10) for k in range(1, 9)] + [round(-0.8 - 0.01 * k, 10) for k in range(1, 12)])

BP2 = ModelProblem(
    name="bp2",
    description="paper benchmark 2: rational map with a constant unknown x2, y = x1",
    n=2,
    A=np.array([[0.0, 0.0], [0.0, 0.1]]),
    domain_lower=-0.91,
    greedy_schedule=SCHEDULE,
    # the paper gives only the analytic observer's start (1, -0.4) for its Fig. 9; the true initial state is
    # not printed, so this one is ours: x2 is constant and x1 settles at a fixed point that lies in the
    # domain only for x2 >= 0 (x2 = -0.4 sends x1 to 2.57); at x2 = -0.1 it settles at 0.22, just outside
    observer_initial_state=(-0.9, -0.1),
    observer_analytic_start=(1.0, -0.4),
    notes="F's eigenvalue 1 lies on the unit circle: admitted by the Siegel-type condition",
    phi=phi, h=h, b=b, T=T, T_inverse=T_inverse, phi_inverse=phi_inverse,  # the maps
)  # fmt: skip

PROBLEMS = (BP2, as_black_box(BP2))
