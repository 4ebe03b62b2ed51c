"""Shared pieces of the reader fuzz suite (``tests/fuzz/test_*.py``).

The property every reader must keep: for any input, the call returns a valid value or raises a
:class:`vslam.errors.VslamError`; never another exception type, and no numpy ``RuntimeWarning``
(an overflow or an invalid value on the way is a number nobody checked). Inputs are generated
*nearly valid* (a valid file with one mutation) so the readers' edge paths are exercised.

Example budgets scale with the Hypothesis profile (``tests/conftest.py``): ``examples(base)`` is
``base`` under the default profile (``make test``) and 20 × ``base`` under ``fuzz`` (``make
fuzz``), so the two figures the README states come from one table, :data:`BUDGET`.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from hypothesis import strategies as st

from vslam.errors import VslamError
from vslam.trajectory import Trajectory

__all__ = [
    "BUDGET",
    "FUZZ_FACTOR",
    "LogRecorder",
    "assert_valid_trajectory",
    "call_reader",
    "examples",
    "fresh_dir",
    "unit_quaternions",
]

T = TypeVar("T")

#: Generated cases per reader test under the default profile (``make test``).
BUDGET: dict[str, int] = {
    "tum": 250,
    "kitti": 250,
    "euroc": 250,
    "bag": 50,
    "bag_bytes": 50,
    "uri": 250,
    "settings": 250,
    "grid": 250,
}
#: ``make fuzz`` (profile ``fuzz``) runs this many times more cases per test.
FUZZ_FACTOR = 20


def examples(name: str) -> int:
    """Cases for the reader test ``name`` under the profile chosen by ``HYPOTHESIS_PROFILE``."""
    scale = FUZZ_FACTOR if os.environ.get("HYPOTHESIS_PROFILE", "default") == "fuzz" else 1
    return BUDGET[name] * scale


@contextmanager
def fresh_dir() -> Iterator[Path]:
    """A new empty folder per generated case (pytest's tmp_path is shared by all examples)."""
    d = Path(tempfile.mkdtemp(prefix="vslam-fuzz-"))
    try:
        yield d
    finally:
        shutil.rmtree(d, ignore_errors=True)


def call_reader(fn: Callable[[], T], what: str) -> T | VslamError:
    """Run one reader call: its value, or the VslamError it raised; anything else fails the test
    naming the exception type and the input (``what``)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        try:
            return fn()
        except VslamError as err:
            # one line once the CLI joins the lines of user text (a path may hold a newline)
            assert str(err).strip(), f"empty error message for {what}"
            return err
        except Exception as err:  # the property under test: nothing else may escape
            raise AssertionError(
                f"{type(err).__name__} escaped (expected a value or a VslamError): {err}\n"
                f"input: {what}"
            ) from err


def assert_valid_trajectory(traj: Any, what: str) -> None:
    """A returned trajectory passes its own validation again and holds finite arrays."""
    assert isinstance(traj, Trajectory), f"{what}: returned {type(traj).__name__}"
    n = len(traj)
    assert traj.timestamps.shape == (n,) and traj.positions.shape == (n, 3)
    assert traj.quaternions.shape == (n, 4)
    assert np.isfinite(traj.timestamps).all() and np.isfinite(traj.positions).all()
    np.testing.assert_allclose(np.linalg.norm(traj.quaternions, axis=1), 1.0, atol=1e-9)
    Trajectory(traj.timestamps, traj.positions, traj.quaternions, traj.name)  # re-validates


def unit_quaternions(n: int) -> st.SearchStrategy[np.ndarray]:
    """(n, 4) unit quaternions, drawn as normalised non-degenerate 4-vectors."""
    comp = st.floats(-1.0, 1.0, allow_nan=False)
    vec = st.tuples(comp, comp, comp, comp)

    def norm(rows: list[tuple[float, float, float, float]]) -> np.ndarray:
        q = np.array(rows, dtype=np.float64).reshape(n, 4)
        q[np.linalg.norm(q, axis=1) < 0.1] += (0.0, 0.0, 0.0, 1.0)  # keep away from zero
        return q / np.linalg.norm(q, axis=1, keepdims=True)

    return st.lists(vec, min_size=n, max_size=n).map(norm)


class LogRecorder(logging.Handler):
    """Collects WARNING records of the ``vslam`` loggers during one case (caplog is
    function-scoped and would be shared by all examples)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def __enter__(self) -> LogRecorder:
        logging.getLogger("vslam").addHandler(self)
        return self

    def __exit__(self, *exc: object) -> None:
        logging.getLogger("vslam").removeHandler(self)

    @property
    def warned(self) -> bool:
        """True when any warning was logged."""
        return bool(self.records)


# ----------------------------------------------------------------------------- text tables
#: What a generated case must do: ``same`` — read back exactly the generated poses; ``warn`` —
#: read (all rows kept) with a logged warning; ``error`` — raise a VslamError; ``either`` — a
#: valid value or a VslamError.
EXPECTATIONS = ("same", "warn", "error", "either")

_NON_FINITE = ("nan", "NaN", "inf", "-inf", "Infinity", "1e999", "-1e400")
_letters = st.text(alphabet="abcdfghjklmoqrstuvwxyzABCDGHJKLMOPQRSTUVWXYZ_", min_size=1,
                   max_size=6)


def _render(rows: list[list[str]], delimiter: str) -> str:
    """Rows of fields as text lines (``' '`` delimiter: single spaces)."""
    return "".join(delimiter.join(r) + "\n" for r in rows)


@st.composite
def text_case(
    draw: st.DrawFn,
    rows: list[list[str]],
    *,
    delimiter: str,
    ncols: tuple[int, ...],
    quat_cols: tuple[int, ...] = (),
    stamp_col: int | None = 0,
    header: str = "",
) -> tuple[bytes, str, str]:
    """One nearly valid file made from valid ``rows``: ``(bytes, expectation, description)``.

    Benign variations (comments, blank lines, CRLF, BOM, tabs, spaces after commas) must read
    back the same; one field- or row-level mutation has a known outcome where the format
    defines one (non-finite and non-numeric fields, wrong column counts, non-unit quaternions
    are errors; duplicated and unsorted stamps are kept with a warning); byte-level damage
    (truncation, inserted bytes) may go either way.
    """
    rows = [list(r) for r in rows]
    n = len(rows)
    sep = delimiter
    lines_prefix = ""
    if draw(st.booleans()):
        lines_prefix += header
    if draw(st.booleans()):
        note = draw(st.text(max_size=20)).replace("\n", " ").replace("\r", " ")
        lines_prefix += f"# {note}\n"
    kind = draw(st.sampled_from([
        "none", "nonfinite", "word", "drop_field", "extra_field", "empty_field",
        "dup_row", "swap_rows", "quat_scale", "truncate", "insert_bytes", "empty",
        "only_comments", "blank_lines", "exp_notation",
    ]))
    expect = "same"
    r = draw(st.integers(0, n - 1))
    c = draw(st.integers(0, len(rows[r]) - 1))
    desc = kind
    if kind == "nonfinite":
        rows[r][c] = draw(st.sampled_from(_NON_FINITE))
        expect = "error"
        desc += f" row {r} col {c} = {rows[r][c]}"
    elif kind == "word":
        rows[r][c] = draw(_letters)
        expect = "error"
        desc += f" row {r} col {c} = {rows[r][c]!r}"
    elif kind == "drop_field":
        del rows[r][c]
        expect = "either" if len(rows[r]) in ncols else "error"
    elif kind == "extra_field":
        rows[r].insert(c, draw(st.sampled_from(["0", "1.5", "-3e2"])))
        expect = "either" if len(rows[r]) in ncols else "error"
    elif kind == "empty_field":
        rows[r][c] = ""
        # whitespace tables: the field disappears (one column short); CSV: an empty field
        expect = "error" if sep != " " or len(rows[r]) - 1 not in ncols else "either"
    elif kind == "dup_row":
        rows.insert(r, list(rows[r]))
        expect = "warn" if stamp_col is not None else "either"
    elif kind == "swap_rows" and n >= 2:
        r2 = (r + 1) % n
        rows[r], rows[r2] = rows[r2], rows[r]
        expect = "warn" if stamp_col is not None else "either"
    elif kind == "quat_scale" and quat_cols:
        f = draw(st.sampled_from([0.0, 0.5, 0.99, 1.01, 2.0, 1e6]))
        for k in quat_cols:
            rows[r][k] = repr(float(rows[r][k]) * f)
        expect = "error"
        desc += f" x{f} row {r}"
    elif kind == "empty":
        rows = []
        lines_prefix = ""
        expect = "error"
    elif kind == "only_comments":
        rows = []
        lines_prefix = header or "# nothing\n"
        expect = "error"
    elif kind == "exp_notation":
        rows[r][c] = f"{float(rows[r][c]):.17e}"
        expect = "same" if stamp_col is None or c != stamp_col or sep != "," else "either"
    elif kind in ("swap_rows", "quat_scale"):
        desc += " (not applicable)"
    text = lines_prefix + _render(rows, sep)
    if kind == "blank_lines":
        text = text.replace("\n", "\n\n   \n", draw(st.integers(1, 3)))
    style = draw(st.sampled_from(["lf", "crlf", "bom", "tabs", "pad"]))
    if style == "crlf":
        text = text.replace("\n", "\r\n")
    elif style == "tabs" and sep == " ":
        text = text.replace(" ", "\t")
    elif style == "pad":
        text = text.replace(sep, sep + " ") if sep == "," else text.replace("\n", "  \n")
    data = text.encode("utf-8")
    if style == "bom":
        data = b"\xef\xbb\xbf" + data
    desc += f" [{style}]"
    if kind == "truncate":
        cut = draw(st.integers(0, max(len(data) - 1, 0)))
        data = data[:cut]
        expect = "either"
        desc += f" at byte {cut}"
    elif kind == "insert_bytes":
        at = draw(st.integers(0, len(data)))
        blob = draw(st.binary(min_size=1, max_size=8))
        data = data[:at] + blob + data[at:]
        expect = "either"
        desc += f" {blob!r} at byte {at}"
    return data, expect, desc


def rows_from(mat: np.ndarray, fmt: Callable[[float], str] = repr) -> list[list[str]]:
    """Rows of exact decimal fields (``repr`` round-trips every float64)."""
    return [[fmt(float(v)) for v in row] for row in mat]


def check_outcome(result: object, expect: str, log: LogRecorder, what: str,
                  same: Callable[[Any], None], n_rows: int) -> None:
    """Assert ``result`` (value or VslamError from :func:`call_reader`) meets ``expect``."""
    if expect == "error":
        assert isinstance(result, VslamError), f"accepted, expected an error: {what}"
        return
    if isinstance(result, VslamError):
        assert expect == "either", f"refused ({result}), expected {expect}: {what}"
        return
    assert_valid_trajectory(result, what)
    if expect == "same":
        same(result)
    elif expect == "warn":
        assert len(result) == n_rows + (1 if "dup_row" in what else 0), what
        assert log.warned, f"no warning logged: {what}"
