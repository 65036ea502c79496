"""A three-state problem built by conjugation, so that T is known in closed form.

Choose z = T(x) = (x1, x2 + x1^2/2, ln(1 + x2 + x3)), observer dynamics z+ = A z + b(y) with y = x1,
and define Phi = T^-1(A T(x) + b(h(x))). Then T solves T(Phi(x)) = A T(x) + b(h(x)) exactly.
T is singular on x2 + x3 = -1; the domain [-0.45, 0]^3 keeps 1 + x2 + x3 >= 0.1.
"""

import numpy as np

from problems.base import Array, ModelProblem, array_namespace, as_black_box

A = np.array([[0.6, 0.5, 0.0], [0.0, 0.45, 0.5], [0.0, 0.0, 0.2]])


def T(x: Array) -> Array:
    xp = array_namespace(x)
    x1, x2, x3 = x[..., 0], x[..., 1], x[..., 2]
    return xp.stack([x1, x2 + 0.5 * x1 * x1, xp.log(1 + x2 + x3)], axis=-1)


def T_inverse(z: Array) -> Array:
    xp = array_namespace(z)
    z1, z2, z3 = z[..., 0], z[..., 1], z[..., 2]
    x2 = z2 - 0.5 * z1 * z1
    return xp.stack([z1, x2, xp.exp(z3) - 1 - x2], axis=-1)


def h(x: Array) -> Array:
    return x[..., 0]


def b(y: Array) -> Array:
    xp = array_namespace(y)
    return xp.stack([-0.3 * y, 0.2 * xp.sin(y), 0.1 * y / (1 + y)], axis=-1)


def phi(x: Array) -> Array:
    xp = array_namespace(x)
    z = T(x)
    a = [[float(v) for v in row] for row in A]
    injected = b(h(x))
    z_next = [sum(a[i][j] * z[..., j] for j in range(3)) + injected[..., i] for i in range(3)]
    return T_inverse(xp.stack(z_next, axis=-1))


TRI3 = ModelProblem(
    name="tri3",
    description="n = 3 problem conjugate to linear observer dynamics; closed-form T and T^-1",
    n=3,
    A=A,
    domain_lower=-0.45,
    greedy_schedule=(-0.1, -0.2, -0.3, -0.4, -0.45),
    phi=phi, h=h, b=b, T=T, T_inverse=T_inverse,  # the maps
)  # fmt: skip

PROBLEMS = (TRI3, as_black_box(TRI3))
