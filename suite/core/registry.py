"""One registry per plug-in kind, built from the built-in package and from plug-ins outside it.

A problem module declares ``PROBLEMS`` (a tuple of problem objects), a solver module ``SOLVERS`` (a tuple of
solver classes); one file may declare both. A registry gathers, in this order (the first of two equal names
wins and the later one is refused, naming both origins):

1. the built-in package (``problems/``, ``solvers/``), every module of it;
2. plug-in paths (``PluginSources.paths``): ``.py`` files, or folders whose ``*.py`` files (not ``_*.py``) are
   each one plug-in: ``obsbench --plugin PATH`` and the environment variable ``OBSBENCH_PLUGINS`` (paths
   separated by ``os.pathsep``) name them;
3. installed packages' entry points in the groups ``obsbench.problems`` and ``obsbench.solvers``, each naming a
   module (its ``PROBLEMS``/``SOLVERS``), a sequence of items, or one item.

Nothing is mutated at import time: a registry is computed on first use for its sources and is read-only
afterwards. A plug-in that fails to load (any exception at import, ``SystemExit`` and a ``KeyboardInterrupt``
it raises itself included, but not the user's Ctrl-C) is kept aside with the reason (``Registry.broken``),
naming its file; the other plug-ins keep working. A plug-in file that calls ``os._exit`` at import is stopped
there and kept aside the same way; one still importing after PLUGIN_WAIT_S seconds is named on stderr (what the
process waits for), and a crash while importing one (a segfault) leaves Python's fault report naming its frames.
``obsbench check`` loads each file in a child process first (suite/contracts.py), so a file that dies or hangs
there is reported and left out of the checks.
"""

from __future__ import annotations

import contextlib
import faulthandler
import hashlib
import importlib
import importlib.util
import os
import pkgutil
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType, ModuleType
from typing import Generic, TypeVar

from suite.core.errors import ConfigError, UnknownNameError

Item = TypeVar("Item")
ENVIRONMENT_VARIABLE = "OBSBENCH_PLUGINS"
ENTRY_POINT_GROUPS = {"problem": "obsbench.problems", "solver": "obsbench.solvers"}
PLUGIN_MODULE_PREFIX = "obsbench_plugin_"
PLUGIN_WAIT_S = 5.0  # a plug-in file still importing after this long is named on stderr


@dataclass(frozen=True)
class Origin:
    """Where a plug-in comes from: ``label`` names it in messages (a file path, or an entry point), ``module`` is
    its module's dotted name and ``file`` that module's source file (what its results' code digest covers)."""

    label: str
    module: str
    file: str

    @property
    def builtin(self) -> bool:
        return not self.module.startswith(PLUGIN_MODULE_PREFIX) and not self.label.startswith("entry point")


@dataclass(frozen=True)
class PluginSources:
    """The plug-in paths (absolute) a registry loads beside the built-in package, and whether it also loads
    installed packages' entry points."""

    paths: tuple[str, ...] = ()
    entry_points: bool = True

    @classmethod
    def of(cls, paths, *, entry_points: bool = True) -> PluginSources:
        """Paths as given (relative to the current folder, ``~`` expanded), made absolute; duplicates dropped."""
        resolved = [str(Path(os.path.expanduser(str(path))).resolve()) for path in paths if str(path).strip()]
        return cls(tuple(dict.fromkeys(resolved)), entry_points)

    @classmethod
    def from_environment(cls, extra=()) -> PluginSources:
        """``extra`` paths, then those of $OBSBENCH_PLUGINS (read now, not at import)."""
        listed = os.environ.get(ENVIRONMENT_VARIABLE, "")
        return cls.of([*extra, *listed.split(os.pathsep)])


