"""KITTI odometry stereo reader: ``kitti:ROOT#SEQ`` → rectified grayscale pairs + ground truth.

Layout: ``ROOT/sequences/SEQ/{image_0,image_1}/NNNNNN.png``, ``calib.txt`` (``P0:``, ``P1:``
3×4 projections of the already rectified cameras), ``times.txt`` (s), and optionally
``ROOT/poses/SEQ.txt`` (row-major 3×4 ``[R|t]`` of the left camera in the first left camera's
frame). The location may also be the sequence folder itself. Option ``?gt=FILE`` names another
poses file.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoCamera, StereoFrame
from vslam.errors import CalibrationError, FormatError, InputFileError, SequenceError
from vslam.io.calibration import warn_implausible_baseline
from vslam.io.sequences import BaseSequence, SequenceSpec, decode_gray_image, first_non_increasing
from vslam.trajectory import Trajectory

__all__ = ["KittiSequence", "read_kitti_calib", "read_kitti_poses", "read_kitti_times"]

log = logging.getLogger(__name__)

#: Largest difference (px) between P0's and P1's 3×3 parts read as rounding of the same number.
_P_TOL = 1e-3


def read_kitti_calib(path: Path) -> dict[str, NDArray[np.float64]]:
    """``calib.txt`` as ``{name: 3×4 matrix}`` (lines ``NAME: 12 numbers``)."""
    if not path.is_file():
        raise InputFileError(f"{path}: KITTI calibration file not found")
    out: dict[str, NDArray[np.float64]] = {}
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        name, sep, values = line.partition(":")
        try:
            nums = np.array(values.split(), dtype=np.float64)
        except ValueError as err:
            raise FormatError(f"{path}:{lineno}: expected 'NAME: numbers', got {line!r}") from err
        if not sep or nums.size != 12:
            raise FormatError(
                f"{path}:{lineno}: expected 'NAME: 12 numbers' (3x4 matrix), got {line[:60]!r}"
            )
        out[name.strip()] = nums.reshape(3, 4)
    return out


def _load_numbers(path: Path, what: str, expected: str, ndmin: int) -> NDArray[np.float64]:
    """The numbers of a KITTI text file: InputFileError when it is missing, FormatError
    saying what was ``expected`` when numpy cannot parse it."""
    if not path.is_file():
        raise InputFileError(f"{path}: KITTI {what} file not found")
    try:
        return np.loadtxt(path, dtype=np.float64, ndmin=ndmin)
    except ValueError as err:
        raise FormatError(f"{path}: expected {expected}: {err}") from err


def read_kitti_times(path: Path) -> NDArray[np.float64]:
    """``times.txt`` stamps (s), checked strictly increasing."""
    t = _load_numbers(path, "times", "one timestamp (s) per line", ndmin=1)
    if t.ndim != 1 or t.size == 0:
        raise FormatError(f"{path}: expected one timestamp (s) per line, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        line = int(np.argmin(np.isfinite(t))) + 1
        raise FormatError(f"{path}: non-finite timestamp at line {line}")
    if (i := first_non_increasing(t)) is not None:
        raise FormatError(
            f"{path}: timestamps not strictly increasing at line {i + 1} "
            f"({t[i]:.6f} after {t[i - 1]:.6f})"
        )
    return t


def read_kitti_poses(path: Path, timestamps: NDArray[np.float64], name: str = "") -> Trajectory:
    """KITTI poses file (N×12 row-major ``[R|t]``) stamped with ``timestamps`` (equal count)."""
    rows = _load_numbers(path, "poses", "12 numbers per line", ndmin=2)
    if rows.shape[1] != 12:
        raise FormatError(f"{path}: expected 12 numbers per line, got {rows.shape[1]}")
    if rows.shape[0] != timestamps.shape[0]:
        raise FormatError(
            f"{path}: {rows.shape[0]} poses but times.txt has {timestamps.shape[0]} stamps"
        )
    return Trajectory.from_matrices(timestamps, rows.reshape(-1, 3, 4), name=name)


def _image_size(paths: list[Path]) -> tuple[int, int]:
    """Width and height of the first decodable of the first left images (KITTI's calib.txt
    has no size); a damaged first image is skipped later like any other."""
    first_why = ""
    for path in paths[:10]:
        img, why = decode_gray_image(path)
        if img is not None:
            return int(img.shape[1]), int(img.shape[0])
        first_why = first_why or why
    raise SequenceError(f"{paths[0]}: {first_why}; expected a readable image (it gives the "
                        "image size)")


class KittiSequence(BaseSequence):
    """A KITTI odometry sequence; images are already rectified, so frames are read as-is.

    Pairs whose left or right file is missing are dropped at open time (counted in
    ``skipped_frames``, one warning); files that are empty, truncated or fail to decode are
    dropped while iterating, each with a warning at that frame and a record in ``skipped``.
    """

    OPTIONS: ClassVar[frozenset[str]] = frozenset({"gt"})

    def __init__(self, seq_dir: Path, uri: str = "", gt_path: Path | None = None) -> None:
        seq_dir = Path(seq_dir)
        if not seq_dir.is_dir():
            raise InputFileError(f"{seq_dir}: KITTI sequence folder not found")
        calib_path = seq_dir / "calib.txt"
        calib = read_kitti_calib(calib_path)
        for key in ("P0", "P1"):
            if key not in calib:
                raise FormatError(f"{calib_path}: missing {key}: (left/right gray projection)")
        p0, p1 = calib["P0"], calib["P1"]
        fx = float(p0[0, 0])
        if fx <= 0 or p1[0, 0] <= 0:
            raise CalibrationError(f"{calib_path}: focal length must be > 0, got {fx}")
        # The StereoCamera has one camera matrix (P0's): a P1 with its own fx/cx/cy would put
        # every right pixel elsewhere than P1 says. KITTI's own files have identical 3×3 parts;
        # the tolerance only absorbs the printed digits.
        diff = float(np.abs(p1[:, :3] - p0[:, :3]).max())
        if diff > _P_TOL:
            raise CalibrationError(
                f"{calib_path}: P1's 3x3 part (fx {p1[0, 0]:.7g}, fy {p1[1, 1]:.7g}, "
                f"cx {p1[0, 2]:.7g}, cy {p1[1, 2]:.7g}) differs from P0's (fx {p0[0, 0]:.7g}, "
                f"fy {p0[1, 1]:.7g}, cx {p0[0, 2]:.7g}, cy {p0[1, 2]:.7g}) by up to {diff:.3g} px: "
                f"expected the same camera matrix for the rectified pair (within {_P_TOL} px)"
            )
        off = np.array([p1[1, 3] - p0[1, 3], p1[2, 3] - p0[2, 3]])
        if np.abs(off).max() > _P_TOL:  # a vertical or depth offset: not a horizontal pair
            raise CalibrationError(
                f"{calib_path}: P1[1,3], P1[2,3] differ from P0's by ({off[0]:.6g}, "
                f"{off[1]:.6g}): expected a horizontal rectified pair (only P1[0,3] = -fx·b)"
            )
        baseline = float((p0[0, 3] - p1[0, 3]) / p1[0, 0])
        if not baseline > 0:
            raise CalibrationError(
                f"{calib_path}: stereo baseline from P0/P1 must be > 0 m, got {baseline:.6g} "
                "(are the cameras swapped?)"
            )
        warn_implausible_baseline(baseline, str(calib_path), "P1[0,3] (-fx·b)", fx)
        times = read_kitti_times(seq_dir / "times.txt")
        left_dir, right_dir = seq_dir / "image_0", seq_dir / "image_1"
        for d in (left_dir, right_dir):
            if not d.is_dir():
                raise InputFileError(f"{d}: KITTI image folder not found")
        names = [f"{i:06d}.png" for i in range(times.size)]
        has_left = np.array([(left_dir / n).is_file() for n in names], dtype=bool)
        has_right = np.array([(right_dir / n).is_file() for n in names], dtype=bool)
        keep = has_left & has_right
        if not keep.any():
            raise SequenceError(f"{seq_dir}: no stereo pair found in image_0/ and image_1/")
        width, height = _image_size([left_dir / names[i] for i in np.flatnonzero(keep)])
        camera = StereoCamera(
            fx=fx, fy=float(p0[1, 1]), cx=float(p0[0, 2]),
            cy=float(p0[1, 2]), baseline=baseline, width=width, height=height,
        )
        if gt_path is None:
            cand = seq_dir.parent.parent / "poses" / f"{seq_dir.name}.txt"
            gt_path = cand if cand.is_file() else None
        gt = read_kitti_poses(gt_path, times, name=f"kitti {seq_dir.name} gt") if gt_path else None
        super().__init__(uri or f"kitti:{seq_dir.parent.parent}#{seq_dir.name}", camera, gt)
        self.seq_dir = seq_dir
        self._left_dir, self._right_dir = left_dir, right_dir
        self._names = [n for n, k in zip(names, keep, strict=True) if k]
        self._index = np.flatnonzero(keep)
        self._times = times[keep]
        for why, mask, folder in (("missing left image", ~has_left, left_dir),
                                  ("missing right image", has_left & ~has_right, right_dir)):
            for i in np.flatnonzero(mask):
                self._skip(why, index=int(i), file=folder / names[i])
        if self.skipped_frames:
            log.warning(
                "%s: %d of %d frames have a missing image file and are skipped (%s)",
                self.uri, self.skipped_frames, times.size,
                ", ".join(f"{n} {w}" for w, n in sorted(self.skip_reasons.items())),
            )
        self._skip_past_times(times.size)

    def _skip_past_times(self, n_times: int) -> None:
        """Images numbered past the last line of times.txt have no stamp and are not read:
        each such index is a skipped frame, and one warning gives the counts."""
        past: dict[int, Path] = {}
        counts = []
        for folder in (self._left_dir, self._right_dir):
            found = 0
            for f in folder.glob("*.png"):
                if f.stem.isdigit() and int(f.stem) >= n_times:
                    found += 1
                    past.setdefault(int(f.stem), f)
            counts.append(found)
        if not past:
            return
        for i in sorted(past):
            self._skip("no timestamp (past the end of times.txt)", index=i, file=past[i])
        first, last = min(past), max(past)
        log.warning(
            "%s: %s has %d stamps but image_0/ holds %d and image_1/ %d more images (numbers "
            "%06d..%06d): they have no timestamp and are skipped (times.txt cut short?)",
            self.uri, self.seq_dir / "times.txt", n_times, counts[0], counts[1], first, last,
        )

    @classmethod
    def from_spec(cls, spec: SequenceSpec) -> KittiSequence:
        """Open ``kitti:ROOT#SEQ`` (or ``kitti:ROOT/sequences/SEQ``)."""
        spec.check_params(cls.OPTIONS)
        root = spec.path()
        if not root.exists():
            raise InputFileError(f"{root}: KITTI folder not found")
        if (root / "calib.txt").is_file() and not spec.fragment:
            seq_dir = root
        else:
            seqs_dir = root / "sequences"
            if not seqs_dir.is_dir():
                raise SequenceError(f"{root}: not a KITTI odometry root (no sequences/ folder)")
            found = sorted(p.name for p in seqs_dir.iterdir() if p.is_dir())
            seq = spec.fragment
            if not seq:
                if len(found) != 1:
                    raise SequenceError(
                        f"{spec.uri}: name the sequence with '#SEQ'; found {', '.join(found)}"
                    )
                seq = found[0]
            seq_dir = seqs_dir / seq
            if not seq_dir.is_dir():
                raise SequenceError(
                    f"{spec.uri}: sequence {seq!r} not found in {seqs_dir} "
                    f"(found {', '.join(found) or 'none'})"
                )
        gt = spec.params.get("gt")
        return cls(seq_dir, uri=spec.uri, gt_path=Path(gt).expanduser() if gt else None)

    def __len__(self) -> int:
        return len(self._names)

    def timestamps(self) -> NDArray[np.float64]:
        """Stamps (s) of the frames that will be yielded (missing files excluded)."""
        return self._times.copy()

    def _frames(self) -> Iterator[StereoFrame]:
        w, h = self.camera.width, self.camera.height
        for name, idx, t in zip(self._names, self._index, self._times, strict=True):
            pair = []
            for folder in (self._left_dir, self._right_dir):
                img, why = decode_gray_image(folder / name)
                if img is None:
                    self._skip("unreadable image", why, index=int(idx), file=folder / name,
                               warn=True)
                    break
                if img.shape != (h, w):
                    self._skip("wrong image size",
                               f"{img.shape[1]}x{img.shape[0]}, expected {w}x{h}",
                               index=int(idx), file=folder / name, warn=True)
                    break
                pair.append(img)
            if len(pair) == 2:
                yield StereoFrame(float(t), pair[0], pair[1], int(idx))
