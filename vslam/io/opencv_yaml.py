"""OpenCV YAML (``%YAML:1.0``, ``cv2.FileStorage``) as ORB-SLAM3 writes its settings files.

:func:`open_opencv_yaml` opens one the way ORB-SLAM3's OpenCV does, with parse errors as one
``FILE:LINE`` line and malformed entries the caller does not read left out; ``read_real`` /
``read_matrix`` / ``read_string`` read typed nodes with errors that name the key. Used by the
camera reader (:mod:`vslam.io.calibration`) and the settings loader
(:mod:`vslam.slam.settings`).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from vslam.arrays import F64
from vslam.errors import FormatError, InputFileError

__all__ = ["open_opencv_yaml", "read_matrix", "read_real", "read_string"]

log = logging.getLogger(__name__)


def read_real(fs: Any, key: str, path: Path, required: bool = True) -> float | None:
    """The number at ``key`` (numeric text too); FormatError when it is missing (if
    ``required``), a list or a mapping."""
    node = fs.getNode(key)
    if node.empty() or node.isNone():
        if required:
            raise FormatError(f"{path}: missing {key} (ORB-SLAM3 settings)")
        return None
    if node.isString():
        try:
            return float(node.string())
        except ValueError as err:
            raise FormatError(f"{path}: {key} must be a number, got {node.string()!r}") from err
    if not (node.isInt() or node.isReal()):  # real() of a list or mapping is DBL_MAX
        raise FormatError(f"{path}: {key} must be a number, got a list or mapping")
    return float(node.real())


def read_matrix(fs: Any, key: str, path: Path, required: bool = True) -> F64 | None:
    """The ``!!opencv-matrix`` at ``key`` as float64; FormatError when missing (if
    ``required``) or not a valid matrix."""
    import cv2

    node = fs.getNode(key)
    if node.empty() or node.isNone():
        if required:
            raise FormatError(f"{path}: missing {key} (ORB-SLAM3 settings, !!opencv-matrix)")
        return None
    try:
        mat = node.mat() if node.isMap() else None
    except cv2.error:  # a mapping that is not a valid !!opencv-matrix (rows/cols/dt/data)
        mat = None
    if mat is None:
        raise FormatError(f"{path}: {key} must be an !!opencv-matrix")
    return np.asarray(mat, dtype=np.float64)


def read_string(fs: Any, key: str) -> str:
    """The text at ``key``, or ``""`` when it is absent or not text."""
    node = fs.getNode(key)
    return node.string() if not node.empty() and node.isString() else ""


_TOP_KEY = re.compile(r"^([A-Za-z_][\w.\-]*)\s*:")
_CV_PARSE_ERROR = re.compile(r"\((\d+)\): ([^'\n]+)")


def _top_keys(lines: list[str]) -> list[tuple[int, str]]:
    """(0-based line, name) of every top-level ``name:`` line of an OpenCV YAML text."""
    return [(i, m.group(1)) for i, ln in enumerate(lines) if (m := _TOP_KEY.match(ln))]


def open_opencv_yaml(
    path: str | Path, droppable: Callable[[str], bool] | None = None,
) -> tuple[Any, list[str]]:
    """Open an OpenCV YAML file (ORB-SLAM3 settings): ``(cv2.FileStorage, dropped keys)``.

    Reads what ORB-SLAM3's own OpenCV reads: comment lines before ``%YAML:1.0`` and a UTF-8
    byte-order mark are fine. A parse error is one :class:`FormatError` naming the line and the
    top-level entry it is in, unless ``droppable(entry)`` says the entry is one the caller does
    not read: that entry is left out (its name returned) and the rest parsed, as for the
    malformed IMU ``Tbc`` matrix of ORB-SLAM3's legacy Stereo-Inertial ``EuRoC.yaml``.
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"{path}: calibration file not found")
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError:
        raise FormatError(f"{path}: not a text file; expected an OpenCV YAML settings file "
                          "(%YAML:1.0)") from None
    if not text.strip():
        raise FormatError(f"{path}: empty file; expected an OpenCV YAML settings file "
                          "(%YAML:1.0)")
    lines = text.splitlines()
    dropped: list[str] = []
    for _ in range(20):  # at most this many malformed entries are left out
        fs = cv2.FileStorage()
        try:
            fs.open("\n".join(lines) + "\n", cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
        except cv2.error as err:
            m = _CV_PARSE_ERROR.search(str(err))
            lineno = int(m.group(1)) if m else 0
            what = m.group(2).strip() if m else str(err).strip().splitlines()[-1][:120]
            keys = [(i, k) for i, k in _top_keys(lines) if i < max(lineno, 1)]
            entry = keys[-1] if keys else None
            if entry is not None and droppable is not None and droppable(entry[1]):
                nxt = [i for i, _ in _top_keys(lines) if i > entry[0]]
                end = nxt[0] if nxt else len(lines)
                log.debug("%s:%d: %s in %s (not read): left out", path, lineno, what, entry[1])
                lines = lines[: entry[0]] + lines[end:]
                dropped.append(entry[1])
                continue
            where = f" (in {entry[1]})" if entry is not None else ""
            raise FormatError(f"{path}:{lineno}: not valid OpenCV YAML{where}: {what}; "
                              "expected an ORB-SLAM3 settings file (%YAML:1.0)") from None
        break
    else:
        raise FormatError(f"{path}: too many malformed entries; expected an OpenCV YAML "
                          "settings file (%YAML:1.0)")
    if not fs.isOpened() or not fs.root().isMap():
        fs.release()
        raise FormatError(f"{path}: expected a mapping of settings (NAME: value lines), as in "
                          "an ORB-SLAM3 settings file (%YAML:1.0)")
    return fs, dropped
