"""Lazy public exports for the package tops (``vslam``, ``vslam.io``, ``vslam.slam`` and its
rooms, ``control_loop``, ``reports``): a name's module is imported on first use, so importing a
package stays cheap and the packages can import each other freely."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable
from typing import Any

__all__ = ["lazy_dir", "lazy_getattr"]


def lazy_getattr(package: str, table: dict[str, str], *,
                 cache: bool = False) -> Callable[[str], Any]:
    """A module ``__getattr__`` resolving ``table[name]`` (a submodule of ``package``);
    ``cache`` keeps the resolved object as a package attribute (later lookups skip the hook)."""

    def __getattr__(name: str) -> Any:  # noqa: N807 - the module hook's required name
        if name in table:
            value = getattr(importlib.import_module(f"{package}.{table[name]}"), name)
            if cache:
                setattr(sys.modules[package], name, value)
            return value
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__


def lazy_dir(package: str, names: list[str]) -> Callable[[], list[str]]:
    """A module ``__dir__`` listing the package's attributes and its lazy public ``names``."""

    def __dir__() -> list[str]:  # noqa: N807 - the module hook's required name
        return sorted({*vars(sys.modules[package]), *names})

    return __dir__
