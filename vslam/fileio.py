"""Output files that never clobber partial results: atomic JSON writes (temp file + rename).

The temp file is created with mode 0666 filtered by the process umask (as ``open()`` does), so
the results are as readable as any other file the user writes; ``tempfile.mkstemp`` would make
them 0600.
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from typing import Any

from vslam.errors import VslamError

__all__ = ["OutputPathError", "write_json_atomic"]


class OutputPathError(VslamError, OSError):
    """An output path cannot be written (it is a folder, or its folder cannot be created)."""


def _check_target(path: Path) -> None:
    """OutputPathError naming ``path`` when it is a folder or its parent is not a folder."""
    if path.is_dir():
        raise OutputPathError(f"{path}: is a folder, expected a file path to write")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise OutputPathError(f"{path}: {parent} is a file, expected a folder")
            break


def _create_exclusive(path: Path, mode: int = 0o666) -> int:
    """Create ``path`` exclusively (O_EXCL) with ``mode`` & ~umask; returns the descriptor."""
    return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)


def write_json_atomic(path: Path, payload: Any) -> None:
    """Write JSON via a temp file + rename so a crash never leaves a half-written file.

    Raises OutputPathError (one line) when ``path`` is a folder or cannot be created.
    """
    path = Path(path)
    _check_target(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputPathError(f"{path.parent}: cannot create the folder ({err.strerror})") from err
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
        try:
            fd = _create_exclusive(tmp)
            break
        except FileExistsError:
            continue
        except OSError as err:
            raise OutputPathError(f"{path}: cannot write ({err.strerror})") from err
    else:  # pragma: no cover - 100 collisions of 32 random bits
        raise OutputPathError(f"{path}: cannot create a temporary file next to it")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(payload, fh, indent=2, sort_keys=False)
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
