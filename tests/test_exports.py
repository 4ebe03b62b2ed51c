"""vslam.exports: the lazy package-top hooks. A name's submodule is imported on first use and
not before, an unknown name is an AttributeError naming the package, ``cache`` keeps the object
as an attribute, and ``dir()`` lists lazy names; checked on a throw-away package on disk."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

import vslam
from vslam.exports import lazy_dir, lazy_getattr

INIT = '''
from vslam.exports import lazy_dir, lazy_getattr
_LAZY = {"thing": "sub", "other": "sub"}
__all__ = sorted(_LAZY)
__getattr__ = lazy_getattr(__name__, _LAZY, cache=CACHE)
__dir__ = lazy_dir(__name__, __all__)
'''
SUB = "thing = object()\nother = object()\n"


def _package(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str, cache: bool) -> object:
    """A package ``name`` whose top exports ``thing``/``other`` lazily from ``name.sub``."""
    pkg = tmp_path / name
    pkg.mkdir()
    (pkg / "__init__.py").write_text(INIT.replace("CACHE", str(cache)))
    (pkg / "sub.py").write_text(SUB)
    monkeypatch.syspath_prepend(str(tmp_path))
    for mod in (name, f"{name}.sub"):
        monkeypatch.delitem(sys.modules, mod, raising=False)
    return importlib.import_module(name)


@pytest.mark.parametrize("cache", [False, True])
def test_submodule_imported_on_first_use_only(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                              cache: bool) -> None:
    """Importing the top does not import the submodule; the first lookup does, and returns the
    submodule's own object; with ``cache`` it becomes a plain attribute, without it does not."""
    name = f"lazy_pkg_{int(cache)}"
    pkg = _package(tmp_path, monkeypatch, name, cache)
    assert f"{name}.sub" not in sys.modules
    thing = pkg.thing  # type: ignore[attr-defined]
    sub = sys.modules[f"{name}.sub"]
    assert thing is sub.thing
    assert ("thing" in vars(pkg)) is cache
    assert "other" not in vars(pkg)
    assert pkg.other is sub.other  # type: ignore[attr-defined]


def test_unknown_name_is_an_attribute_error_naming_the_package(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``hasattr`` and ``getattr`` defaults keep working: an unknown name raises AttributeError."""
    pkg = _package(tmp_path, monkeypatch, "lazy_pkg_err", False)
    with pytest.raises(AttributeError, match=r"module 'lazy_pkg_err' has no attribute 'nope'"):
        _ = pkg.nope  # type: ignore[attr-defined]
    assert not hasattr(pkg, "nope")
    assert "lazy_pkg_err.sub" not in sys.modules


def test_dir_lists_lazy_names_before_they_are_resolved(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``dir(pkg)`` (tab completion in a notebook) shows the lazy names and the real ones."""
    pkg = _package(tmp_path, monkeypatch, "lazy_pkg_dir", False)
    names = dir(pkg)
    assert {"thing", "other", "__name__"} <= set(names)
    assert names == sorted(names)
    assert "lazy_pkg_dir.sub" not in sys.modules


def test_hooks_work_without_a_package_on_disk() -> None:
    """The hooks are plain functions of (package, table): here against ``vslam`` itself."""
    from vslam.slam import geometry

    hook = lazy_getattr("vslam", {"invert": "slam.geometry"})
    assert hook("invert") is geometry.invert
    assert "invert" not in vars(vslam)
    assert "Trajectory" in lazy_dir("vslam", ["Trajectory"])()


def test_vslam_top_caches_and_lists_its_names() -> None:
    """``vslam``'s five value types resolve to their modules' classes and are listed by dir()."""
    from vslam.camera import StereoCamera
    from vslam.errors import VslamError
    from vslam.trajectory import Trajectory

    assert vslam.StereoCamera is StereoCamera
    assert vslam.Trajectory is Trajectory and vslam.VslamError is VslamError
    assert vars(vslam)["Trajectory"] is Trajectory
    assert set(vslam.__all__) <= set(dir(vslam))
