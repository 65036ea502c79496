"""A damped pendulum known only by its simulator, on the symmetric box [-0.8, 0.8]^2: a problem from outside the
package (``obsbench run --plugin examples --problem pendulum ...``).

    d(theta)/dt = omega,    d(omega)/dt = -sin(theta) - c omega        (c = 0.5: damped; the origin is stable)

sampled every DELTA = 0.1 time units by 20 classical Runge-Kutta steps (numpy, all points at once), measured
y = theta. There is no closed-form T: obsbench scores it by the functional equation's residual and the observer.
The observer: A = diag(0.5, 0.6), b(y) = (y, y), as for the built-in sampled Duffing oscillator.
"""

import numpy as np

from problems.base import BlackBoxProblem

DAMPING = 0.5
DELTA = 0.1
SUBSTEPS = 20


def vector_field(x: np.ndarray) -> np.ndarray:
    theta, omega = x[..., 0], x[..., 1]
    return np.stack([omega, -np.sin(theta) - DAMPING * omega], axis=-1)


def simulate(x: np.ndarray) -> np.ndarray:
    """The flow over one sampling period, for points of shape (..., 2)."""
    x = np.asarray(x, dtype=np.float64)
    step = DELTA / SUBSTEPS
    for _ in range(SUBSTEPS):
        k1 = vector_field(x)
        k2 = vector_field(x + 0.5 * step * k1)
        k3 = vector_field(x + 0.5 * step * k2)
        k4 = vector_field(x + step * k3)
        x = x + step / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def measure(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)[..., 0]


def injection(y: np.ndarray) -> np.ndarray:
    y = np.asarray(y, dtype=np.float64)
    return np.stack([y, y], axis=-1)


PROBLEMS = (
    BlackBoxProblem(
        name="pendulum",
        description="damped pendulum sampled every 0.1 (a numpy simulator), y = angle, on [-0.8, 0.8]^2",
        n=2,
        A=np.diag([0.5, 0.6]),
        domain=((-0.8, 0.8), (-0.8, 0.8)),
        greedy_schedule=(0.25, 0.5, 0.75, 1.0),  # boxes grown from the origin towards every face
        observer_initial_state=(0.6, -0.5),
        simulate=simulate,
        measure=measure,
        b_numpy=injection,
        notes="no closed-form T: scored by the functional-equation residual and the observer",
    ),
)
