"""Locate the data directories (templates, C runtime) in a checkout or an installed copy."""
from __future__ import annotations

from importlib import resources
from pathlib import Path

_ROOT = Path(__file__).resolve().parent.parent


def _locate(repo_dir: str, package: str) -> Path:
    in_checkout = _ROOT / repo_dir
    if in_checkout.is_dir() and (_ROOT / "pyproject.toml").is_file():
        return in_checkout
    return Path(str(resources.files(package)))


def templates_dir() -> Path:
    """Directory of the Jinja2 C templates."""
    return _locate("templates", "codegen._templates")


def firmware_dir() -> Path:
    """Directory of the hand-written C runtime."""
    return _locate("firmware_c", "codegen._firmware_c")


def package_file(*parts: str) -> Path:
    """A data file shipped inside the ``codegen`` package (e.g. the simulation kernel)."""
    return Path(str(resources.files("codegen").joinpath(*parts)))
