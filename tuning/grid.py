"""Parameter grids: the paper's 12 cells, YAML grid files, expansion into cells, stable hashes."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from vslam.errors import InputFileError, SettingsError

__all__ = [
    "PAPER_GRID",
    "Grid",
    "SearchSpace",
    "load_grid",
    "settings_hash",
]

Value = int | float | str | bool


def settings_hash(settings: Mapping[str, Value]) -> str:
    """The SLAM's own settings hash (``vslam.slam.settings.settings_hash``) of a cell.

    One function for the whole workbench: the cell is applied to the default settings, so key
    order, int/float spelling, aliases and keys set to their default all hash alike, and a
    sweep row's hash equals the ``settings_hash`` its run writes to ``run.json``. Raises
    :class:`SettingsError` for a cell the SLAM would refuse.
    """
    from vslam.slam.settings import Settings, apply_overrides
    from vslam.slam.settings import settings_hash as slam_settings_hash

    return slam_settings_hash(apply_overrides(Settings(), [f"{k}={v}" for k, v in
                                                            settings.items()]))


def _value_identity(value: Value) -> tuple[str, object]:
    """What the SLAM reads a grid value as (it parses ``str(value).strip()`` as a number):
    ``1000``, ``1000.0`` and ``"1e3"`` are one value; text that is no number stays text."""
    if isinstance(value, bool):
        return ("bool", value)
    try:
        return ("number", float(str(value).strip()))
    except ValueError:
        return ("text", str(value).strip())


def _check_distinct(key: str, values: Sequence[Value]) -> None:
    """Refuse an axis listing one value twice (after the SLAM's reading of it)."""
    first: dict[tuple[str, object], Value] = {}
    for v in values:
        ident = _value_identity(v)
        if ident in first:
            same = "" if repr(first[ident]) == repr(v) else f" (as {first[ident]!r}: one value)"
            raise SettingsError(f"grid axis {key!r} lists {v!r} twice{same}")
        first[ident] = v


@dataclass(frozen=True)
class Grid:
    """A full-factorial grid: ordered axes ``(key, values)`` plus settings fixed for every cell."""

    axes: tuple[tuple[str, tuple[Value, ...]], ...]
    fixed: tuple[tuple[str, Value], ...] = ()
    name: str = "custom"

    def __post_init__(self) -> None:
        """Refuse an axis without values, one key set twice (also through an alias such as
        ``ThDepth`` for ``Stereo.ThDepth``: the later would silently win, so distinct cells
        would be one run) and an axis listing one value twice (``1000`` and ``1000.0`` are
        one setting, so the grid would claim more cells than it runs)."""
        from vslam.slam.settings import ALIASES

        seen: dict[str, str] = {}  # canonical key -> the spelling that set it
        for key, values in self.axes:
            if not values:
                raise SettingsError(f"grid axis {key!r} has no values")
            canon = ALIASES.get(key, key)
            if canon in seen:
                same = "" if seen[canon] == key else f" (as {seen[canon]!r}: one setting)"
                raise SettingsError(f"grid axis {key!r} appears twice{same}")
            seen[canon] = key
            _check_distinct(key, values)
        fixed_seen: dict[str, str] = {}
        for key, _ in self.fixed:
            canon = ALIASES.get(key, key)
            if canon in seen:
                same = "" if seen[canon] == key else f" (as axis {seen[canon]!r})"
                raise SettingsError(f"grid key {key!r} is both an axis and fixed{same}")
            if canon in fixed_seen:
                raise SettingsError(f"grid key {key!r} is fixed twice (as "
                                    f"{fixed_seen[canon]!r}: one setting)")
            fixed_seen[canon] = key

    @property
    def keys(self) -> list[str]:
        """Every settings key the grid sets."""
        return [k for k, _ in self.axes] + [k for k, _ in self.fixed]

    def cells(self) -> list[dict[str, Value]]:
        """All cells in row-major order of the axes (first axis slowest)."""
        keys = [k for k, _ in self.axes]
        out = []
        for combo in itertools.product(*(v for _, v in self.axes)):
            cell: dict[str, Value] = dict(self.fixed)
            cell.update(zip(keys, combo, strict=True))
            out.append(cell)
        return out

    def __len__(self) -> int:
        n = 1
        for _, values in self.axes:
            n *= len(values)
        return n

    def validate(self, check: Callable[[Mapping[str, Value]], object]) -> None:
        """Run ``check`` (e.g. the SLAM settings validator) on every cell before any run starts."""
        for cell in self.cells():
            check(cell)


#: The paper's Tables I–II: 3 feature counts × 2 FAST thresholds × 2 depth cutoffs = 12 cells.
PAPER_GRID = Grid(
    axes=(
        ("Stereo.ThDepth", (40, 50)),
        ("ORBextractor.nFeatures", (1000, 2000, 3000)),
        ("ORBextractor.iniThFAST", (12, 20)),
    ),
    fixed=(("ORBextractor.minThFAST", 7),),
    name="paper",
)


@dataclass(frozen=True)
class SearchSpace:
    """Continuous/integer ranges for an optuna search: key → (low, high, is_int)."""

    ranges: tuple[tuple[str, float, float, bool], ...]
    fixed: tuple[tuple[str, Value], ...] = ()

    def bound_cells(self) -> list[dict[str, Value]]:
        """The fixed settings alone, then with each range at its low and at its high end (as
        a trial would draw them: integers where the range is)."""
        cells: list[dict[str, Value]] = [dict(self.fixed)]
        for key, low, high, is_int in self.ranges:
            for bound in (low, high):
                cells.append({**dict(self.fixed), key: int(bound) if is_int else float(bound)})
        return cells

    def validate(self, check: Callable[[Mapping[str, Value]], object]) -> None:
        """Run ``check`` (e.g. the SLAM settings validator) on the fixed values and on both
        ends of every range before any trial: a range reaching past the SLAM's limits would
        otherwise run its valid trials and leave the rest refused one by one."""
        for cell in self.bound_cells():
            check(cell)


def _scalar(path: Path, key: str, value: Any) -> Value:
    if isinstance(value, (bool, int, float, str)):
        return value
    raise SettingsError(f"{path}: value of {key!r} must be a number or string, got {value!r}")


def _bound(path: Path, key: str, name: str, value: Any) -> float:
    """A finite ``low``/``high`` of a search range: a number, or text that is one (PyYAML reads
    ``1e3`` as a string); a bool, list or non-finite value is refused."""
    try:
        num = float(value) if isinstance(value, (int, float, str)) else math.nan
    except ValueError:
        num = math.nan
    if isinstance(value, bool) or not math.isfinite(num):
        raise SettingsError(f"{path}: range for {key!r}: {name} must be a finite number, "
                            f"got {value!r}")
    return num


class _DuplicateKey(yaml.YAMLError):
    """A mapping in the grid file lists one key twice (PyYAML would keep the last)."""

    def __init__(self, key: object, line: int) -> None:
        super().__init__(f"key {key!r} listed twice")
        self.key = key
        self.line = line


class _UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` refusing a mapping that lists one key twice: a copy-pasted axis
    would otherwise run only the second list, silently."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[object] = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                duplicate = key in seen
            except TypeError:  # an unhashable key: SafeLoader refuses it itself
                break
            if duplicate:
                raise _DuplicateKey(key, key_node.start_mark.line + 1)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


#: The options a search range reads; any other (``step``, ``log``, ``integer``) is refused.
RANGE_OPTIONS = ("low", "high", "int")


def _range(path: Path, key: str, values: dict[Any, Any]) -> tuple[str, float, float, bool]:
    """A ``{low: L, high: H[, int: true]}`` range; a missing bound, an option it does not
    read (it would change what was asked for unseen) or a non-bool ``int`` is refused."""
    unknown = [str(o) for o in values if o not in RANGE_OPTIONS]
    if unknown:
        raise SettingsError(f"{path}: range for {key!r}: unknown option {unknown[0]!r} "
                            f"(expected only {', '.join(RANGE_OPTIONS)})")
    if "low" not in values or "high" not in values:
        raise SettingsError(f"{path}: range for {key!r} needs 'low' and 'high'")
    low, high = (_bound(path, key, name, values[name]) for name in ("low", "high"))
    if not low < high:
        raise SettingsError(f"{path}: range for {key!r} needs low < high")
    is_int = values.get("int", False)
    if not isinstance(is_int, bool):
        raise SettingsError(f"{path}: range for {key!r}: int must be true or false, "
                            f"got {is_int!r}")
    return (str(key), low, high, is_int)


def load_grid(spec: str) -> Grid | SearchSpace:
    """``paper`` or a YAML file: ``{grid: {KEY: [values…]}, fixed: {KEY: value}}``.

    A top-level mapping of keys to lists is accepted as a plain grid. A key whose value is
    ``{low: L, high: H[, int: true]}`` makes the file a search space for ``--search optuna``.
    Whatever would be silently dropped is refused naming it: a key listed twice, a top-level
    key beside ``grid:``/``fixed:`` (a mis-indented setting, a ``fixd:`` typo), a range
    option other than low/high/int.
    """
    if spec == "paper":
        return PAPER_GRID
    path = Path(spec)
    if not path.is_file():
        raise InputFileError(f"{path}: grid file not found (use --grid paper or a YAML file)")
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except OSError as err:
        raise InputFileError(f"{path}: cannot read the grid file ({err.strerror or err})") from err
    except UnicodeDecodeError:
        raise SettingsError(f"{path}: not a UTF-8 text file; expected a YAML grid file") from None
    try:
        doc = yaml.load(text, Loader=_UniqueKeyLoader)  # a SafeLoader: no arbitrary objects
    except _DuplicateKey as err:
        raise SettingsError(f"{path}: line {err.line}: key {err.key!r} listed twice; list "
                            f"each key once") from None
    except (yaml.YAMLError, RecursionError) as err:
        raise SettingsError(f"{path}: not valid YAML ({err.__class__.__name__})") from err
    if not isinstance(doc, dict) or not doc:
        raise SettingsError(f"{path}: expected a mapping of settings keys to value lists")
    if "grid" in doc or "fixed" in doc:
        stray = [k for k in doc if k not in ("grid", "fixed")]
        if stray:
            raise SettingsError(f"{path}: top-level key {stray[0]!r} beside 'grid:'/'fixed:'; "
                                f"put it under grid: (an axis) or fixed: (one value)")
    axes_doc = doc.get("grid", doc if "fixed" not in doc else {})
    fixed_doc = doc.get("fixed", {}) or {}
    if not isinstance(axes_doc, dict) or not isinstance(fixed_doc, dict):
        raise SettingsError(f"{path}: 'grid' and 'fixed' must be mappings")
    fixed = tuple((str(k), _scalar(path, k, v)) for k, v in fixed_doc.items())
    ranges: list[tuple[str, float, float, bool]] = []
    axes: list[tuple[str, tuple[Value, ...]]] = []
    for key, values in axes_doc.items():
        if key in ("grid", "fixed"):
            continue
        if isinstance(values, dict):
            ranges.append(_range(path, key, values))
        elif isinstance(values, Sequence) and not isinstance(values, str):
            axes.append((str(key), tuple(_scalar(path, key, v) for v in values)))
        else:
            axes.append((str(key), (_scalar(path, key, values),)))
    if ranges and axes:
        raise SettingsError(f"{path}: mix of value lists and ranges; use one kind per file")
    if ranges:
        return SearchSpace(tuple(ranges), fixed)
    if not axes:
        raise SettingsError(f"{path}: no grid axes found")
    try:
        return Grid(tuple(axes), fixed, name=path.stem)
    except SettingsError as err:
        raise SettingsError(f"{path}: {err}") from None
