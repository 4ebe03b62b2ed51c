"""Lazy public exports for the ``vslam.slam`` sub-packages: a name's module is imported on
first use, so importing a package stays cheap and the rooms can import each other freely."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any


def lazy_getattr(package: str, table: dict[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` resolving ``table[name]`` (a submodule of ``package``)."""

    def __getattr__(name: str) -> Any:  # noqa: N807 - the module hook's required name
        if name in table:
            return getattr(importlib.import_module(f"{package}.{table[name]}"), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__
