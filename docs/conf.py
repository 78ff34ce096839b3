"""Sphinx configuration of the sb3-tripleqa documentation (``sphinx-build -W --keep-going -b html docs docs/_build``)."""

import os
import sys

sys.path.insert(0, os.path.abspath(".."))  # the package of this checkout, installed or not

from sb3_tripleqa.version import __version__  # noqa: E402

project = "sb3-tripleqa"
author = "the sb3-tripleqa developers"
copyright = "2026, the sb3-tripleqa developers"
release = __version__
version = __version__

extensions = [
    "sphinx.ext.autodoc",
    "myst_parser",
    "sphinxarg.ext",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]

# MyST: $...$ math, definition lists and header anchors for links like [the contract](own_env.md#the-contract)
myst_enable_extensions = ["dollarmath", "deflist", "colon_fence"]
myst_heading_anchors = 3

autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "show-inheritance": True}
# the signatures carry the types; the docstrings' ``:param x:`` say what they mean
autodoc_typehints = "signature"
# the package's modules import numba, torch and SB3: real imports, as a user's (no mocks that could hide an error)
autodoc_mock_imports: list[str] = []

html_theme = "furo"
html_title = f"sb3-tripleqa {__version__}"
