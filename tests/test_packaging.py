"""What an installed ufmd needs besides its Python modules (the dashboard's page, the CAN
database) is declared as package data: a wheel without it would install and then fail."""

from __future__ import annotations

import tomllib
from fnmatch import fnmatch
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("ufmd", "drivers", "hal_sim")


def _package_of(path: Path) -> Path:
    """The nearest folder above `path` with an __init__.py: setuptools reads package data per package."""
    folder = path.parent
    while not (folder / "__init__.py").exists():
        folder = folder.parent
    return folder


def _declared(relative: str, patterns: list[str]) -> bool:
    return any(fnmatch(relative, p) and relative.count("/") == p.count("/") for p in patterns)


def test_every_file_of_the_packages_that_is_not_python_is_package_data():
    with open(REPO / "pyproject.toml", "rb") as f:
        declared = tomllib.load(f)["tool"]["setuptools"]["package-data"]
    data_files = [
        p for top in PACKAGES for p in (REPO / top).rglob("*")
        if p.is_file() and p.suffix not in (".py", ".pyc") and "__pycache__" not in p.parts
    ]
    assert any(p.name == "ufm_daq.dbc" for p in data_files)  # the check sees what it should
    undeclared = []
    for path in data_files:
        package = _package_of(path)
        name = ".".join(package.relative_to(REPO).parts)
        if not _declared(path.relative_to(package).as_posix(), declared.get(name, [])):
            undeclared.append(f"{path.relative_to(REPO)} (package {name})")
    assert undeclared == []
