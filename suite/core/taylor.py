"""Truncated multivariate Taylor arithmetic that a problem's maps run on unchanged.

A :class:`Jet` holds the Taylor coefficients, up to total degree ``order``, of an array of analytic
functions of ``n`` variables around the origin. It is an array of the Python array API: a map written on
the namespace of its argument (``xp = array_namespace(x)``, problems.base) gets :data:`JET_NAMESPACE` for a
jet, so ``problem.phi(Jet.variables(n, order))`` expands Phi with the very code that evaluates it on numpy
arrays: no series is derived by hand per problem. Maps written with torch functions expand too: a Jet
answers torch's ``__torch_function__`` protocol (torch is imported only by the maps that call it).

Univariate functions act through their Taylor series at the constant term c:
f(c + g) = sum_k f^(k)(c)/k! g^k, with g having no constant term, so g^k starts at degree k and the
sum stops at k = order (Horner's scheme, ``order`` truncated products).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache, cached_property

import numpy as np

from suite.core.lazy import lazy_module

mpmath = lazy_module("mpmath")  # imported by the first multiprecision jet (digits=...), not by float64 ones


@dataclass(frozen=True)
class MonomialBasis:
    """Monomials x^alpha with |alpha| <= order in n variables, ordered by degree then lexicographically."""

    n: int
    order: int

    @cached_property
    def exponents(self) -> np.ndarray:
        """(M, n) integer exponents."""
        rows = [alpha for d in range(self.order + 1) for alpha in _exponents_of_degree(self.n, d)]
        return np.array(rows, dtype=np.int64).reshape(-1, self.n)

    @cached_property
    def degrees(self) -> np.ndarray:
        return self.exponents.sum(axis=1)

    @property
    def size(self) -> int:
        return len(self.exponents)

    def degree_slice(self, d: int) -> slice:
        start = math.comb(self.n + d - 1, self.n) if d > 0 else 0
        return slice(start, math.comb(self.n + d, self.n))

    @cached_property
    def index(self) -> dict[tuple[int, ...], int]:
        return {tuple(int(e) for e in alpha): i for i, alpha in enumerate(self.exponents)}

    @cached_property
    def product_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pairs (i, j) with deg_i + deg_j <= order, and the index of x^(a_i + a_j) each pair's product adds to."""
        left, right, target = [], [], []
        index = self.index
        for i, a in enumerate(self.exponents):
            for j, b in enumerate(self.exponents):
                if self.degrees[i] + self.degrees[j] <= self.order:
                    left.append(i)
                    right.append(j)
                    target.append(index[tuple(int(e) for e in a + b)])
        return np.array(left), np.array(right), np.array(target)

    def evaluate(self, x: np.ndarray) -> np.ndarray:
        """Monomial values at points x of shape (P, n): returns (P, M)."""
        x = np.asarray(x, dtype=np.float64)
        return np.prod(x[:, None, :] ** self.exponents[None, :, :], axis=-1)


def _exponents_of_degree(n: int, d: int) -> list[tuple[int, ...]]:
    if n == 1:
        return [(d,)]
    return [(first, *rest) for first in range(d, -1, -1) for rest in _exponents_of_degree(n - 1, d - first)]


@cache
def basis(n: int, order: int) -> MonomialBasis:
    return MonomialBasis(n, order)


def _is_multiprecision(value: object) -> bool:
    """An mpmath number, known without importing mpmath (a float64 jet never meets one)."""
    return type(value).__module__.startswith("mpmath")


def _lib(c):
    """math for floats, mpmath for multiprecision constants."""
    return mpmath if _is_multiprecision(c) else math


def _series_exp(c, order: int) -> list:
    e = _lib(c).exp(c)
    return [e / math.factorial(k) for k in range(order + 1)]


def _series_log(c, order: int) -> list:
    if c <= 0:
        raise ValueError(f"log of a series whose constant term is {c} <= 0")
    return [_lib(c).log(c)] + [(-1) ** (k + 1) / (k * c**k) for k in range(1, order + 1)]


def _series_power(p: float) -> Callable:
    def coefficients(c, order: int) -> list:
        if c == 0:
            raise ValueError(f"power {p} of a series whose constant term is 0 is not analytic there")
        exponent = mpmath.mpf(p) if _is_multiprecision(c) else p
        out, binom = [], 1
        for k in range(order + 1):
            out.append(binom * c ** (exponent - k))
            binom *= (exponent - k) / (k + 1)
        return out

    return coefficients


def _series_sin(c, order: int) -> list:
    lib = _lib(c)
    cycle = (lib.sin(c), lib.cos(c), -lib.sin(c), -lib.cos(c))
    return [cycle[k % 4] / math.factorial(k) for k in range(order + 1)]


def _series_cos(c, order: int) -> list:
    lib = _lib(c)
    cycle = (lib.cos(c), -lib.sin(c), -lib.cos(c), lib.sin(c))
    return [cycle[k % 4] / math.factorial(k) for k in range(order + 1)]


def _series_log1p(c, order: int) -> list:
    return _series_log(1 + c, order)


