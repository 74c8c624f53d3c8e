"""The wheel ships every package of the source tree (CI installs the project non-editable)."""

from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_of_the_source_tree_is_listed_in_pyproject():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
                 ["packages"])
    source = {".".join(p.parent.relative_to(ROOT).parts)
              for p in (ROOT / "mpic_drake").rglob("__init__.py")}
    assert source - listed == set(), f"packages missing from pyproject.toml: {source - listed}"
