"""Where the bundled models live and how Drake finds them.

The top-level ``models/`` folder is the Drake package ``mpic_drake_models`` (see its
``package.xml``). It ships in the wheel as the Python package ``mpic_drake.models``, so the same
``package://mpic_drake_models/...`` URLs resolve in a source checkout, an editable install and a
regular install.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

PACKAGE_NAME = "mpic_drake_models"


def models_dir() -> Path:
    """Returns the folder that holds ``package.xml`` of the bundled models."""
    try:
        path = Path(str(resources.files("mpic_drake.models")))
    except ModuleNotFoundError:
        # Running from a source checkout whose `mpic_drake` shadows the installed one.
        path = Path(__file__).resolve().parents[2] / "models"
    if not (path / "package.xml").exists():
        raise FileNotFoundError(f"bundled models not found: {path / 'package.xml'} is missing")
    return path


def register_package(package_map) -> None:
    """Adds ``mpic_drake_models`` to a Drake ``PackageMap`` (idempotent).

    Args:
        package_map: ``parser.package_map()`` of a ``pydrake.multibody.parsing.Parser``.
    """
    if not package_map.Contains(PACKAGE_NAME):
        package_map.Add(PACKAGE_NAME, str(models_dir()))


def package_url(relative: str) -> str:
    """Returns ``package://mpic_drake_models/<relative>``."""
    return f"package://{PACKAGE_NAME}/{relative.lstrip('/')}"
