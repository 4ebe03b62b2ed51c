"""Numeric text tables (TUM, KITTI, EuRoC CSV) parsed in one C-level pass, with precise errors.

The fast path is ``numpy.loadtxt``; only when it fails is the file re-scanned line by line to
name the first offending line (wrong column count, non-numeric field), so good files stay fast
and bad files get a one-line message naming the file, the line and what was expected.
"""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from vslam.errors import FormatError, InputFileError
from vslam.trajectory import first_non_unit

__all__ = [
    "NS_STAMP_THRESHOLD",
    "check_quaternions",
    "check_stamps",
    "first_data_line",
    "read_table",
]

log = logging.getLogger(__name__)

#: Stamps above this (≈ year 5138 in seconds) can only be nanoseconds since the epoch.
NS_STAMP_THRESHOLD = 1e14

def _split(line: str, delimiter: str | None) -> list[str]:
    """Fields of one line (whitespace-separated when ``delimiter`` is None)."""
    if delimiter is None:
        return line.split()
    return [f.strip() for f in line.split(delimiter)]


def _existing(path: Path, what: str) -> Path:
    """``path`` itself, or InputFileError naming it when it is missing or a folder."""
    if not path.exists():
        raise InputFileError(f"{path}: {what} file not found")
    if not path.is_file():
        raise InputFileError(f"{path}: expected a {what} file, found a folder")
    return path


def first_data_line(path: Path) -> str | None:
    """The first non-blank, non-comment (``#``) line of a text file, or None if there is none."""
    _existing(Path(path), "trajectory")
    with open(path, encoding="utf-8-sig", errors="replace") as fh:
        for line in fh:
            s = line.strip()
            if s and not s.startswith("#"):
                return s
    return None


def _number(field: str) -> float:
    """``float(field)`` for the plain ASCII decimal spellings numpy's parser takes (Python's
    float() alone would also take ``1_000`` and non-ASCII digits); ValueError otherwise."""
    if not field.isascii() or "_" in field:
        raise ValueError(field)
    return float(field)


def _diagnose(path: Path, ncols: int | tuple[int, ...], delimiter: str | None, what: str
              ) -> NDArray[np.float64]:
    """Scan line by line: FormatError at the first malformed line, else the parsed rows.

    Reached only when ``numpy.loadtxt`` refused the file. Lines holding only whitespace (which
    loadtxt reads as a one-field row when a delimiter is given) and ``#`` comments, also after
    data as loadtxt strips them, are skipped; every data line must have the first one's count.
    """
    allowed = (ncols,) if isinstance(ncols, int) else ncols
    want = " or ".join(str(c) for c in allowed) if len(allowed) < 3 else f">= {min(allowed)}"
    rows: list[list[float]] = []
    with open(path, encoding="utf-8-sig", errors="replace") as fh:
        for lineno, line in enumerate(fh, start=1):
            s = line.partition("#")[0].strip()
            if not s:
                continue
            fields = _split(s, delimiter)
            if len(fields) not in allowed:
                raise FormatError(
                    f"{path} line {lineno}: {len(fields)} columns, expected {want} ({what})"
                )
            if rows and len(fields) != len(rows[0]):
                raise FormatError(
                    f"{path} line {lineno}: {len(fields)} columns, expected {len(rows[0])} as "
                    f"in the first data line ({what})"
                )
            try:
                rows.append([_number(f) for f in fields])
            except ValueError:
                k, f = next((k, f) for k, f in enumerate(fields) if not _is_number(f))
                raise FormatError(
                    f"{path} line {lineno}: column {k + 1} is {f!r}, expected a number ({what})"
                ) from None
    if not rows:
        raise FormatError(f"{path}: no data rows ({what})")
    return np.array(rows, dtype=np.float64)


def _is_number(field: str) -> bool:
    """True when :func:`_number` parses ``field``."""
    try:
        _number(field)
    except ValueError:
        return False
    return True


def read_table(
    path: Path, ncols: int | tuple[int, ...], *, delimiter: str | None = None, what: str = ""
) -> NDArray[np.float64]:
    """(N, C) float64 rows of a numeric text file; ``#`` lines and blank lines are skipped.

    ``ncols`` is the allowed column count (or counts). Raises InputFileError for a missing file
    and FormatError naming the line for a wrong column count or a non-numeric field.
    """
    path = _existing(Path(path), what.split(":")[0] if what else "trajectory")  # e.g. "TUM"
    allowed = (ncols,) if isinstance(ncols, int) else tuple(ncols)
    try:
        with warnings.catch_warnings():  # "input contained no data": reported below instead
            warnings.filterwarnings("ignore", "loadtxt: input contained no data", UserWarning)
            mat = np.loadtxt(path, comments="#", delimiter=delimiter, ndmin=2, dtype=np.float64,
                             encoding="utf-8-sig")
    except ValueError:  # named at its line, or parsed line by line (whitespace-only lines)
        mat = _diagnose(path, allowed, delimiter, what)
    if mat.size == 0:
        raise FormatError(f"{path}: no data rows ({what})")
    if mat.shape[1] not in allowed:
        mat = _diagnose(path, allowed, delimiter, what)
    if not np.isfinite(mat).all():
        row = int(np.argmax(~np.isfinite(mat).all(axis=1)))
        raise FormatError(f"{path}: non-finite value in data row {row + 1} ({what})")
    return mat


def check_quaternions(path: Path, quats: NDArray[np.float64], order: str) -> None:
    """FormatError naming the row when a quaternion is not unit (|‖q‖−1| > UNIT_QUAT_TOL)."""
    norms, i = first_non_unit(quats)
    if i is not None:
        raise FormatError(
            f"{path}: quaternion ({order}) in data row {i + 1} has norm {norms[i]:.6g}, "
            "expected a unit quaternion"
        )


def check_stamps(path: Path | str, stamps: NDArray[np.float64], *, expect: str = "s") -> None:
    """Reject nanosecond stamps where seconds are expected; warn on unsorted/duplicate stamps.

    Unsorted and duplicated stamps are kept (evo keeps them too: association then falls back to
    a linear nearest search for unsorted stamps, and picks among duplicates like evo does).
    """
    if stamps.size == 0:
        return
    if expect == "s" and float(np.max(np.abs(stamps))) > NS_STAMP_THRESHOLD:
        raise FormatError(
            f"{path}: timestamps look like nanoseconds (e.g. {stamps[0]:.0f}); "
            "this format expects seconds: divide by 1e9 (or use the euroc: format)"
        )
    d = np.diff(stamps)
    if (d < 0).any():
        i = int(np.argmax(d < 0)) + 1
        log.warning(
            "%s: timestamps are not sorted (data row %d goes back in time); kept in file order, "
            "associated by linear nearest search as evo does", path, i + 1,
        )
    dup = d == 0
    if dup.any():
        i = int(np.argmax(dup)) + 1
        log.warning(
            "%s: %d duplicated timestamp(s) (first %.9f at data row %d); kept, as evo does",
            path, int(dup.sum()), stamps[i], i + 1,
        )