def require_plugin_paths(paths, option: str = "--plugin") -> None:
    """Refuse, before any work, a plug-in path that is not a .py file or a folder."""
    for path in paths:
        resolved = Path(os.path.expanduser(str(path)))
        if resolved.is_dir():
            continue
        if not resolved.exists():
            raise ConfigError(f"{option} {path}: no such file or folder; give a .py file or a folder of them")
        if resolved.suffix != ".py":
            raise ConfigError(f"{option} {path}: not a .py file or a folder; give a plug-in file (*.py) or its folder")


@contextlib.contextmanager
def active_plugins(paths) -> Iterator[None]:
    """$OBSBENCH_PLUGINS with ``paths`` put first for the duration (what the process and its worker processes,
    which inherit the environment, load), restored afterwards."""
    previous = os.environ.get(ENVIRONMENT_VARIABLE)
    merged = PluginSources.from_environment(paths).paths
    if merged:
        os.environ[ENVIRONMENT_VARIABLE] = os.pathsep.join(merged)
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop(ENVIRONMENT_VARIABLE, None)
        else:
            os.environ[ENVIRONMENT_VARIABLE] = previous


class Registry(Generic[Item], Mapping[str, Item]):
    """A read-only name -> plug-in mapping; unknown names raise with the list of known ones."""

    def __init__(
        self,
        kind: str,
        items: Mapping[str, Item],
        broken: Mapping[str, str] | None = None,
        origins: Mapping[str, Origin] | None = None,
    ):
        self.kind = kind
        self._items = MappingProxyType(dict(items))
        self._origins = MappingProxyType(dict(origins or {}))
        self.broken = MappingProxyType(dict(broken or {}))  # file -> why it (or one of its entries) did not load

    def __getitem__(self, name: str) -> Item:
        try:
            return self._items[name]
        except KeyError:
            known = ", ".join(sorted(self._items)) or "(none)"
            unloaded = "".join(f"; not loaded: {file} ({why})" for file, why in self.broken.items())
            raise UnknownNameError(f"unknown {self.kind} {name!r}; known {self.kind}s: {known}{unloaded}") from None

    def origin(self, name: str) -> Origin:
        """Where ``name`` is declared."""
        self[name]  # unknown names raise with the known ones
        return self._origins[name]

    def __iter__(self) -> Iterator[str]:
        return iter(sorted(self._items))

    def __len__(self) -> int:
        return len(self._items)


def collect(
    kind: str, pairs: list[tuple[str, Item, Origin]], broken: Mapping[str, str] | None = None
) -> Registry[Item]:
    """A registry from (name, item, origin) triples in precedence order: a name declared again is refused, the
    later declaration set aside (in ``broken``, under its origin) with both origins named."""
    items: dict[str, Item] = {}
    origins: dict[str, Origin] = {}
    refused: dict[str, str] = dict(broken or {})
    for name, item, origin in pairs:
        if name in items:
            why = (
                f"{kind} name {name!r} is declared twice: in {origins[name].label} and in {origin.label}; rename one "
                f"(the one in {origins[name].label} is kept)"
            )
            refused[origin.label] = f"{refused[origin.label]}; {why}" if origin.label in refused else why
            continue
        items[name] = item
        origins[name] = origin
    return Registry(kind, items, refused, origins)


class PluginLoadError(Exception):
    """A plug-in module that raised at import; its message says what it raised."""


class _ExitAtImport(BaseException):
    """Raised in place of ``os._exit(status)`` while a plug-in file is imported."""

    def __init__(self, status: int) -> None:
        super().__init__(f"the plug-in called os._exit({status}) at import, which would end the whole process")


