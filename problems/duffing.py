"""A sampled continuous-time system: the damped Duffing oscillator, known as a simulator and as a model.

    dx1/dt = x2,    dx2/dt = -x1 - c x2 - x1^3        (c = 0.5: damped, hardening; the origin is stable)

sampled every DELTA = 0.1 time units, measured y = x1. There is no closed-form T.

* ``duffing-bb``, the black-box form, is what a user with only a simulator has: scipy's ``solve_ivp``
  (DOP853, rtol 1e-12, atol 1e-14) over one sampling period, for all points at once.
* ``duffing``, the model form, is the same flow map by ``SUBSTEPS`` classical Runge-Kutta steps of DELTA /
  SUBSTEPS, written on the array namespace: polynomial arithmetic only, so the power series expands it. Its
  one-period error against the flow is about 1e-10 (RK4's local error (DELTA/SUBSTEPS)^5 per substep); the
  contract tests hold the two forms together to 1e-8.

The observer: A = diag(0.5, 0.6) (A's eigenvalues are far from those of dPhi(0), exp(DELTA * (-0.25 +- 0.968i)),
|.| = 0.975, and from their products), b(y) = (y, y).
"""

import numpy as np

from problems.base import Array, BlackBoxProblem, ModelProblem, array_namespace

DAMPING = 0.5
DELTA = 0.1
SUBSTEPS = 10
A = np.diag([0.5, 0.6])
DOMAIN_LOWER = -1.0
SCHEDULE = (-0.25, -0.5, -0.75, -1.0)


def vector_field(x: Array) -> Array:
    xp = array_namespace(x)
    x1, x2 = x[..., 0], x[..., 1]
    return xp.stack([x2, -x1 - DAMPING * x2 - x1 * x1 * x1], axis=-1)


def phi(x: Array) -> Array:
    """SUBSTEPS classical RK4 steps over one sampling period."""
    step = DELTA / SUBSTEPS
    for _ in range(SUBSTEPS):
        k1 = vector_field(x)
        k2 = vector_field(x + (0.5 * step) * k1)
        k3 = vector_field(x + (0.5 * step) * k2)
        k4 = vector_field(x + step * k3)
        x = x + (step / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def h(x: Array) -> Array:
    return x[..., 0]


def b(y: Array) -> Array:
    xp = array_namespace(y)
    return xp.stack([y, y], axis=-1)


def _field_numpy(_t: float, flat: np.ndarray) -> np.ndarray:
    x = flat.reshape(-1, 2)
    return np.stack([x[:, 1], -x[:, 0] - DAMPING * x[:, 1] - x[:, 0] ** 3], axis=-1).ravel()


def simulate(x: np.ndarray) -> np.ndarray:
    """The flow over one sampling period, all points in one solve_ivp call (shape (..., 2) -> (..., 2))."""
    x = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(x)):  # solve_ivp refuses non-finite states: a diverged trajectory stays so
        out = np.full_like(x, np.nan)
        good = np.all(np.isfinite(x), axis=-1)
        if np.any(good):
            out[good] = simulate(x[good])
        return out
    flat = x.reshape(-1, 2)
    if flat.size == 0:
        return x.copy()
    import scipy.integrate  # here, not at the top: it costs every command 0.16 s of CPU at start-up

    solution = scipy.integrate.solve_ivp(
        _field_numpy, (0.0, DELTA), flat.ravel(), method="DOP853", rtol=1e-12, atol=1e-14
    )
    if not solution.success:
        return np.full_like(x, np.nan)
    return solution.y[:, -1].reshape(x.shape)


def measure(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)[..., 0]


def b_numpy(y: np.ndarray) -> np.ndarray:
    y = np.asarray(y, dtype=np.float64)
    return np.stack([y, y], axis=-1)


COMMON = {
    "n": 2,
    "A": A,
    "domain_lower": DOMAIN_LOWER,
    "greedy_schedule": SCHEDULE,
    "observer_initial_state": (-0.8, -0.3),
    "notes": "no closed-form T: scored by the functional-equation residual and the observer's error",
}

PROBLEMS = (
    ModelProblem(
        name="duffing",
        description="damped Duffing oscillator sampled every 0.1 (10 RK4 substeps); no closed-form T",
        phi=phi,
        h=h,
        b=b,
        **COMMON,
    ),
    BlackBoxProblem(
        name="duffing-bb",
        description="damped Duffing oscillator sampled every 0.1 by scipy solve_ivp (DOP853): a simulator only",
        simulate=simulate,
        measure=measure,
        b_numpy=b_numpy,
        model_form="duffing",
        model_form_tolerance=1e-8,
        **COMMON,
    ),
)
