"""Problem contracts: a system x+ = Phi(x), y = h(x), and the observer design (A, b) for it.

Conventions for the maps a model problem declares: they compute with the namespace of their argument,
``xp = array_namespace(x)`` (the Python array API: ``xp.exp``, ``xp.log``, ``xp.sqrt``, ``xp.sin``, ``xp.stack(...,
axis=-1)``, arithmetic), so that the same code gives the suite's numbers on float64 numpy arrays and the Taylor
coefficients the power series and the linearization take on jets (suite.core.taylor), and the observer's
autograd on torch tensors. States are arrays of shape (..., n) indexed as ``x[..., i]``; outputs y have shape
(...); ``b`` maps shape (...) to (..., n). Maps written with torch functions are still taken with
``torch_maps=True`` (they cost every command the torch import).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from suite.core.arrays import array_namespace
from suite.core.box import Box, schedule_boxes
from suite.core.errors import ConfigError, NonFiniteMapError

__all__ = ["Array", "ArrayMap", "BlackBoxProblem", "ModelProblem", "ProblemBase", "array_namespace", "as_black_box"]

# what a model problem's map receives and returns: a numpy array, a Taylor jet or a torch tensor of one shape
Array = Any
ArrayMap = Callable[[np.ndarray], np.ndarray]
# a preimage x of y counts as found where |Phi(x) - y| <= this times (1 + |y|) (max-norms): 2^-40, well above the
# rounding of one Phi evaluation and far below the accuracy any solver reaches
BACKWARD_TOLERANCE = 2.0**-40
NEWTON_ITERATIONS = 60


def _as_matrix(problem: str, name: str, value, n: int) -> np.ndarray:
    try:
        matrix = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"problem {problem!r}: matrix {name} must be an {n}x{n} array of numbers") from None
    if matrix.shape != (n, n):
        raise ConfigError(f"problem {problem!r}: matrix {name} must be {n}x{n} (n = {n}), got shape {matrix.shape}")
    return matrix


@dataclass(frozen=True, eq=False)
class ProblemBase:
    """What every problem has: a name, the state dimension, the design matrix A and the domain box."""

    name: str
    description: str
    n: int
    A: np.ndarray
    # the shorthand for the domain [a, 0]^n (the paper's domains); or give ``domain``
    domain_lower: float | None = None
    # the nested domains of the greedy PINNs, ending at the domain: each entry a scale s in (0, 1] of the domain,
    # a box ((lo, hi) per axis), or with ``domain_lower`` the lower corner a < 0 of [a, 0]^n (suite.core.box)
    greedy_schedule: tuple = ()
    notes: str = ""
    # the paper's observer experiment: the true initial state, and where the analytic observer's estimate starts
    observer_initial_state: tuple[float, ...] = ()
    observer_analytic_start: tuple[float, ...] = ()
    # the registered problem this one is another form of (a simulator wrapping a model problem), if any: the
    # pipeline runs a solver that does not take the model form on it, and the contract tests compare the two
    model_form: str = ""
    # the domain as one (lower, upper) pair per axis, any box containing the origin: ((-0.8, 0.8), (-0.8, 0.8))
    domain: tuple = ()
    # what the two above describe, checked: the domain box and the greedy schedule's boxes (set on construction)
    box: Box = field(init=False, repr=False)
    greedy_boxes: tuple[Box, ...] = field(init=False, repr=False)

    kind = "abstract"

    def __post_init__(self) -> None:
        if not isinstance(self.n, int) or self.n < 1:
            raise ConfigError(f"problem {self.name!r}: n must be a positive integer, got {self.n!r}")
        for label in ("observer_initial_state", "observer_analytic_start"):
            value = getattr(self, label)
            if value and len(value) != self.n:
                raise ConfigError(f"problem {self.name!r}: {label} must have n = {self.n} coordinates, got {value}")
        object.__setattr__(self, "A", _as_matrix(self.name, "A", self.A, self.n))
        object.__setattr__(self, "box", self._domain_box())
        try:
            stages = schedule_boxes(self.box, tuple(self.greedy_schedule), "greedy_schedule")
        except ConfigError as error:
            raise ConfigError(f"problem {self.name!r}: {error}") from None
        object.__setattr__(self, "greedy_boxes", stages)

    def _domain_box(self) -> Box:
        given = {"domain": bool(self.domain), "domain_lower": self.domain_lower is not None}
        if not any(given.values()):
            raise ConfigError(
                f"problem {self.name!r}: give its domain, as domain=((lo_1, hi_1), ...) (a box containing the "
                "origin) or as domain_lower=a for [a, 0]^n"
            )
        if all(given.values()):
            raise ConfigError(
                f"problem {self.name!r}: give domain or domain_lower, not both (domain_lower=a is the shorthand for "
                "domain=((a, 0),) * n)"
            )
        if self.domain:
            return Box.of(self.domain, self.n, f"problem {self.name!r}: domain")
        try:
            lower = float(self.domain_lower)
        except (TypeError, ValueError):
            lower = float("nan")
        if not lower < 0:
            raise ConfigError(
                f"problem {self.name!r}: domain_lower must be negative (it is the shorthand for the domain "
                f"[a, 0]^n), got {self.domain_lower!r}; give domain=((lo, hi), ...) for any other box"
            )
        return Box.corner(lower, self.n)

    # The numpy-level interface every solver, the observer and the metrics use.
    def step(self, x: np.ndarray) -> np.ndarray:
        """Phi at points (P, n), refusing points where it is not finite."""
        with np.errstate(all="ignore"):
            images = self._raw_step(x)
        self.require_finite(x, images=images)
        return images

    def output(self, x: np.ndarray) -> np.ndarray:
        return self._raw_output(x)

    def injection(self, y: np.ndarray) -> np.ndarray:
        return self._raw_injection(y)

    def reference_T(self, x: np.ndarray) -> np.ndarray | None:
        """The closed-form T at points (P, n), or None where the problem has none."""
        return None

    @property
    def has_reference(self) -> bool:
        return False

    def require_finite(
        self, points: np.ndarray, *, where: str = "the requested points", images: np.ndarray | None = None
    ) -> None:
        """Refuse points at which Phi, h or b(h) is not finite, naming the first such point (``images``: Phi at
        the points, where the caller has it already)."""
        points = np.atleast_2d(np.asarray(points, dtype=np.float64))
        with np.errstate(all="ignore"):
            checks = (
                ("Phi", (lambda p: images) if images is not None else self._raw_step),
                ("h", self._raw_output),
                ("b(h)", lambda p: self._raw_injection(self._raw_output(p))),
            )
            for label, function in checks:
                values = np.asarray(function(points), dtype=np.float64).reshape(len(points), -1)
                bad = ~np.all(np.isfinite(values), axis=1)
                if bad.any():
                    point = points[np.argmax(bad)]
                    raise NonFiniteMapError(
                        f"problem {self.name!r}: {label} is not finite at x = {tuple(float(v) for v in point)} "
                        f"({int(bad.sum())} of {len(points)} points of {where}); shrink the domain "
                        f"({self.box.text()}) so that it stays where {label} is defined"
                    )

    def _raw_step(self, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    @property
    def can_step_back(self) -> bool:
        """Whether :meth:`step_back` can invert Phi: a declared inverse, or (model problems) Newton on Phi."""
        return False

    def step_back(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Phi^-1 at points (P, n): (the preimages, a mask of the points where the inverse was found, finite and
        verified: |Phi(preimage) - x| <= BACKWARD_TOLERANCE (1 + |x|), max-norm). Refused where the problem gives
        no way back."""
        raise ConfigError(
            f"problem {self.name!r} declares no inverse of Phi (phi_inverse for a model problem, simulate_backward "
            "for a simulator): simulate it forward only"
        )

    def _verified(self, x: np.ndarray, preimages: np.ndarray) -> np.ndarray:
        """The mask of preimages that are finite and that Phi maps back onto x."""
        with np.errstate(all="ignore"):
            finite = np.all(np.isfinite(preimages), axis=1)
            images = np.full_like(x, np.nan)
            if finite.any():
                images[finite] = self._raw_step(preimages[finite])
            gap = np.max(np.abs(images - x), axis=1)
            return finite & (gap <= BACKWARD_TOLERANCE * (1 + np.max(np.abs(x), axis=1)))

    def _raw_output(self, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _raw_injection(self, y: np.ndarray) -> np.ndarray:
        raise NotImplementedError


@dataclass(frozen=True, eq=False)
class ModelProblem(ProblemBase):
    """A problem whose equations are known: Phi, h, b (and T, T^-1 where known) as maps on the array namespace."""

    phi: Callable[[Array], Array] = field(default=None, repr=False)
    h: Callable[[Array], Array] = field(default=None, repr=False)
    b: Callable[[Array], Array] = field(default=None, repr=False)
    T: Callable[[Array], Array] | None = field(default=None, repr=False)
    T_inverse: Callable[[Array], Array] | None = field(default=None, repr=False)
    # Phi^-1 in closed form, where known (the trajectory regression's backward data); without it Phi is inverted
    # by Newton's method on its autograd Jacobian
    phi_inverse: Callable[[Array], Array] | None = field(default=None, repr=False)
    # True for maps written with torch functions (torch.exp, torch.stack(..., dim=-1)): the numbers are then
    # computed on float64 tensors, and every command that builds the problem imports torch
    torch_maps: bool = False

    kind = "model"

    def __post_init__(self) -> None:
        super().__post_init__()
        for label in ("phi", "h", "b"):
            if not callable(getattr(self, label)):
                raise ConfigError(f"model problem {self.name!r} needs a callable {label}")
        if self.phi_inverse is not None and not callable(self.phi_inverse):
            raise ConfigError(f"model problem {self.name!r}: phi_inverse must be a callable (or left out)")
        if not isinstance(self.torch_maps, bool):
            raise ConfigError(f"model problem {self.name!r}: torch_maps must be True or False, got {self.torch_maps!r}")

    def evaluate(self, label: str, values: np.ndarray) -> np.ndarray:
        """The map ``label`` (phi, h, b, T or T_inverse) at float64 values, as a float64 numpy array."""
        function = getattr(self, label)
        values = np.asarray(values, dtype=np.float64)
        if self.torch_maps:
            import torch

            with torch.no_grad():
                return function(torch.as_tensor(values, dtype=torch.float64)).numpy()
        try:
            return np.asarray(function(values), dtype=np.float64)
        except TypeError as error:
            if "Tensor" not in str(error):
                raise
            raise ConfigError(
                f"problem {self.name!r}: its {label} calls torch functions ({error}); write it on the array "
                "namespace (xp = array_namespace(x); xp.exp, xp.stack(..., axis=-1)) or declare torch_maps=True"
            ) from None

    def _raw_step(self, x: np.ndarray) -> np.ndarray:
        return self.evaluate("phi", x)

    @property
    def can_step_back(self) -> bool:
        return True

    def step_back(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=np.float64)
        with np.errstate(all="ignore"):
            preimages = self.evaluate("phi_inverse", x) if self.phi_inverse is not None else self._newton_back(x)
        return preimages, self._verified(x, preimages)

    def phi_jacobian(self, x: np.ndarray) -> np.ndarray:
        """dPhi/dx at points (P, n) -> (P, n, n), by autograd through the model's maps on torch tensors (every
        point's rows are independent, so one backward pass per component gives all points' rows)."""
        import torch

        with torch.enable_grad():
            points = torch.as_tensor(np.asarray(x, dtype=np.float64)).clone().requires_grad_(True)
            images = self.phi(points)
            rows = [
                torch.autograd.grad(images[:, i].sum(), points, retain_graph=i < self.n - 1)[0] for i in range(self.n)
            ]
        return torch.stack(rows, dim=1).numpy()

    def _newton_back(self, y: np.ndarray) -> np.ndarray:
        """Phi^-1(y) by Newton's method from x = y, each step halved until |Phi(x) - y| falls (at most 30 times);
        points where it fails keep their last iterate (``step_back``'s check then drops them)."""
        x = y.copy()
        gap = self._raw_step(x) - y
        for _ in range(NEWTON_ITERATIONS):
            size = np.max(np.abs(gap), axis=1)
            active = np.isfinite(size) & (size > BACKWARD_TOLERANCE * 2.0**-8 * (1 + np.max(np.abs(y), axis=1)))
            if not active.any():
                break
            jacobian = self.phi_jacobian(x[active])
            solvable = np.isfinite(jacobian).all(axis=(1, 2)) & (np.abs(np.linalg.det(jacobian)) > 0)
            index = np.flatnonzero(active)[solvable]
            if not len(index):
                break
            step = np.linalg.solve(jacobian[solvable], gap[index][..., None])[..., 0]
            length = np.ones(len(index))
            for _ in range(30):
                trial = x[index] - length[:, None] * step
                trial_gap = self._raw_step(trial) - y[index]
                better = np.max(np.abs(trial_gap), axis=1) < size[index]
                if better.all():
                    break
                length = np.where(better, length, length / 2)
            x[index], gap[index] = trial, trial_gap
        return x

    def _raw_output(self, x: np.ndarray) -> np.ndarray:
        return self.evaluate("h", x)

    def _raw_injection(self, y: np.ndarray) -> np.ndarray:
        return self.evaluate("b", y)

    @property
    def has_reference(self) -> bool:
        return self.T is not None

    def reference_T(self, x: np.ndarray) -> np.ndarray | None:
        return None if self.T is None else self.evaluate("T", x)


@dataclass(frozen=True, eq=False)
class BlackBoxProblem(ProblemBase):
    """A problem known only through a simulator: numpy callables, no derivatives, no closed forms.

    ``reference`` is used for scoring only (error tables); solvers never see it.
    """

    simulate: ArrayMap = field(default=None, repr=False)
    measure: ArrayMap = field(default=None, repr=False)
    b_numpy: ArrayMap = field(default=None, repr=False)
    reference: ArrayMap | None = field(default=None, repr=False)
    # the simulator run backwards, where it can be (numpy: (..., n) -> (..., n), Phi^-1): the trajectory
    # regression's backward data; without it that family simulates forward only
    simulate_backward: ArrayMap | None = field(default=None, repr=False)
    # how far its simulator's Phi may be from its model form's (the registered ``model_form``), in max |.|
    # over the domain: 0 where both are one function (as_black_box), the integration error of the model's
    # discretisation where the simulator integrates a continuous-time system (problems/duffing.py)
    model_form_tolerance: float = 0.0

    kind = "black-box"

    def __post_init__(self) -> None:
        super().__post_init__()
        for label in ("simulate", "measure", "b_numpy"):
            if not callable(getattr(self, label)):
                raise ConfigError(f"black-box problem {self.name!r} needs a callable {label}")

    def _raw_step(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self.simulate(np.asarray(x, dtype=np.float64)), dtype=np.float64)

    @property
    def can_step_back(self) -> bool:
        return self.simulate_backward is not None

    def step_back(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.simulate_backward is None:
            return super().step_back(x)
        x = np.asarray(x, dtype=np.float64)
        with np.errstate(all="ignore"):
            preimages = np.asarray(self.simulate_backward(x), dtype=np.float64)
        return preimages, self._verified(x, preimages)

    def _raw_output(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self.measure(np.asarray(x, dtype=np.float64)), dtype=np.float64)

    def _raw_injection(self, y: np.ndarray) -> np.ndarray:
        return np.asarray(self.b_numpy(np.asarray(y, dtype=np.float64)), dtype=np.float64)

    @property
    def has_reference(self) -> bool:
        return self.reference is not None

    def reference_T(self, x: np.ndarray) -> np.ndarray | None:
        return None if self.reference is None else np.asarray(self.reference(np.asarray(x, float)), float)


def as_black_box(problem: ModelProblem, *, name: str = "", description: str = "") -> BlackBoxProblem:
    """The same maps behind a numpy simulator interface (no derivatives, no closed forms to solvers), named
    ``<name>-bb`` unless ``name`` is given."""
    name = name or f"{problem.name}-bb"
    description = description or f"{problem.name} behind a numpy simulator (black-box form)"

    def simulate(x: np.ndarray) -> np.ndarray:
        return problem.evaluate("phi", x)

    def measure(x: np.ndarray) -> np.ndarray:
        return problem.evaluate("h", x)

    def b_numpy(y: np.ndarray) -> np.ndarray:
        return problem.evaluate("b", y)

    def simulate_backward(x: np.ndarray) -> np.ndarray:
        return problem.evaluate("phi_inverse", x)

    return BlackBoxProblem(
        name=name,
        description=description,
        n=problem.n,
        A=problem.A,
        domain_lower=problem.domain_lower,
        domain=problem.domain,
        greedy_schedule=problem.greedy_schedule,
        notes=problem.notes,
        observer_initial_state=problem.observer_initial_state,
        observer_analytic_start=problem.observer_analytic_start,
        simulate=simulate,
        measure=measure,
        b_numpy=b_numpy,
        reference=problem.reference_T if problem.T is not None else None,
        simulate_backward=simulate_backward if problem.phi_inverse is not None else None,
        model_form=problem.name,
    )