def _series_expm1(c, order: int) -> list:
    coefficients = _series_exp(c, order)
    coefficients[0] -= 1
    return coefficients


# the analytic functions of one variable a jet takes, by their array-API (and torch) names
UNIVARIATE_SERIES: dict[str, Callable[[float, int], list[float]]] = {
    "exp": _series_exp,
    "log": _series_log,
    "sqrt": _series_power(0.5),
    "rsqrt": _series_power(-0.5),
    "reciprocal": _series_power(-1.0),
    "sin": _series_sin,
    "cos": _series_cos,
    "log1p": _series_log1p,
    "expm1": _series_expm1,
}


class Jet:
    """Truncated Taylor coefficients: ``coeffs`` has shape (*shape, M) over ``basis(n, order)``."""

    __slots__ = ("coeffs", "basis")
    # numpy's operators and ufuncs defer to the jet's own (0.5 * jet, np.float64(2) * jet are jets)
    __array_ufunc__ = None

    def __init__(self, coeffs: np.ndarray, monomials: MonomialBasis):
        coeffs = np.asarray(coeffs)
        self.coeffs = coeffs if coeffs.dtype == object else coeffs.astype(np.float64, copy=False)
        self.basis = monomials

    @classmethod
    def variables(cls, n: int, order: int, *, digits: int | None = None) -> Jet:
        """The identity map x -> x as a jet of shape (n,); ``digits`` selects mpmath arithmetic."""
        monomials = basis(n, order)
        coeffs = np.zeros((n, monomials.size))
        if order >= 1:
            coeffs[:, monomials.degree_slice(1)] = np.eye(n)
        if digits is not None:
            coeffs = to_multiprecision(coeffs)
        return cls(coeffs, monomials)

    @property
    def multiprecision(self) -> bool:
        return self.coeffs.dtype == object

    @property
    def shape(self) -> tuple[int, ...]:
        return self.coeffs.shape[:-1]

    @property
    def constant(self) -> np.ndarray:
        return self.coeffs[..., 0]

    def _lift(self, other: object) -> Jet:
        if isinstance(other, Jet):
            return other
        if _is_tensor(other):
            value = other.detach().cpu().numpy()
        else:
            value = np.asarray(other, dtype=object if self.multiprecision else np.float64)
        coeffs = np.zeros(value.shape + (self.basis.size,))
        if self.multiprecision:
            coeffs = to_multiprecision(coeffs)
            value = to_multiprecision(value)
        coeffs[..., 0] = value
        return Jet(coeffs, self.basis)

    def __getitem__(self, key) -> Jet:
        key = key if isinstance(key, tuple) else (key,)
        if Ellipsis not in key:
            key = key + (Ellipsis,)
        return Jet(self.coeffs[key + (slice(None),)], self.basis)

    def __add__(self, other) -> Jet:
        other = self._lift(other)
        return Jet(self.coeffs + other.coeffs, self.basis)

    __radd__ = __add__

    def __neg__(self) -> Jet:
        return Jet(-self.coeffs, self.basis)

    def __sub__(self, other) -> Jet:
        return self + (-self._lift(other))

    def __rsub__(self, other) -> Jet:
        return self._lift(other) - self

    def __array_namespace__(self, api_version: str | None = None) -> JetNamespace:
        return JET_NAMESPACE

    def __mul__(self, other) -> Jet:
        if not (isinstance(other, Jet | np.ndarray) or _is_tensor(other)):
            return Jet(self.coeffs * self._scalar(other), self.basis)
        other = self._lift(other)
        left, right, target = self.basis.product_table
        a, b = np.broadcast_arrays(self.coeffs, other.coeffs)
        flat_a = a.reshape(-1, self.basis.size)
        flat_b = b.reshape(-1, self.basis.size)
        terms = flat_a[:, left] * flat_b[:, right]
        # each coefficient sums its pairs' products in the table's order, from 0 (bincount adds its weights in turn)
        if terms.dtype == object:
            product = to_multiprecision(np.zeros(flat_a.shape))
            np.add.at(product, (slice(None), target), terms)
        else:
            rows, size = flat_a.shape
            slots = (target[None, :] + size * np.arange(rows)[:, None]).ravel()
            product = np.bincount(slots, weights=terms.ravel(), minlength=rows * size).reshape(rows, size)
        return Jet(product.reshape(a.shape), self.basis)

    def _scalar(self, value):
        return mpmath.mpf(float(value)) if self.multiprecision else float(value)

    __rmul__ = __mul__

    def __truediv__(self, other) -> Jet:
        if not (isinstance(other, Jet | np.ndarray) or _is_tensor(other)):
            return Jet(self.coeffs / self._scalar(other), self.basis)
        return self * self._lift(other).apply(_series_power(-1.0))

    def __rtruediv__(self, other) -> Jet:
        return self._lift(other) * self.apply(_series_power(-1.0))

    def __pow__(self, exponent) -> Jet:
        if isinstance(exponent, int) and exponent >= 0:
            result = self._lift(np.ones(self.shape))
            for _ in range(exponent):
                result = result * self
            return result
        return self.apply(_series_power(float(exponent)))

    def apply(self, series: Callable[[float, int], list[float]]) -> Jet:
        """f(self) for a univariate analytic f given by its Taylor coefficients at each constant term."""
        order = self.basis.order
        flat = self.coeffs.reshape(-1, self.basis.size)
        out = np.empty_like(flat)
        for row, coeffs in enumerate(flat):
            tail = Jet(coeffs.copy(), self.basis)
            tail.coeffs[0] = 0.0
            taylor = series(coeffs[0] if self.multiprecision else float(coeffs[0]), order)
            result = self._lift(taylor[order])
            for k in range(order - 1, -1, -1):
                result = result * tail + taylor[k]
            out[row] = result.coeffs
        return Jet(out.reshape(self.coeffs.shape), self.basis)

    @classmethod
    def __torch_function__(cls, func, types, args=(), kwargs=None):
        """torch.exp(jet), torch.stack([...], dim=-1), ...: maps written with torch functions expand too."""
        kwargs = dict(kwargs or {})
        name = _torch_names().get(func)
        if name is None:
            raise TypeError(
                f"Taylor expansion does not support torch.{getattr(func, '__name__', func)}; "
                f"write the problem with: {', '.join(JetNamespace.supported())} and arithmetic"
            )
        if "dim" in kwargs:
            kwargs["axis"] = kwargs.pop("dim")
        return getattr(JET_NAMESPACE, name)(*args, **kwargs)

    def __repr__(self) -> str:
        return f"Jet(shape={self.shape}, n={self.basis.n}, order={self.basis.order})"


