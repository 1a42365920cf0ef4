"""Lint of the package layout against pyproject.toml: every folder with an __init__.py under the packaged
top-level folders is a listed package (else an installed wheel silently lacks it), and every listed package
is such a folder."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TOP = ("services", "schemas", "robot_models", "deploy")
SETUP = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
PACKAGE_DIR: dict[str, str] = SETUP["package-dir"]
PACKAGES: list[str] = SETUP["packages"]


def folder_of(package: str) -> Path:
    """The folder setuptools takes a package from: the longest package-dir prefix, then the rest as folders."""
    best = max((p for p in PACKAGE_DIR if package == p or package.startswith(p + ".")), key=len, default=None)
    if best is None:
        return ROOT.joinpath(*package.split("."))
    rest = package[len(best):].lstrip(".")
    return ROOT / PACKAGE_DIR[best] / Path(*rest.split(".")) if rest else ROOT / PACKAGE_DIR[best]


def package_folders() -> list[Path]:
    return sorted(p.parent for top in TOP for p in (ROOT / top).rglob("__init__.py")
                  if "__pycache__" not in p.parts)


def test_package_dir_maps_every_top_level_folder():
    """services/ is `locoman`, the other top-level folders are its sub-packages."""
    assert PACKAGE_DIR["locoman"] == "services"
    for top in TOP[1:]:
        assert PACKAGE_DIR[f"locoman.{top}"] == top


@pytest.mark.parametrize("folder", package_folders(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_package_folder_is_listed(folder):
    listed = {folder_of(p): p for p in PACKAGES}
    assert folder in listed, (f"{folder.relative_to(ROOT)} has an __init__.py but no package in "
                              f"[tool.setuptools] packages maps to it; listed: {PACKAGES}")


@pytest.mark.parametrize("package", PACKAGES)
def test_every_listed_package_is_a_package_folder(package):
    f = folder_of(package)
    assert (f / "__init__.py").is_file(), f"{package} -> {f.relative_to(ROOT)} has no __init__.py"


def test_listed_packages_are_unique_and_import_from_their_folder():
    """No duplicates, and the installed (editable) package resolves to the same folder."""
    import importlib

    assert len(set(PACKAGES)) == len(PACKAGES)
    for p in PACKAGES:
        mod = importlib.import_module(p)
        assert Path(mod.__file__).resolve().parent == folder_of(p).resolve(), p
