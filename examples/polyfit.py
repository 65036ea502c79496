"""A solver from outside the package (``obsbench run --plugin examples --solver polyfit ...``): the built-in
polynomial collocation (solvers/linear_collocation.py, least squares of the functional equation on the monomials
of degrees 1..``degree``) registered under a name of its own, as a plug-in that extends a built-in solver does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from solvers.linear_collocation import PolynomialCollocation


@dataclass(frozen=True)
class PolynomialFit(PolynomialCollocation):
    name: ClassVar[str] = "polyfit"
    title: ClassVar[str] = "polynomial least squares"


SOLVERS = (PolynomialFit,)
