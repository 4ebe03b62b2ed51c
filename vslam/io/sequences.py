"""One facade over every stereo-sequence source: ``open_sequence(uri) -> StereoSequence``.

URI schemes (a registry maps scheme → opener class, in the style of rosbags' ``AnyReader``):

- ``euroc:PATH`` — ASL folder (``PATH/mav0/cam0``…), see :mod:`vslam.io.euroc`;
- ``kitti:PATH#SEQ`` — KITTI odometry root with ``sequences/SEQ``, see :mod:`vslam.io.kitti`;
- ``bag:PATH?left=T&right=T&gt=T&calib=FILE&tol=0.005`` — ROS 1/2 bag, see
  :mod:`vslam.io.bag_stereo`;
- ``synthetic:NAME?key=value…`` — delegated to ``vslam.io.synthetic.open_synthetic``.

A bare path is auto-detected: a folder holding ``mav0`` → euroc, a folder holding
``sequences/`` → kitti, a ``.bag``/``.db3``/``.mcap`` file (or a ROS 2 bag folder with
``metadata.yaml``) → bag.

Every source subclasses :class:`vslam.io.base.BaseSequence` (re-exported here).
"""

from __future__ import annotations

import importlib
import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol
from urllib.parse import parse_qsl

import numpy as np
from numpy.typing import NDArray

from vslam.errors import SequenceError, VslamError
from vslam.io.base import BaseSequence, SkippedFrame
from vslam.sequence import StereoSequence

__all__ = [
    "BAG_SUFFIXES",
    "MAX_PAIRING_TOL",
    "BaseSequence",
    "SequenceInfo",
    "SequenceOpener",
    "SequenceSpec",
    "SkippedFrame",
    "check_tolerance",
    "decode_gray_image",
    "describe_sequence",
    "detect_scheme",
    "first_non_increasing",
    "ns_to_seconds",
    "open_sequence",
    "opener_registry",
    "parse_uri",
    "read_gray_image",
    "seconds_to_ns",
    "to_gray_u8",
]

log = logging.getLogger(__name__)

#: File suffixes read as ROS bags when a bare path is given.
BAG_SUFFIXES = (".bag", ".db3", ".mcap")


def ns_to_seconds(ns: NDArray[np.int64] | list[int]) -> NDArray[np.float64]:
    """Integer nanoseconds to float seconds, rounded once (exact inverse of seconds_to_ns)."""
    arr = np.asarray(ns, dtype=np.int64)
    whole, frac = np.divmod(arr, 1_000_000_000)
    return whole.astype(np.float64) + frac.astype(np.float64) * 1e-9


def first_non_increasing(stamps: NDArray[np.int64] | NDArray[np.float64]) -> int | None:
    """Index i ≥ 1 of the first stamp not after stamp i − 1 (None: strictly increasing), so
    every reader names the same entry in its error."""
    bad = np.flatnonzero(np.diff(stamps) <= 0)
    return int(bad[0]) + 1 if bad.size else None


def seconds_to_ns(seconds: NDArray[np.float64] | list[float]) -> NDArray[np.int64]:
    """Float seconds to integer nanoseconds without the ~128 ns error of ``round(s * 1e9)``."""
    s = np.asarray(seconds, dtype=np.float64)
    whole = np.floor(s)
    frac_ns = np.rint((s - whole) * 1e9).astype(np.int64)
    return whole.astype(np.int64) * 1_000_000_000 + frac_ns


#: How a complete file of each format ends (a truncated one does not): PNG's IEND chunk with
#: its CRC, JPEG's end-of-image marker. Checked before decoding because a truncated JPEG
#: decodes to a partly grey image with no error, and libpng prints to the terminal.
_PNG_END = b"IEND\xaeB`\x82"
_JPEG_END = b"\xff\xd9"


