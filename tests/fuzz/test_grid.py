"""Fuzz: sweep grid files (``tuning.grid.load_grid``): YAML documents of grid axes, fixed
settings and optuna ranges, valid ones with one mutation, damaged text and raw bytes.

Property: a valid Grid/SearchSpace or a VslamError, never another exception; a valid grid file
reads back as the axes and fixed values written.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml
from hypothesis import event, given, settings
from hypothesis import strategies as st

from tests.support.fuzz import call_reader, examples, fresh_dir
from tuning.grid import Grid, SearchSpace, load_grid
from vslam.errors import SettingsError, VslamError

KEYS = ["ORBextractor.nFeatures", "ORBextractor.iniThFAST", "Stereo.ThDepth", "ThDepth",
        "ORBextractor.scaleFactor", "Camera.fps"]
numbers = st.one_of(st.integers(-10**6, 10**6), st.floats(-1e6, 1e6, allow_nan=False))
scalars = st.one_of(numbers, st.text(max_size=8), st.booleans())
odd_values = st.one_of(
    st.none(), st.floats(), st.integers(), st.text(max_size=8), st.binary(max_size=4),
    st.lists(st.one_of(st.none(), st.floats(), st.text(max_size=4), st.lists(st.integers(),
                                                                             max_size=2)),
             max_size=3),
    st.dictionaries(st.sampled_from(["low", "high", "int", "x"]),
                    st.one_of(st.none(), st.floats(), st.text(max_size=4), st.booleans(),
                              st.lists(st.integers(), max_size=2)), max_size=4),
)


@st.composite
def grid_doc(draw: st.DrawFn) -> tuple[Any, str]:
    """(document, kind): a valid grid, a valid range file, or one of them with a part replaced
    by an odd value."""
    # one key per SLAM setting: ThDepth is Stereo.ThDepth's alias (two axes on it are refused)
    keys = draw(st.lists(st.sampled_from(KEYS), min_size=1, max_size=3,
                         unique_by=lambda k: "Stereo.ThDepth" if k == "ThDepth" else k))
    kind = draw(st.sampled_from(["grid", "plain", "range", "odd"]))
    if kind == "range":
        axes: dict[str, Any] = {}
        for k in keys:
            lo = draw(st.floats(-1e3, 1e3))
            axes[k] = {"low": lo, "high": lo + draw(st.floats(0.5, 1e3)),
                       "int": draw(st.booleans())}
        return {"grid": axes}, kind
    # an axis lists each value once as the SLAM reads it (1000 and 1000.0 are one: refused)
    axes = {k: draw(st.lists(numbers, min_size=1, max_size=3, unique_by=float))
            for k in keys[:-1]}
    fixed = {keys[-1]: draw(numbers)} if len(keys) > 1 and draw(st.booleans()) else {}
    if not fixed:
        axes[keys[-1]] = draw(st.lists(numbers, min_size=1, max_size=3, unique_by=float))
    if kind == "plain":
        return axes, kind
    doc: dict[str, Any] = {"grid": axes, "fixed": fixed} if fixed else {"grid": axes}
    if kind == "odd":
        where = draw(st.sampled_from(["axis", "fixed", "grid", "top", "doc"]))
        val = draw(odd_values)
        if where == "axis":
            axes[keys[0]] = val
        elif where == "fixed":
            doc["fixed"] = {keys[0]: val} if draw(st.booleans()) else val
        elif where == "grid":
            doc["grid"] = val
        elif where == "top":
            doc[draw(st.text(max_size=5))] = val
        else:
            doc = val
        kind = f"odd {where}"
    return doc, kind


def _dump(doc: Any) -> str:
    """YAML text of a document (binary values as !!binary, as PyYAML writes them)."""
    return yaml.safe_dump(doc, allow_unicode=True)


@st.composite
def grid_file(draw: st.DrawFn) -> tuple[bytes, Any, str]:
    """(file bytes, document or None when damaged, description)."""
    doc, kind = draw(grid_doc())
    text = _dump(doc)
    damage = draw(st.sampled_from(["none", "none", "truncate", "insert", "tabs", "bytes",
                                   "anchor", "tag"]))
    if damage == "none":
        return text.encode(), doc, kind
    data = text.encode()
    if damage == "truncate":
        data = data[: draw(st.integers(0, len(data)))]
    elif damage == "insert":
        at = draw(st.integers(0, len(data)))
        data = data[:at] + draw(st.binary(min_size=1, max_size=6)) + data[at:]
    elif damage == "tabs":
        data = data.replace(b"  ", b"\t")
    elif damage == "bytes":
        data = draw(st.binary(max_size=64))
    elif damage == "anchor":  # a billion-laughs style alias chain (small) and a merge key
        data = b"a: &x [1, 2]\nb: &y [*x, *x]\ngrid: {ORBextractor.nFeatures: *y}\n<<: {z: 1}\n"
    else:
        data = b"grid: !!python/object/apply:os.system ['true']\n"
    return data, None, f"{kind} {damage}"


def _check_value(value: Grid | SearchSpace, doc: Any, what: str) -> None:
    """A returned grid/space is well-formed, and equal to the document when it was valid."""
    if isinstance(value, SearchSpace):
        for _k, lo, hi, _is_int in value.ranges:
            assert math.isfinite(lo) and math.isfinite(hi) and lo < hi, what
        return
    assert isinstance(value, Grid), what
    assert len(value) >= 1 and len(value.cells()) == len(value), what
    for _k, vals in value.axes:
        assert vals and all(isinstance(v, (bool, int, float, str)) for v in vals), what
    if isinstance(doc, dict) and doc.get("grid") is not None and not what.startswith("odd"):
        want = {str(k): tuple(v) for k, v in doc["grid"].items()}
        assert dict(value.axes) == want, what
        assert dict(value.fixed) == dict(doc.get("fixed", {})), what


@settings(max_examples=examples("grid"))
@given(grid_file())
def test_fuzz_load_grid(case: tuple[bytes, Any, str]) -> None:
    """load_grid on one generated file: a valid Grid/SearchSpace or a VslamError; a valid
    document reads back as written."""
    data, doc, desc = case
    with fresh_dir() as d:
        path = d / "grid.yaml"
        path.write_bytes(data)
        what = f"{desc}: {data[:400]!r}"
        result = call_reader(lambda: load_grid(str(path)), what)
    event(f"{desc.split()[0]} -> {'error' if isinstance(result, VslamError) else 'value'}")
    if doc is not None and desc in ("grid", "plain", "range"):
        assert not isinstance(result, VslamError), f"valid grid refused ({result}): {what}"
    if not isinstance(result, VslamError):
        _check_value(result, doc, what)


def test_regression_inputs_the_fuzzing_found(tmp_path: Path) -> None:
    """Grid files that once escaped as UnicodeDecodeError/ValueError/TypeError, or gave an
    infinite optuna range, are one SettingsError naming the file; ``low: 1e3`` (a string to
    PyYAML) still reads as 1000."""
    path = tmp_path / "g.yaml"
    bad = [b"\x80", b"grid:\n  Stereo.ThDepth: {low: abc, high: 2}\n",
           b"grid:\n  Stereo.ThDepth: {low: [1], high: 2}\n",
           b"grid:\n  Stereo.ThDepth: {low: -.inf, high: 2}\n",
           b"grid:\n  Stereo.ThDepth: {low: 1, high: .inf}\n",
           b"grid:\n  Stereo.ThDepth: []\n",
           # the fuzz oracle's own blind spots once the rules tightened: a value listed twice
           # (1000 and 1000.0 are one run) and two axes on one setting through its alias
           b"grid:\n  ORBextractor.iniThFAST: [0, 0]\n",
           b"grid:\n  ORBextractor.nFeatures: [1000, 1000.0]\n",
           b"grid:\n  ThDepth: [40]\n  Stereo.ThDepth: [50]\n"]
    for data in bad:
        path.write_bytes(data)
        result = call_reader(lambda: load_grid(str(path)), repr(data))
        assert isinstance(result, SettingsError) and str(path) in str(result), (data, result)
    path.write_bytes(b"grid:\n  Stereo.ThDepth: {low: 1e1, high: 1e3}\n")
    space = load_grid(str(path))
    assert isinstance(space, SearchSpace)
    assert space.ranges == (("Stereo.ThDepth", 10.0, 1000.0, False),)
