"""The test tree stays a package tree (issue 18 item 6): ``tests/`` is never on ``sys.path``, so
``tests/tuning/`` or ``tests/control_loop/`` cannot shadow the real packages, and helpers are
imported as ``tests.support.<name>``, never by bare name.

Checked from the files (:mod:`ast`) and from this very test process's ``sys.path``/modules.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import control_loop
import reports
import tuning
import vslam

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
#: Filename prefixes that belong in a mirrored directory, not in ``tests/`` itself.
MIRRORED = ("test_io_", "test_synthetic_", "test_control_", "test_tuning_", "test_metrics_",
            "test_reports_", "test_cli_", "test_bad_input", "test_fuzz_", "test_slam_")


def _test_dirs() -> list[Path]:
    """Every directory under ``tests/`` (itself included) that holds a test module."""
    return sorted({p.parent for p in TESTS.rglob("test_*.py")} | {TESTS})


def test_every_test_directory_is_a_package() -> None:
    """A test directory without ``__init__.py`` would be put on ``sys.path`` by pytest."""
    chains = {a for d in _test_dirs() for a in (d, *d.parents) if a.is_relative_to(TESTS)}
    missing = sorted(str(a.relative_to(ROOT)) for a in chains if not (a / "__init__.py").is_file())
    assert not missing, f"test directories without __init__.py: {missing}"


def test_tests_dir_not_on_sys_path_and_packages_are_real() -> None:
    """pytest inserted the repository root, not ``tests/``; the packages are the library's."""
    inside = [p for p in sys.path if p and Path(p).resolve().is_relative_to(TESTS)]
    assert not inside, f"directories under tests/ on sys.path: {inside}"
    for mod in (vslam, tuning, control_loop, reports):
        path = Path(mod.__file__ or "").resolve()
        assert not path.is_relative_to(TESTS), f"{mod.__name__} imported from {path}"
        assert path == ROOT / mod.__name__ / "__init__.py", f"{mod.__name__} from {path}"


def test_no_top_level_module_comes_from_tests() -> None:
    """Nothing imported so far in this process is a top-level module found under ``tests/``."""
    bad = {name: m.__file__ for name, m in list(sys.modules.items())
           if "." not in name and name != "tests" and getattr(m, "__file__", None)
           and Path(m.__file__).resolve().is_relative_to(TESTS)}
    assert not bad, f"top-level modules loaded from tests/: {bad}"


def test_helpers_are_imported_through_the_tests_package() -> None:
    """No ``import x``/``from x import`` of a module that lives under ``tests/`` by bare name."""
    local = {p.stem for p in TESTS.rglob("*.py")} - {"__init__", "conftest"}
    local -= {"vslam", "tuning", "control_loop", "reports"}
    bad = []
    for path in sorted(TESTS.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0
                     and node.module else [])
            bad += [f"{path.relative_to(ROOT)}:{node.lineno} {n}" for n in names
                    if n.split(".")[0] in local]
    assert not bad, f"bare imports of test-tree modules (use tests.support.<name>): {bad}"


def test_support_dir_cannot_shadow_when_run_as_script_dir() -> None:
    """``python tests/support/x.py`` puts ``tests/support`` on ``sys.path``: no package names."""
    names = {p.stem if p.suffix == ".py" else p.name for p in (TESTS / "support").iterdir()}
    assert not names & {"vslam", "tuning", "control_loop", "reports", "tests"}


def test_flat_files_are_mirrored() -> None:
    """Test modules of a mirrored package live in its directory, not flat in ``tests/``."""
    flat = sorted(p.name for p in TESTS.glob("test_*.py") if p.name.startswith(MIRRORED))
    assert not flat, f"move these into the mirrored directories (tests/README.md): {flat}"


#: The library packages whose modules each have a test module (issue 18 item 6).
LIBRARY = ("vslam", "tuning", "control_loop", "reports")


def mirrored_test_path(module: Path) -> Path:
    """Where the test module of library ``module`` lives: ``vslam/a/b.py`` ->
    ``tests/a/test_b.py``, ``vslam/b.py`` -> ``tests/test_b.py``, ``tuning/b.py`` ->
    ``tests/tuning/test_b.py`` (tests/README.md)."""
    parts = module.relative_to(ROOT).parts
    dirs = parts[1:-1] if parts[0] == "vslam" else parts[:-1]
    return TESTS.joinpath(*dirs, f"test_{module.stem}.py")


def test_mirrored_test_path_rule() -> None:
    """The rule, on one module of each kind."""
    assert mirrored_test_path(ROOT / "vslam/slam/frontend/stereo.py") == (
        TESTS / "slam/frontend/test_stereo.py")
    assert mirrored_test_path(ROOT / "vslam/trajectory.py") == TESTS / "test_trajectory.py"
    assert mirrored_test_path(ROOT / "tuning/grid.py") == TESTS / "tuning/test_grid.py"


def test_every_library_module_has_a_test_module() -> None:
    """Each ``.py`` of the library (package ``__init__``/``__main__`` aside) has a test module at
    its mirrored path, holding at least one test function."""
    missing, empty = [], []
    for pkg in LIBRARY:
        for module in sorted((ROOT / pkg).rglob("*.py")):
            if module.name in ("__init__.py", "__main__.py"):
                continue
            test = mirrored_test_path(module)
            if not test.is_file():
                missing.append(str(module.relative_to(ROOT)))
            elif not any(isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)
                         and n.name.startswith("test")
                         for n in ast.walk(ast.parse(test.read_text(encoding="utf-8")))):
                empty.append(str(test.relative_to(ROOT)))
    assert not missing, f"library modules without a test module at the mirrored path: {missing}"
    assert not empty, f"test modules without a test function: {empty}"