@contextlib.contextmanager
def _guarded_import(file: Path) -> Iterator[None]:
    """While a plug-in file is imported: ``os._exit`` raises instead of ending the process (restored after), a
    line on stderr names the file if it is still importing after PLUGIN_WAIT_S seconds, and a fatal signal
    prints Python's fault report (its frames name the file)."""

    def waiting() -> None:
        print(f"obsbench: still importing the plug-in {file} after {PLUGIN_WAIT_S:g} s (a long computation or a "
              "blocking call at import?); Ctrl-C stops it", file=sys.stderr, flush=True)  # fmt: skip

    def refuse_exit(status: int = 0) -> None:
        raise _ExitAtImport(status)

    timer = threading.Timer(PLUGIN_WAIT_S, waiting)
    timer.daemon = True
    reporting = faulthandler.is_enabled()
    exit_now = os._exit
    try:
        if not reporting and sys.stderr is not None and hasattr(sys.stderr, "fileno"):
            with contextlib.suppress(OSError, ValueError, AttributeError):
                faulthandler.enable()
        os._exit = refuse_exit
        timer.start()
        yield
    finally:
        timer.cancel()
        os._exit = exit_now
        if not reporting:
            faulthandler.disable()


@contextlib.contextmanager
def _user_interrupts() -> Iterator[Callable[[], bool]]:
    """Whether the user pressed Ctrl-C while the block ran (in the main thread, where signals arrive): tells a
    real interrupt from a KeyboardInterrupt a plug-in raises itself."""
    pressed = [False]
    if threading.current_thread() is not threading.main_thread():
        yield lambda: True  # no way to tell: never swallow an interrupt here
        return
    previous = signal.getsignal(signal.SIGINT)

    def handler(number, frame):
        pressed[0] = True
        if callable(previous):
            previous(number, frame)
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, handler)
    try:
        yield lambda: pressed[0]
    finally:
        signal.signal(signal.SIGINT, previous)


def _contained(load: Callable[[], object]) -> object:
    """``load()``, any exception it raises turned into PluginLoadError naming it (a plug-in's ``sys.exit()`` or
    ``raise KeyboardInterrupt`` must not stop the tool), except the user's own Ctrl-C."""
    with _user_interrupts() as interrupted:
        try:
            return load()
        except BaseException as error:  # a plug-in is foreign code: see the docstring
            if isinstance(error, KeyboardInterrupt) and interrupted():
                raise
            text = str(error)
            if isinstance(error, _ExitAtImport):
                raise PluginLoadError(text) from None
            raise PluginLoadError(f"{type(error).__name__}{': ' + text if text else ''}") from None


