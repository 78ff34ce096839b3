"""
Lazy attributes of a package (PEP 562): a name is imported from its module the first time it is read, so that
importing the package does not import torch, numba or scipy until a name that needs them is used.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Iterable, Mapping
from types import ModuleType
from typing import Any


def lazy_attributes(
    package: str, names: Mapping[str, str], extra: Iterable[str] = ()
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """
    The module ``__getattr__`` and ``__dir__`` of a package whose public names are imported on first use.

    ``__getattr__`` gives a name of ``names`` from its module (and keeps it in the package's namespace, so that it is
    looked up once), or a submodule of the package by its name (``sb3_tripleqa.oracle`` after ``import sb3_tripleqa``,
    as when the package imported its submodules itself); anything else is an ``AttributeError``.

    :param package: the package's ``__name__``
    :param names: the module each lazy name is imported from, by name
    :param extra: further names for ``dir()`` (e.g. module aliases the package resolves itself)
    :return: ``(__getattr__, __dir__)``, to be bound at the package's top level
    """

    def __getattr__(name: str) -> Any:
        module = sys.modules[package]
        if name in names:
            value = getattr(importlib.import_module(names[name]), name)
            setattr(module, name, value)
            return value
        if not name.startswith("__"):
            try:
                return importlib.import_module(f"{package}.{name}")
            except ModuleNotFoundError as error:
                if error.name != f"{package}.{name}":  # the submodule exists, and something it imports does not
                    raise
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        module: ModuleType = sys.modules[package]
        return sorted({*vars(module), *names, *extra})

    return __getattr__, __dir__
