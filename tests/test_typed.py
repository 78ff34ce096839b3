"""PEP 561: the package says it is typed, and its wheel ships the marker."""

from __future__ import annotations

import re
from pathlib import Path

import sb3_tripleqa

ROOT = Path(__file__).resolve().parent.parent


def test_package_ships_the_py_typed_marker() -> None:
    """``sb3_tripleqa/py.typed`` is there (empty: the whole package is typed) and listed as package data."""
    marker = Path(sb3_tripleqa.__file__).parent / "py.typed"
    assert marker.is_file() and marker.read_bytes() == b""
    config = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    package_data = config.split("[tool.setuptools.package-data]", 1)[1].split("\n[", 1)[0]
    assert re.search(r'^"sb3_tripleqa" = \[.*"py\.typed".*\]$', package_data, re.MULTILINE), package_data