def decode_gray_image(path: Path) -> tuple[NDArray[np.uint8] | None, str]:
    """Read an image file as uint8 grayscale: ``(image, "")``, or ``(None, why)`` when the
    file is missing, empty, truncated or undecodable (the caller counts and reports it).

    Colour images are converted with ``cv2.COLOR_BGR2GRAY``; 16-bit images are scaled by 1/256
    (12-bit or less data warned once per folder).
    """
    import cv2

    try:
        data = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        return None, "file missing"
    except OSError as err:
        return None, f"cannot be read ({err.strerror or err})"
    n = int(data.size)
    if n == 0:
        return None, "empty file (0 bytes), expected an image"
    raw = data[:8].tobytes()
    if raw.startswith(b"\x89PNG") and _PNG_END not in data[-64:].tobytes():
        return None, f"truncated PNG ({n} bytes, no IEND chunk at the end)"
    if raw.startswith(b"\xff\xd8") and _JPEG_END not in data[-1024:].tobytes():
        return None, f"truncated JPEG ({n} bytes, no end-of-image marker)"
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        return None, f"cannot be decoded as an image ({n} bytes; corrupted?)"
    return to_gray_u8(img, str(path.parent)), ""


def read_gray_image(path: Path) -> NDArray[np.uint8] | None:
    """Read an image file as uint8 grayscale; None if missing or undecodable (caller counts it).

    :func:`decode_gray_image` also says why.
    """
    return decode_gray_image(path)[0]


#: A 16-bit image whose largest value is below this holds at most 12 significant bits.
LOW_BITS_MAX = 4096
_low_bits_checked: set[str] = set()


def _warn_low_bits(img16: NDArray[np.uint16], where: str) -> None:
    """Warn once per ``where`` (an image folder, a bag topic) when 16-bit data use 12 bits or
    fewer: the fixed 1/256 scale then leaves 16 grey levels or fewer (a nearly black image).
    Only each ``where``'s first non-black image is looked at (a bit depth is the camera's, not the
    frame's), so a sequence of full-range images costs no per-frame scan.

    The scale is not adapted instead: neither PNG as OpenCV decodes it nor ROS mono16 records
    the bit depth, and a depth guessed from each image's content would scale a dark frame up
    and a bright one not, or left and right differently; a fixed scale keeps every frame of
    both cameras the same function of its pixel values."""
    if not where or where in _low_bits_checked:
        return
    top = int(img16.max()) if img16.size else 0
    if top > 0:  # an all-black first frame says nothing of the bit depth: look at the next
        _low_bits_checked.add(where)
    if 0 < top < LOW_BITS_MAX:
        log.warning("%s: 16-bit images with values only up to %d (12-bit or less data?) become "
                    "0..%d of 255 after the fixed 1/256 scale, nearly black; convert them to "
                    "8 bit with their real bit depth (12-bit data: value >> 4)", where, top,
                    top >> 8)


def to_gray_u8(img: NDArray[np.generic], where: str = "") -> NDArray[np.uint8]:
    """Any decoded OpenCV image (gray/BGR/BGRA, 8/16 bit) to contiguous uint8 grayscale.

    16-bit values are scaled by 1/256; with ``where`` (the folder or topic, for the message),
    data using 12 bits or fewer are warned once per ``where`` (see :func:`_warn_low_bits`)."""
    import cv2

    if img.dtype == np.uint16:
        _warn_low_bits(img, where)
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    if img.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        img = cv2.cvtColor(img, code) if img.shape[2] in (3, 4) else img[:, :, 0]
    return np.ascontiguousarray(img)


@dataclass(frozen=True)
class SequenceSpec:
    """A parsed sequence URI: ``scheme:location?key=value&…#fragment``."""

    uri: str
    scheme: str
    location: str
    params: Mapping[str, str] = field(default_factory=dict)
    fragment: str = ""

    def path(self) -> Path:
        """The location as a path (``~`` expanded)."""
        return _expanduser(self.location)

    def check_params(self, allowed: frozenset[str] | set[str]) -> None:
        """Raise SequenceError naming unknown query keys and the allowed ones."""
        unknown = sorted(set(self.params) - allowed)
        if unknown:
            raise SequenceError(
                f"{self.uri}: unknown option(s) {', '.join(unknown)} for {self.scheme}: "
                f"expected some of {', '.join(sorted(allowed)) or '(none)'}"
            )


class SequenceOpener(Protocol):
    """What a registry entry must offer: a classmethod turning a spec into a sequence."""

    @classmethod
    def from_spec(cls, spec: SequenceSpec) -> StereoSequence: ...


class _SyntheticOpener:
    """Registry adapter delegating ``synthetic:NAME?k=v`` to ``vslam.io.synthetic``."""

    @classmethod
    def from_spec(cls, spec: SequenceSpec) -> StereoSequence:
        """Open the named synthetic sequence with the query as string parameters."""
        try:
            module = importlib.import_module("vslam.io.synthetic")
        except ImportError as err:
            raise SequenceError(
                f"{spec.uri}: the synthetic world is not available ({err})"
            ) from err
        return module.open_synthetic(spec.location, dict(spec.params))


