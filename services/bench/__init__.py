"""Micro-benchmarks of locoman's hot paths: `locoman bench <name> [args]`.

Each benchmark is a module ``locoman.bench.<name>_bench`` with ``run(argv: list[str]) -> int``
(``math``: Jacobian + VTR + W per arm, :mod:`locoman.bench.math_bench`). :func:`run` dispatches to it.
"""

from __future__ import annotations

import importlib
import pkgutil

__all__ = ["available", "run"]


def available() -> list[str]:
    """Names of the benchmarks in this package (modules ``<name>_bench``)."""
    mods = pkgutil.iter_modules(__path__)
    return sorted(m.name.removesuffix("_bench") for m in mods if m.name.endswith("_bench"))


def run(argv: list[str]) -> int:
    """`locoman bench <name> [args]`: run benchmark ``name`` with the remaining arguments."""
    names = available()
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in names:
        print(f"usage: locoman bench {{{','.join(names)}}} [args]  (each takes --help)")
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    return int(importlib.import_module(f"{__name__}.{argv[0]}_bench").run(argv[1:]) or 0)