def to_multiprecision(values: np.ndarray) -> np.ndarray:
    """An object array of mpmath.mpf (at the working mpmath precision) with the same shape."""
    values = np.asarray(values)
    out = np.empty(values.shape, dtype=object)
    out.flat[:] = [v if isinstance(v, mpmath.mpf) else mpmath.mpf(float(v)) for v in values.flat]
    return out


def _is_tensor(value: object) -> bool:
    """A torch tensor, known without importing torch (a jet meets one only in maps written with torch)."""
    return type(value).__module__.startswith("torch") and hasattr(value, "detach")


@cache
def _torch_names() -> dict[Callable, str]:
    """torch's functions by the jet namespace's names (imported here: only a map that calls torch gets here)."""
    import torch

    names = {name: name for name in JetNamespace.supported()} | {"div": "divide", "mul": "multiply", "sub": "subtract"}
    return {getattr(torch, alias): name for alias, name in names.items() if hasattr(torch, alias)}


class JetNamespace:
    """The array-API functions a jet supports: the univariate analytic ones, arithmetic, stack, *_like."""

    __name__ = "suite.core.taylor.JET_NAMESPACE"

    def __getattr__(self, name: str):
        if name in UNIVARIATE_SERIES:
            return lambda x: _as_jet(x, name).apply(UNIVARIATE_SERIES[name])
        raise AttributeError(
            f"Taylor expansion does not support xp.{name}; write the problem with: "
            f"{', '.join(self.supported())} and arithmetic"
        )

    @staticmethod
    def supported() -> list[str]:
        functions = ("stack", "zeros_like", "ones_like", "pow", "divide", "multiply", "add", "subtract", "square")
        return sorted((*UNIVARIATE_SERIES, *functions, "negative"))

    @staticmethod
    def stack(jets: Sequence[Jet], axis: int = 0) -> Jet:
        reference = next(j for j in jets if isinstance(j, Jet))
        lifted = [reference._lift(j) for j in jets]
        shape = np.broadcast_shapes(*(j.shape for j in lifted))
        position = axis if axis >= 0 else len(shape) + 1 + axis
        coeffs = [np.broadcast_to(j.coeffs, shape + (reference.basis.size,)) for j in lifted]
        return Jet(np.stack(coeffs, axis=position), reference.basis)

    @staticmethod
    def zeros_like(jet: Jet, **_: object) -> Jet:
        return Jet(np.zeros_like(jet.coeffs), jet.basis)

    @staticmethod
    def ones_like(jet: Jet, **_: object) -> Jet:
        return jet._lift(np.ones(jet.shape))

    @staticmethod
    def pow(base, exponent) -> Jet:
        return base**exponent

    @staticmethod
    def divide(a, b) -> Jet:
        return a / b if isinstance(a, Jet) else Jet.__rtruediv__(b, a)

    @staticmethod
    def multiply(a, b) -> Jet:
        return a * b if isinstance(a, Jet) else b * a

    @staticmethod
    def add(a, b) -> Jet:
        return a + b if isinstance(a, Jet) else b + a

    @staticmethod
    def subtract(a, b) -> Jet:
        return a - b if isinstance(a, Jet) else Jet.__rsub__(b, a)

    @staticmethod
    def negative(a: Jet) -> Jet:
        return -a

    @staticmethod
    def square(a: Jet) -> Jet:
        return a * a


def _as_jet(value: object, name: str) -> Jet:
    if not isinstance(value, Jet):
        raise TypeError(f"xp.{name} of the jet namespace takes a jet, got {type(value).__name__}")
    return value


JET_NAMESPACE = JetNamespace()