def _lazy(module: str, name: str) -> Callable[[], type]:
    def load() -> type:
        return getattr(importlib.import_module(module), name)

    return load


_REGISTRY: dict[str, Callable[[], type]] = {
    "euroc": _lazy("vslam.io.euroc", "EurocSequence"),
    "kitti": _lazy("vslam.io.kitti", "KittiSequence"),
    "bag": _lazy("vslam.io.bag_stereo", "BagStereoSequence"),
    "synthetic": lambda: _SyntheticOpener,
}


def opener_registry() -> dict[str, Callable[[], type]]:
    """A copy of the scheme → (lazy) opener-class mapping."""
    return dict(_REGISTRY)


def detect_scheme(path: Path) -> str | None:
    """Guess the scheme of a bare path from what is on disk (None if nothing fits)."""
    if path.is_dir():
        if (path / "mav0").is_dir() or path.name == "mav0":
            return "euroc"
        if (path / "sequences").is_dir():
            return "kitti"
        if (path / "metadata.yaml").is_file():
            return "bag"
        return None
    if path.suffix.lower() in BAG_SUFFIXES:
        return "bag"
    return None


def _expanduser(text: str) -> Path:
    """``Path(text).expanduser()``, or the path as written when ``~user`` names no user (then
    it does not exist and is reported as such, instead of a RuntimeError)."""
    try:
        return Path(text).expanduser()
    except RuntimeError:
        return Path(text)


#: Largest left/right stamp pairing tolerance (s) accepted: far above any stereo rig's skew,
#: while a larger one would pair frames of different instants.
MAX_PAIRING_TOL = 1.0


def check_tolerance(tol: float, where: str) -> float:
    """``tol`` (s) as a float if it is a finite pairing tolerance in 0..MAX_PAIRING_TOL, else
    SequenceError naming ``where`` and the option."""
    try:
        value = float(tol)
    except (TypeError, ValueError) as err:
        raise SequenceError(f"{where}: tol={tol!r}: expected a number of seconds") from err
    if not (math.isfinite(value) and 0.0 <= value <= MAX_PAIRING_TOL):
        raise SequenceError(f"{where}: tol={tol!r}: expected a finite left/right pairing "
                            f"tolerance in 0..{MAX_PAIRING_TOL:g} s")
    return value


def parse_uri(uri: str) -> SequenceSpec:
    """Split ``scheme:location?query#fragment``; a bare path is auto-detected from disk."""
    text = uri.strip()
    if not text:
        raise SequenceError("empty sequence URI: expected e.g. 'kitti:PATH#SEQ' or 'euroc:PATH'")
    scheme, sep, rest = text.partition(":")
    if not sep or scheme not in _REGISTRY:
        bare = text.partition("?")[0]
        path = _expanduser(bare)
        guessed = detect_scheme(path)
        if guessed is None and "#" in bare:
            path = _expanduser(bare.rpartition("#")[0])
            guessed = detect_scheme(path)
        if guessed is None:
            if sep and len(scheme) > 1 and "/" not in scheme:
                raise SequenceError(
                    f"{uri}: unknown sequence scheme {scheme!r}: expected one of "
                    f"{', '.join(sorted(_REGISTRY))}"
                )
            what = "does not exist" if not path.exists() else "is not a recognised sequence"
            raise SequenceError(
                f"{uri}: {what} (expected an EuRoC folder with mav0/, a KITTI root with "
                f"sequences/, a .bag/.db3/.mcap bag, or a scheme prefix like 'kitti:')"
            )
        scheme, rest = guessed, text
    location, _, query = rest.partition("?")
    fragment = ""
    if "#" in query:
        query, _, fragment = query.partition("#")
    elif "#" in location:
        location, _, fragment = location.rpartition("#")
    try:
        pairs = parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query))
    except ValueError as err:
        raise SequenceError(f"{uri}: malformed query {query!r}: expected key=value&…") from err
    keys = [k for k, _ in pairs]
    repeated = sorted({k for k in keys if keys.count(k) > 1})
    if repeated:
        raise SequenceError(f"{uri}: option(s) {', '.join(repeated)} given more than once: "
                            "expected each key once")
    params = dict(pairs)
    if not location:
        raise SequenceError(f"{uri}: missing location after '{scheme}:'")
    return SequenceSpec(uri=text, scheme=scheme, location=location, params=params,
                        fragment=fragment)


