"""The tree's shape (issue 18): module and function sizes, private names kept inside their
package, and the one import direction cli → reports → tuning/control_loop → vslam.

Read from the source with :mod:`ast` (nothing is imported), so a violation is named by
``file:line`` and the rule it breaks, whoever's file it is.
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: The library packages the rules cover (``vslam/cli`` is inside ``vslam``).
PACKAGES = ("vslam", "tuning", "control_loop", "reports")
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80

#: Import layers, top to bottom: a module may import its own layer's package or any layer
#: below it, never one above; ``tuning`` and ``control_loop`` share a layer and do not
#: import each other.
LAYERS: dict[str, int] = {"vslam.cli": 3, "reports": 2, "tuning": 1, "control_loop": 1,
                          "vslam": 0}


@dataclass(frozen=True)
class Module:
    """One library source file: its path, dotted name and parsed tree."""

    path: Path
    name: str
    tree: ast.Module
    text: str

    @property
    def where(self) -> str:
        """The path relative to the repository, for messages."""
        return str(self.path.relative_to(ROOT))

    @property
    def package(self) -> str:
        """The dotted name of the package directory the file sits in."""
        parts = self.name.split(".")
        return ".".join(parts if self.path.name == "__init__.py" else parts[:-1])


def _dotted(path: Path) -> str:
    """``vslam/io/base.py`` → ``vslam.io.base``; a package's ``__init__.py`` → the package."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@cache
def modules() -> tuple[Module, ...]:
    """Every ``.py`` file of the library packages, parsed once per test session."""
    out = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            text = path.read_text(encoding="utf-8")
            out.append(Module(path, _dotted(path), ast.parse(text, str(path)), text))
    return tuple(out)


def _is_private(name: str) -> bool:
    """``_x`` is private; dunders (``__version__``) are not."""
    return name.startswith("_") and not name.startswith("__")


def _is_module(dotted: str) -> bool:
    """Whether ``dotted`` names a module or package file of the repository."""
    base = ROOT.joinpath(*dotted.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def _package_of(dotted: str) -> str:
    """The package directory holding the module ``dotted`` (a package is its own)."""
    if (ROOT.joinpath(*dotted.split(".")) / "__init__.py").is_file():
        return dotted
    return dotted.rpartition(".")[0]


def _absolute(mod: Module, node: ast.ImportFrom) -> str:
    """The absolute module name of a (possibly relative) ``from … import``."""
    if not node.level:
        return node.module or ""
    base = mod.package.split(".")
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, *([node.module] if node.module else [])])


