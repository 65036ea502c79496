"""``python -m benchmarks``: the cases, each backing a number the README or an issue's goal states;
``python -m benchmarks NAME [arguments]`` runs one (``NAME --help`` for its arguments)."""

from __future__ import annotations

import importlib
import pkgutil
import sys
from pathlib import Path

NOT_CASES = {"harness", "__main__"}


def cases() -> dict[str, str]:
    """Each case's name and the first line of its docstring (read from the source: listing imports nothing)."""
    import ast

    folder = Path(__file__).parent
    found = {}
    for info in sorted(pkgutil.iter_modules([str(folder)]), key=lambda m: m.name):
        if info.name in NOT_CASES:
            continue
        doc = ast.get_docstring(ast.parse((folder / f"{info.name}.py").read_text())) or ""
        found[info.name] = doc.strip().splitlines()[0] if doc.strip() else ""
    return found


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    known = cases()
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: python -m benchmarks NAME [arguments]  (NAME --help for its own)\n\ncases:")
        for name, line in known.items():
            print(f"  {name:24} {line}")
        return 0
    name, rest = argv[0].removesuffix(".py"), argv[1:]
    if name not in known:
        print(f"benchmarks: no case {name!r}; the cases: {', '.join(known)}", file=sys.stderr)
        return 2
    sys.argv = [f"benchmarks/{name}.py", *rest]  # the case's argparse names itself and reads these
    module = importlib.import_module(f"benchmarks.{name}")
    result = module.main()
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