def open_sequence(uri: str) -> StereoSequence:
    """Open a stereo sequence named by URI (see module docstring); errors are SequenceError.

    Backend failures that are not already workbench errors (OS errors, decoder errors, rosbags
    errors) are re-raised as ``SequenceError`` naming the URI, with the original as cause.
    """
    spec = parse_uri(uri)
    opener = _REGISTRY[spec.scheme]()
    try:
        return opener.from_spec(spec)
    except VslamError:
        raise
    except (OSError, ValueError, KeyError, RuntimeError, TypeError, AssertionError,
            ArithmeticError, _cv2_error()) as err:
        raise SequenceError(f"{spec.uri}: cannot open: {err}") from err


def _cv2_error() -> type[BaseException]:
    """OpenCV's exception class (OpenCV is imported by every image-reading backend anyway)."""
    import cv2

    return cv2.error


@dataclass(frozen=True)
class SequenceInfo:
    """What a sequence holds, for ``vslam info`` and for checking a bag before a sweep."""

    uri: str
    kind: str
    frames: int
    rate_hz: float
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    baseline: float
    start: float
    duration: float
    skipped_frames: int
    gt_poses: int
    gt_start: float | None
    gt_duration: float | None
    gt_path_length: float | None
    gt_frames_covered: int

    def as_dict(self) -> dict[str, object]:
        """JSON-ready mapping of the fields."""
        return dict(self.__dict__)

    def lines(self) -> list[str]:
        """Human-readable summary, one fact per line."""
        out = [
            f"sequence    {self.uri} ({self.kind})",
            f"frames      {self.frames}" + (f" ({self.skipped_frames} skipped)"
                                            if self.skipped_frames else ""),
            f"rate        {self.rate_hz:.3f} Hz",
            f"resolution  {self.width}x{self.height}",
            f"camera      fx {self.fx:.4f}  fy {self.fy:.4f}  cx {self.cx:.4f}  cy {self.cy:.4f}",
            f"baseline    {self.baseline:.4f} m (bf {self.fx * self.baseline:.4f} px·m)",
            f"duration    {self.duration:.3f} s (start {self.start:.6f} s)",
        ]
        if self.gt_poses:
            out.append(
                f"ground truth {self.gt_poses} poses over {self.gt_duration:.3f} s "
                f"(start {self.gt_start:.6f} s, path {self.gt_path_length:.3f} m); "
                f"covers {self.gt_frames_covered}/{self.frames} frames"
            )
        else:
            out.append("ground truth none")
        return out


def describe_sequence(seq: StereoSequence) -> SequenceInfo:
    """Summarise a sequence from its stamps and camera (images are not read when avoidable)."""
    stamps_of = getattr(seq, "timestamps", None)
    stamps = (np.asarray(stamps_of(), dtype=np.float64) if callable(stamps_of)
              else np.array([f.timestamp for f in seq], dtype=np.float64))
    dt = np.diff(stamps)
    rate = float(1.0 / np.median(dt)) if dt.size and np.median(dt) > 0 else 0.0
    gt = seq.ground_truth
    cam = seq.camera
    has_gt = gt is not None and len(gt) > 0
    covered = 0
    if has_gt:
        assert gt is not None
        covered = int(((stamps >= gt.timestamps[0]) & (stamps <= gt.timestamps[-1])).sum())
    return SequenceInfo(
        uri=seq.uri, kind=type(seq).__name__, frames=len(seq), rate_hz=rate,
        width=cam.width, height=cam.height, fx=cam.fx, fy=cam.fy, cx=cam.cx, cy=cam.cy,
        baseline=cam.baseline, start=float(stamps[0]) if stamps.size else 0.0,
        duration=float(stamps[-1] - stamps[0]) if stamps.size else 0.0,
        skipped_frames=int(getattr(seq, "skipped_frames", 0)),
        gt_poses=len(gt) if has_gt and gt is not None else 0,
        gt_start=float(gt.timestamps[0]) if has_gt and gt is not None else None,
        gt_duration=gt.duration() if has_gt and gt is not None else None,
        gt_path_length=gt.path_length() if has_gt and gt is not None else None,
        gt_frames_covered=covered,
    )