def imports(mod: Module) -> Iterator[tuple[int, str]]:
    """``(line, module)`` of every import in ``mod``, also inside functions, including
    ``from M import sub`` as ``M.sub`` when ``sub`` is a module and
    ``importlib.import_module("M")`` with a literal name."""
    for node in ast.walk(mod.tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            target = _absolute(mod, node)
            yield node.lineno, target
            for alias in node.names:
                if _is_module(f"{target}.{alias.name}"):
                    yield node.lineno, f"{target}.{alias.name}"
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr == "import_module" and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            yield node.lineno, node.args[0].value


def layer_of(dotted: str) -> str | None:
    """The layer key a module belongs to (longest prefix), or None outside the library."""
    best = None
    for key in LAYERS:
        if (dotted == key or dotted.startswith(key + ".")) and (best is None
                                                                or len(key) > len(best)):
            best = key
    return best


# ----------------------------------------------------------------------------- the rules
def long_modules() -> list[str]:
    """Rule (a): modules over :data:`MAX_MODULE_LINES` lines."""
    return [f"{m.where}:1: module has {m.text.count(chr(10))} lines (rule: at most "
            f"{MAX_MODULE_LINES} per module)"
            for m in modules() if m.text.count("\n") > MAX_MODULE_LINES]


def long_functions() -> list[str]:
    """Rule (b): functions (and methods) over :data:`MAX_FUNCTION_LINES` lines."""
    out = []
    for m in modules():
        for node in ast.walk(m.tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    out.append(f"{m.where}:{node.lineno}: function {node.name} has {n} lines "
                               f"(rule: at most {MAX_FUNCTION_LINES} per function)")
    return out


def _module_aliases(mod: Module) -> dict[str, str]:
    """Local names bound to library modules by ``import a.b as c`` / ``from a import b``."""
    names: dict[str, str] = {}
    for node in ast.walk(mod.tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.asname:
                    names[alias.asname] = alias.name
                else:
                    names[alias.name.split(".")[0]] = alias.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom):
            target = _absolute(mod, node)
            for alias in node.names:
                if _is_module(f"{target}.{alias.name}"):
                    names[alias.asname or alias.name] = f"{target}.{alias.name}"
    return names


def _dotted_attr(node: ast.Attribute) -> tuple[str, str] | None:
    """``a.b.c._x`` → ``("a.b.c", "_x")`` when the chain is plain names, else None."""
    parts: list[str] = []
    value: ast.expr = node.value
    while isinstance(value, ast.Attribute):
        parts.append(value.attr)
        value = value.value
    if not isinstance(value, ast.Name):
        return None
    return ".".join([value.id, *reversed(parts)]), node.attr


def _private_in_path(dotted: str) -> tuple[str, str] | None:
    """``a._b.c`` → ``("a._b", "_b")``: the first private module of an import path."""
    parts = dotted.split(".")
    for i, part in enumerate(parts):
        if _is_private(part):
            return ".".join(parts[: i + 1]), part
    return None


def _private_uses(mod: Module) -> Iterator[tuple[int, str, str]]:
    """``(line, module, name)`` of every private name ``mod`` takes from a library module:
    ``from X import _x``, a private module in an import path, or ``module._x``."""
    for node in ast.walk(mod.tree):
        if isinstance(node, ast.ImportFrom):
            target = _absolute(mod, node)
            paths = [target]
            yield from ((node.lineno, target, a.name) for a in node.names if _is_private(a.name))
        elif isinstance(node, ast.Import):
            paths = [a.name for a in node.names]
        else:
            continue
        for found in filter(None, map(_private_in_path, paths)):
            yield node.lineno, *found
    aliases = _module_aliases(mod)
    for node in ast.walk(mod.tree):
        chain = (_dotted_attr(node) if isinstance(node, ast.Attribute)
                 and _is_private(node.attr) else None)
        if chain is None:
            continue
        head, _, rest = chain[0].partition(".")
        target = ".".join(p for p in (aliases.get(head, ""), rest) if p)
        if head in aliases and _is_module(target):
            yield node.lineno, target, node.attr


def private_crossings() -> list[str]:
    """Rule (c): a private name (``_x``) of one package directory used from another."""
    return [f"{m.where}:{line}: uses private {name} of {target} from package {m.package} "
            "(rule: private names stay in their package)"
            for m in modules() for line, target, name in _private_uses(m)
            if layer_of(target) is not None and _package_of(target) != m.package]


def upward_imports() -> list[str]:
    """Rule (d): imports against cli → reports → tuning/control_loop → vslam."""
    out = []
    for m in modules():
        here = layer_of(m.name)
        assert here is not None
        for line, target in imports(m):
            there = layer_of(target)
            if there is None or there == here:
                continue
            if LAYERS[there] >= LAYERS[here]:
                out.append(f"{m.where}:{line}: {m.name} ({here}) imports {target} ({there}) "
                           "(rule: imports run cli -> reports -> tuning/control_loop -> vslam; "
                           "tuning and control_loop do not import each other)")
    return out


# ----------------------------------------------------------------------------- the tests
def _report(violations: list[str]) -> str:
    return f"{len(violations)} violation(s):\n" + "\n".join(violations)


def test_no_module_over_600_lines() -> None:
    """(a) Every library module stays within 600 lines."""
    violations = long_modules()
    assert not violations, _report(violations)


def test_no_function_over_80_lines() -> None:
    """(b) Every library function stays within 80 lines."""
    violations = long_functions()
    assert not violations, _report(violations)


def test_no_private_name_crosses_a_package() -> None:
    """(c) No package reaches into another package's private names."""
    violations = private_crossings()
    assert not violations, _report(violations)


def test_imports_run_one_way() -> None:
    """(d) cli → reports → tuning/control_loop → vslam, and nothing back up."""
    violations = upward_imports()
    assert not violations, _report(violations)


# ----------------------------------------------------------------------------- the checker
def _source(files: dict[str, str]) -> tuple[Module, ...]:
    """Parse made-up files as if they were in the repository (for the checker's own test)."""
    out = []
    for rel, text in files.items():
        path = ROOT / rel
        out.append(Module(path, _dotted(path), ast.parse(text), text))
    return tuple(out)


def test_the_checks_see_what_they_claim(monkeypatch: pytest.MonkeyPatch) -> None:
    """Each rule flags a planted violation at its line and passes the allowed forms, so a
    green layout test means the tree is clean, not that the checker is blind."""
    long_body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    planted = _source({
        "tuning/planted.py": (
            "import control_loop.scenarios\n"                      # 1: sideways import
            "from vslam.io.sequences import _REGISTRY\n"           # 2: private name
            "from tuning.store import _COLS\n"                     # 3: same package: fine
            "from vslam.io import sequences as s\n"                # 4: upward? no, down: fine
            "y = s._lazy\n"                                        # 5: private attribute
            "def f() -> None:\n"                                   # 6: 81 lines
            f"{long_body}\n"
            + "\n" * (MAX_MODULE_LINES - MAX_FUNCTION_LINES - 5)),
        "vslam/planted.py": "def g() -> None:\n    import reports.html\n",  # 2: upward
        "reports/planted.py": "import vslam.cli.main\nimport tuning\n",      # 1: upward, 2 ok
    })
    monkeypatch.setattr(sys.modules[__name__], "modules", lambda: planted)
    assert [v.split(" (rule")[0] for v in upward_imports()] == [
        "tuning/planted.py:1: tuning.planted (tuning) imports control_loop.scenarios "
        "(control_loop)",
        "vslam/planted.py:2: vslam.planted (vslam) imports reports.html (reports)",
        "reports/planted.py:1: reports.planted (reports) imports vslam.cli.main (vslam.cli)",
    ]
    assert [v.split(":")[:2] for v in private_crossings()] == [
        ["tuning/planted.py", "2"], ["tuning/planted.py", "5"]]
    assert [v.split(":")[:2] for v in long_functions()] == [["tuning/planted.py", "6"]]
    assert len(long_modules()) == 1 and "module has 601 lines" in long_modules()[0]
