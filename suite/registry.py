"""One registry per plug-in kind, built by scanning a package: each module declares what it provides.

A problem module exposes ``PROBLEMS`` (a tuple of problem objects); a solver module exposes
``SOLVERS`` (a tuple of solver classes). Nothing is mutated at import time: the registry is
computed from the modules on first use and is read-only afterwards.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable, Iterator, Mapping
from types import MappingProxyType
from typing import Generic, TypeVar

from suite.errors import RegistryCollisionError, UnknownNameError

Item = TypeVar("Item")


class Registry(Generic[Item], Mapping[str, Item]):
    """A read-only name -> plug-in mapping; unknown names raise with the list of known ones."""

    def __init__(self, kind: str, items: Mapping[str, Item]):
        self.kind = kind
        self._items = MappingProxyType(dict(items))

    def __getitem__(self, name: str) -> Item:
        try:
            return self._items[name]
        except KeyError:
            known = ", ".join(sorted(self._items)) or "(none)"
            raise UnknownNameError(f"unknown {self.kind} {name!r}; known {self.kind}s: {known}") from None

    def __iter__(self) -> Iterator[str]:
        return iter(sorted(self._items))

    def __len__(self) -> int:
        return len(self._items)


def collect(kind: str, pairs: list[tuple[str, Item, str]]) -> Registry[Item]:
    """Build a registry from (name, item, origin) triples, refusing duplicate names."""
    items: dict[str, Item] = {}
    origins: dict[str, str] = {}
    for name, item, origin in pairs:
        if name in items:
            raise RegistryCollisionError(
                f"{kind} name {name!r} is declared twice: in {origins[name]} and in {origin}; rename one"
            )
        items[name] = item
        origins[name] = origin
    return Registry(kind, items)


def scan_package(package: str, attribute: str, name_of: Callable[[object], str]) -> list[tuple[str, object, str]]:
    """Import every module of ``package`` and gather the entries of its ``attribute`` tuple."""
    root = importlib.import_module(package)
    found: list[tuple[str, object, str]] = []
    for info in sorted(pkgutil.iter_modules(root.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{package}.{info.name}")
        for item in getattr(module, attribute, ()):
            found.append((name_of(item), item, module.__name__))
    return found