def _relative(file: str) -> str:
    try:
        return str(Path(file).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return file


def plugin_module_name(file: Path) -> str:
    """The module name a plug-in file is loaded under: its stem and a hash of its path (two folders may both hold
    a pendulum.py)."""
    stem = "".join(c if c.isalnum() else "_" for c in file.stem)
    return f"{PLUGIN_MODULE_PREFIX}{stem}_{hashlib.sha256(str(file).encode()).hexdigest()[:10]}"


def _load_file(file: Path) -> ModuleType:
    """Import a plug-in file (once per process and version of the file: a second registry reuses the module)."""
    name = plugin_module_name(file)
    stat = file.stat()
    loaded = sys.modules.get(name)
    if loaded is not None and getattr(loaded, "__obsbench_version__", None) == (stat.st_mtime_ns, stat.st_size):
        return loaded
    spec = importlib.util.spec_from_file_location(name, file)
    if spec is None or spec.loader is None:
        raise PluginLoadError(f"cannot load {file} as a Python module")
    module = importlib.util.module_from_spec(spec)
    module.__obsbench_version__ = (stat.st_mtime_ns, stat.st_size)
    sys.modules[name] = module  # dataclasses and typing.get_type_hints look the module up by name
    try:
        with _guarded_import(file):
            _contained(lambda: spec.loader.exec_module(module))
    except PluginLoadError:
        sys.modules.pop(name, None)
        raise
    return module


def plugin_files(path: str | Path) -> list[Path]:
    """The plug-in files a path names: the file itself, or a folder's ``*.py`` files not starting with ``_``."""
    path = Path(path)
    if path.is_dir():
        return sorted(file for file in path.glob("*.py") if not file.name.startswith("_"))
    return [path]


def _entries(module: object, attribute: str) -> list:
    declared = getattr(module, attribute, ())
    if isinstance(declared, list | tuple):
        return list(declared)
    raise PluginLoadError(f"{attribute} must be a tuple of declarations, got {type(declared).__name__}")


@dataclass(frozen=True)
class Kind:
    """What a registry holds: its name (messages), the package of the built-ins, the attribute a module declares,
    how an item is named, and which objects are items (a message saying what is wrong, or None)."""

    name: str
    package: str
    attribute: str
    name_of: Callable[[object], str]
    problem_with: Callable[[object], str | None]


def _may_declare(file: Path, attribute: str) -> bool:
    """Whether a built-in module's source names ``attribute`` at all (a package or an unreadable file: assume so)."""
    try:
        return attribute in file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return True


def build_registry(kind: Kind, sources: PluginSources) -> Registry:
    """The registry of ``kind`` from the built-in package, the plug-in paths and the entry points of ``sources``."""
    found: list[tuple[str, object, Origin]] = []
    broken: dict[str, str] = {}

    def gather(module: object, origin: Origin) -> None:
        try:
            entries = _entries(module, kind.attribute)
            named = []
            for entry in entries:
                problem = kind.problem_with(entry)
                if problem is not None:
                    raise PluginLoadError(f"{kind.attribute} holds {entry!r}: {problem}")
                named.append((kind.name_of(entry), entry, origin))
        except PluginLoadError as error:
            broken[origin.label] = str(error)
            return
        found.extend(named)

    root = importlib.import_module(kind.package)
    package_folders = [Path(folder).resolve() for folder in root.__path__]
    for info in sorted(pkgutil.iter_modules(root.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        file = str(Path(info.module_finder.path) / f"{info.name}.py")
        dotted = f"{kind.package}.{info.name}"
        if not _may_declare(Path(file), kind.attribute):
            continue  # a helper module (a kernel, a base class): importing it would only cost its imports
        try:
            module = _contained(lambda dotted=dotted: importlib.import_module(dotted))
        except PluginLoadError as error:  # a plug-in's own bug: reported with its file, never fatal to the others
            broken[_relative(file)] = str(error)
            continue
        gather(module, Origin(_relative(file), dotted, file))
    for path in sources.paths:
        if not Path(path).exists():
            broken[path] = "no such file or folder"
            continue
        for file in plugin_files(path):
            file = file.resolve()
            if any(file.parent == folder for folder in package_folders):
                continue  # a file of the built-in package: loaded above
            label = _relative(str(file))
            try:
                module = _load_file(file)
            except (PluginLoadError, OSError) as error:
                broken[label] = str(error)
                continue
            gather(module, Origin(label, module.__name__, str(file)))
    if sources.entry_points:
        from importlib import metadata  # here: 40 ms of every command's start-up, and --help lists no plug-in

        for point in metadata.entry_points(group=ENTRY_POINT_GROUPS[kind.name]):
            distribution = f" ({point.dist.name} {point.dist.version})" if point.dist is not None else ""
            label = f"entry point {point.name} = {point.value}{distribution}"
            try:
                loaded = _contained(point.load)
            except PluginLoadError as error:
                broken[label] = str(error)
                continue
            module = sys.modules.get(point.module)  # imported by point.load(): the file its code digest covers
            file = str(getattr(module, "__file__", "") or "")
            holder = loaded if isinstance(loaded, ModuleType) else _Declaring(kind.attribute, loaded)
            gather(holder, Origin(label, point.module, file))
    return collect(kind.name, found, broken)


class _Declaring:
    """An entry point's object as a module would declare it: a sequence of items, or one item."""

    def __init__(self, attribute: str, loaded: object):
        setattr(self, attribute, tuple(loaded) if isinstance(loaded, list | tuple) else (loaded,))
