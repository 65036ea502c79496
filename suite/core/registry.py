"""One registry per plug-in kind, built by scanning a package: each module declares what it provides.

A problem module exposes ``PROBLEMS`` (a tuple of problem objects); a solver module exposes
``SOLVERS`` (a tuple of solver classes). Nothing is mutated at import time: the registry is
computed from the modules on first use and is read-only afterwards. A module that fails to load is
kept aside with the reason (``Registry.broken``), naming its file: the other plug-ins keep working.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Generic, TypeVar

from suite.core.errors import RegistryCollisionError, UnknownNameError

Item = TypeVar("Item")


class Registry(Generic[Item], Mapping[str, Item]):
    """A read-only name -> plug-in mapping; unknown names raise with the list of known ones."""

    def __init__(
        self,
        kind: str,
        items: Mapping[str, Item],
        broken: Mapping[str, str] | None = None,
        origins: Mapping[str, str] | None = None,
    ):
        self.kind = kind
        self._items = MappingProxyType(dict(items))
        self._origins = MappingProxyType(dict(origins or {}))  # name -> the module that declares it
        self.broken = MappingProxyType(dict(broken or {}))  # file -> why it did not load

    def __getitem__(self, name: str) -> Item:
        try:
            return self._items[name]
        except KeyError:
            known = ", ".join(sorted(self._items)) or "(none)"
            unloaded = "".join(f"; not loaded: {file} ({why})" for file, why in self.broken.items())
            raise UnknownNameError(f"unknown {self.kind} {name!r}; known {self.kind}s: {known}{unloaded}") from None

    def origin(self, name: str) -> str:
        """The module (dotted name) that declares ``name``."""
        self[name]  # unknown names raise with the known ones
        return self._origins[name]

    def __iter__(self) -> Iterator[str]:
        return iter(sorted(self._items))

    def __len__(self) -> int:
        return len(self._items)


def collect(kind: str, pairs: list[tuple[str, Item, str]], broken: Mapping[str, str] | None = None) -> Registry[Item]:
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
    return Registry(kind, items, broken, origins)


def scan_package(
    package: str, attribute: str, name_of: Callable[[object], str]
) -> tuple[list[tuple[str, object, str]], dict[str, str]]:
    """Import every module of ``package`` and gather the entries of its ``attribute`` tuple; also return the
    modules that failed to load, by file, with the error (one broken file must not hide the others)."""
    root = importlib.import_module(package)
    found: list[tuple[str, object, str]] = []
    broken: dict[str, str] = {}
    for info in sorted(pkgutil.iter_modules(root.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        file = str(Path(info.module_finder.path) / f"{info.name}.py")
        try:
            module = importlib.import_module(f"{package}.{info.name}")
            entries = [(name_of(item), item, module.__name__) for item in getattr(module, attribute, ())]
        except Exception as error:  # a plug-in's own bug: reported with its file, never fatal to the others
            broken[_relative(file)] = f"{type(error).__name__}: {error}"
            continue
        found.extend(entries)
    return found, broken


def load_registry(kind: str, package: str, attribute: str, name_of: Callable[[object], str]) -> Registry:
    found, broken = scan_package(package, attribute, name_of)
    return collect(kind, found, broken)


def _relative(file: str) -> str:
    try:
        return str(Path(file).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return file
