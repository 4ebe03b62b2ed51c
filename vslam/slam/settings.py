"""SLAM settings under their ORB-SLAM3 names: typed, frozen, validated, loadable from YAML.

``load_settings(path)`` reads an ORB-SLAM3 stereo settings file as is (OpenCV ``%YAML:1.0``,
legacy ``Camera.*``/``Camera.bf``/``ThDepth`` or v1 ``Camera1.*``/``Stereo.*``; the file opened
by :mod:`vslam.io.opencv_yaml`, the camera read by :mod:`vslam.io.calibration`), warning once
about keys it does not read;
``apply_overrides(settings, ["ORBextractor.nFeatures=2000"])`` changes keys by name, rejecting
unknown keys (listing the valid ones) and out-of-range values with :class:`SettingsError`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vslam.camera import StereoCamera
from vslam.errors import InputFileError, SettingsError

__all__ = [
    "KEYS",
    "Settings",
    "apply_overrides",
    "canonical_values",
    "load_settings",
    "settings_hash",
    "valid_keys",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class _Key:
    """One settable key: its ORB-SLAM3 name, the dataclass field, type and inclusive range."""

    name: str
    field: str
    kind: type
    lo: float
    hi: float
    doc: str


#: Every settable key by ORB-SLAM3 name (plus workbench keys under ``Tracking.*``/``System.*``).
KEYS: dict[str, _Key] = {
    k.name: k
    for k in (
        _Key(
            "ORBextractor.nFeatures",
            "n_features",
            int,
            50,
            50000,
            "keypoints per image over the whole pyramid",
        ),
        _Key(
            "ORBextractor.scaleFactor",
            "scale_factor",
            float,
            1.001,
            2.0,
            "scale between pyramid levels",
        ),
        _Key("ORBextractor.nLevels", "n_levels", int, 1, 16, "pyramid levels"),
        _Key(
            "ORBextractor.iniThFAST",
            "ini_th_fast",
            int,
            1,
            254,
            "FAST threshold tried first in each cell",
        ),
        _Key(
            "ORBextractor.minThFAST",
            "min_th_fast",
            int,
            1,
            254,
            "FAST threshold for cells where iniThFAST finds nothing",
        ),
        _Key(
            "Stereo.ThDepth",
            "th_depth",
            float,
            1.0,
            1000.0,
            "close/far depth cutoff as a multiple of the baseline",
        ),
        _Key(
            "Camera.fps",
            "fps",
            float,
            0.0,
            1000.0,
            "frame rate: keyframe/relocalisation window of round(fps) frames; 0 = a "
            "10-frame window whatever the sequence's rate (not read from its timestamps)",
        ),
        _Key(
            "Tracking.maxLostFrames",
            "max_lost_frames",
            int,
            1,
            100000,
            "failed relocalisations in a row before a new map is started",
        ),
        _Key(
            "System.LoopClosing",
            "loop_closing",
            int,
            0,
            1,
            "1 = loop closing on (when the back-end is available)",
        ),
    )
}

#: Legacy ORB-SLAM2/3 spellings accepted in files and overrides.
ALIASES: dict[str, str] = {"ThDepth": "Stereo.ThDepth"}


@dataclass(frozen=True, slots=True)
class Settings:
    """Typed SLAM settings; defaults are ORB-SLAM3's stereo defaults.

    ``camera`` is the rectified stereo camera read from a settings file, or ``None`` (the
    sequence's own calibration is then used). ``source`` names the file it came from.
    ``deterministic`` runs local mapping and loop closing inline at each keyframe with every
    random choice seeded, so a run repeats byte for byte (``vslam run --deterministic``); it
    is how the system runs, not a tuning value, so it stays out of :meth:`to_dict` and the
    settings hash.
    """

    n_features: int = 1000
    scale_factor: float = 1.2
    n_levels: int = 8
    ini_th_fast: int = 20
    min_th_fast: int = 7
    th_depth: float = 40.0
    fps: float = 0.0
    max_lost_frames: int = 30
    loop_closing: int = 1
    camera: StereoCamera | None = None
    source: str = ""
    deterministic: bool = False

    def __post_init__(self) -> None:
        where = self.source or "settings"
        if not isinstance(self.deterministic, bool):
            raise SettingsError(
                f"{where}: deterministic must be True or False, got {self.deterministic!r}"
            )
        for key in KEYS.values():
            _check_range(key, getattr(self, key.field), where)
        if self.fps > 0 and round(self.fps) < 1:
            raise SettingsError(
                f"{where}: Camera.fps={self.fps:g} rounds to a keyframe window of 0 frames; "
                "expected 0 (a 10-frame window) or a rate above 0.5"
            )
        if self.min_th_fast > self.ini_th_fast:
            raise SettingsError(
                f"{where}: ORBextractor.minThFAST ({self.min_th_fast}) must be <= "
                f"ORBextractor.iniThFAST ({self.ini_th_fast})"
            )

    def to_dict(self) -> dict[str, Any]:
        """Values by ORB-SLAM3 key name (and the camera, if any) for run records."""
        out: dict[str, Any] = {k.name: getattr(self, k.field) for k in KEYS.values()}
        if self.camera is not None:
            out["camera"] = dataclasses.asdict(self.camera)
        return out

    def depth_threshold(self, camera: StereoCamera) -> float:
        """Close/far cutoff in metres: ``ThDepth × baseline``."""
        return float(self.th_depth * camera.baseline)


def valid_keys() -> list[str]:
    """The keys ``apply_overrides`` accepts (ORB-SLAM3 names), sorted."""
    return sorted(KEYS)


def _check_range(key: _Key, value: Any, where: str) -> None:
    """Raise SettingsError unless ``value`` has the key's type and lies in its range."""
    if key.kind is int and (isinstance(value, bool) or not isinstance(value, int)):
        raise SettingsError(f"{where}: {key.name} must be an integer, got {value!r}")
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SettingsError(f"{where}: {key.name} must be a finite number, got {value!r}")
    if not key.lo <= value <= key.hi:
        raise SettingsError(
            f"{where}: {key.name}={value} is out of range [{key.lo:g}, {key.hi:g}] ({key.doc})"
        )


def _convert(key: _Key, raw: Any, where: str) -> int | float:
    """Turn a raw string/number into the key's type (integers must be integral)."""
    try:
        val = float(raw)
    except (TypeError, ValueError):
        raise SettingsError(f"{where}: {key.name} expects a number, got {raw!r}") from None
    if key.kind is int:
        if not math.isfinite(val) or val != int(val):
            raise SettingsError(f"{where}: {key.name} must be an integer, got {raw!r}")
        return int(val)
    return val


def _canonical(name: str) -> str | None:
    """The canonical key for a name or alias, or None when unknown."""
    name = ALIASES.get(name, name)
    return name if name in KEYS else None


def apply_overrides(settings: Settings, overrides: Iterable[str]) -> Settings:
    """Return ``settings`` with ``KEY=VALUE`` overrides applied (ORB-SLAM3 key names)."""
    changes: dict[str, Any] = {}
    for item in overrides:
        if "=" not in item:
            raise SettingsError(f"override {item!r}: expected KEY=VALUE")
        name, raw = (s.strip() for s in item.split("=", 1))
        canon = _canonical(name)
        if canon is None:
            raise SettingsError(
                f"unknown settings key {name!r}; valid keys: {', '.join(valid_keys())}"
            )
        key = KEYS[canon]
        val = _convert(key, raw, "override")
        _check_range(key, val, "override")
        changes[key.field] = val
    return dataclasses.replace(settings, **changes)


def canonical_values(settings: Settings) -> dict[str, Any]:
    """:meth:`Settings.to_dict` with each key's value in its declared type (``35`` of a float
    key as ``35.0``), as settings files and ``--set`` already give them; the camera as is."""
    out = settings.to_dict()
    for key in KEYS.values():
        if key.kind is float:
            out[key.name] = float(out[key.name])
    return out


def settings_hash(settings: Settings) -> str:
    """Stable 16-hex-digit hash over the values (not the source path) of ``settings``, each
    in its key's declared type (:func:`canonical_values`): ``Settings(th_depth=35)`` and
    ``--set Stereo.ThDepth=35`` hash alike, and every hash of settings read from a file,
    ``--set`` or a sweep cell is the one earlier versions gave."""
    payload = canonical_values(settings)
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), default=float)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------- file loading
#: Settings-file keys the camera is read from (by :mod:`vslam.io.calibration`, the one
#: ORB-SLAM3 calibration parser): legacy ``Camera.*``/``LEFT.*``/``RIGHT.*`` and v1 ``Camera1.*``,
#: ``Camera2.*``, ``Stereo.*``.
CAMERA_KEYS: frozenset[str] = frozenset({
    "File.version", "Camera.type", "Camera.width", "Camera.height", "Stereo.b", "Stereo.T_c1_c2",
    *(f"Camera.{k}" for k in ("fx", "fy", "cx", "cy", "bf", "k1", "k2", "p1", "p2", "k3")),
    *(f"Camera{i}.{k}" for i in (1, 2)
      for k in ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4")),
    *(f"{side}.{m}" for side in ("LEFT", "RIGHT") for m in ("K", "D", "R", "P", "width", "height")),
})
#: Keys whose presence means the file describes a camera.
_CAMERA_MARKERS = ("Camera.fx", "Camera1.fx", "LEFT.K")
#: ORB-SLAM3 keys with no effect on the poses (viewer layout; colour order, which only matters
#: for colour images; the float copy of LEFT.R): ignored, logged at info level.
INERT_PREFIXES = ("Viewer.",)
INERT_KEYS: frozenset[str] = frozenset({"Camera.RGB", "LEFT.Rf", "RIGHT.Rf"})
#: ORB-SLAM3 keys for what this stereo workbench does not do (IMU fusion, atlas files, image
#: resizing, RGB-D, far-point culling): listed in the unused-keys warning, refused by strict.
UNUSED_PREFIXES = ("IMU.",)
UNUSED_KEYS: frozenset[str] = frozenset({
    "Tbc", "DepthMapFactor", "Camera.newWidth", "Camera.newHeight",
    "Camera.imageScale", "Camera.bFishEye", "System.LoadAtlasFromFile",
    "System.SaveAtlasToFile", "System.thFarPoints", "Stereo.T_b_c1",
    *(f"Camera.{k}" for k in ("lappingBegin", "lappingEnd")),
    *(f"Camera{i}.{k}" for i in (1, 2) for k in ("overlappingBegin", "overlappingEnd")),
})


def _read_scalar(fs: Any, name: str, where: str) -> Any:
    """A number or string node of an open cv2.FileStorage (a matrix or list is an error)."""
    node = fs.getNode(name)
    if node.isString():
        return node.string()
    if node.isInt() or node.isReal():
        return node.real()
    raise SettingsError(f"{where}: {name} must be a number, got a {node.type()} node "
                        "(list, matrix or mapping)")


def _is_inert(name: str) -> bool:
    return name in INERT_KEYS or name.startswith(INERT_PREFIXES)


def _is_unused(name: str) -> bool:
    return name in UNUSED_KEYS or name.startswith(UNUSED_PREFIXES)


def _is_read(name: str) -> bool:
    return name in KEYS or name in ALIASES or name in CAMERA_KEYS


def _unread_report(unknown: list[str], unused: list[str]) -> str:
    """``unknown: a (did you mean b?), c; not used here: d, e`` for warnings and errors."""
    import difflib

    known = sorted({*KEYS, *ALIASES, *CAMERA_KEYS, *UNUSED_KEYS})
    parts = []
    if unknown:
        named = []
        for name in unknown:
            close = difflib.get_close_matches(name, known, n=1, cutoff=0.8)
            named.append(f"{name} (did you mean {close[0]}?)" if close else name)
        parts.append(f"not ORB-SLAM3 settings keys: {', '.join(named)}")
    if unused:
        parts.append("ORB-SLAM3 keys this stereo workbench does not implement (IMU, atlas, "
                     f"resizing): {', '.join(unused)}")
    return "; ".join(parts)


def load_settings(path: str | Path, *, strict: bool = False) -> Settings:
    """Read an ORB-SLAM3 stereo settings file (OpenCV ``%YAML:1.0``) into :class:`Settings`.

    The keys of :data:`KEYS` (and ``ThDepth``) are read and validated; the camera is read by
    :mod:`vslam.io.calibration` and, when the file gives a raw rig (v1 ``Camera1.*`` PinHole or
    KannalaBrandt8, legacy ``LEFT.*``), rectified as the sequence readers rectify (alpha 0) so
    it can be compared with the sequence's. Keys the file holds but no run reads (unknown
    names, typos, IMU/atlas keys) are listed in one warning; ``strict`` refuses them. Viewer
    keys and ``Camera.RGB`` change nothing and pass. A malformed entry of an unused or inert key
    (the IMU ``Tbc`` matrix of ORB-SLAM3's legacy Stereo-Inertial ``EuRoC.yaml``) is left out
    and named in the warning; a file with no key a run reads is refused.
    """
    from vslam.io.opencv_yaml import open_opencv_yaml

    p = Path(path)
    if not p.is_file():
        raise InputFileError(f"settings file not found: {p}")
    fs, dropped = open_opencv_yaml(
        p, droppable=lambda k: not strict and (_is_unused(k) or _is_inert(k)))
    try:
        names = [str(k) for k in fs.root().keys()]  # noqa: SIM118 - FileNode
        _refuse_repeated(names, p)
        changes: dict[str, Any] = {}
        spelled: dict[str, tuple[str, Any]] = {}  # field -> (the name it was read from, value)
        for name in names:
            canon = _canonical(name)
            if canon is None:
                continue
            key = KEYS[canon]
            val = _convert(key, _read_scalar(fs, name, str(p)), str(p))
            _check_range(key, val, str(p))
            if key.field in spelled and spelled[key.field][1] != val:
                other, was = spelled[key.field]
                raise SettingsError(
                    f"{p}: {other}: {was:g} and {name}: {val:g} are two spellings of "
                    f"{key.name} with different values; expected one of them (or equal values)"
                )
            spelled[key.field] = (name, val)
            changes[key.field] = val
        camera = _read_camera(fs, p, names)
    finally:
        fs.release()
    present = [*names, *dropped]
    unknown = sorted(n for n in present
                     if not (_is_read(n) or _is_inert(n) or _is_unused(n)))
    unused = sorted(n for n in present if _is_unused(n))
    inert = sorted(n for n in present if _is_inert(n))
    if not changes and camera is None and not any(n in CAMERA_KEYS for n in names):
        found = ", ".join(present[:8]) + (", ..." if len(present) > 8 else "")
        raise SettingsError(
            f"{p}: none of the keys a stereo run reads (ORBextractor.nFeatures/scaleFactor/"
            f"nLevels/iniThFAST/minThFAST, Stereo.ThDepth or ThDepth, Camera.fps, Camera.fx or "
            f"Camera1.fx camera entries); found {found or 'no keys'}; expected an ORB-SLAM3 "
            "stereo settings file"
        )
    if unknown or unused or dropped:
        report = _unread_report(unknown, unused)
        if dropped:
            report += f"{'; ' if report else ''}malformed, left out: {', '.join(dropped)}"
        if strict:
            raise SettingsError(f"{p}: --strict refuses keys no run reads: {report}")
        log.warning("%s: %d key(s) ignored (defaults and the sequence's calibration apply "
                    "instead): %s", p, len({*unknown, *unused, *dropped}), report)
    if inert:
        log.info("%s: keys without effect on the poses ignored: %s", p, ", ".join(inert))
    return Settings(camera=camera, source=str(p), **changes)


def _refuse_repeated(names: list[str], path: Path) -> None:
    """SettingsError naming the keys a run reads that the file gives more than once (OpenCV
    keeps both entries and reads the first, so an override appended to a copied file would be
    silently ignored)."""
    read = [n for n in names if _is_read(n)]
    repeated = sorted({n for n in read if read.count(n) > 1})
    if repeated:
        raise SettingsError(
            f"{path}: {', '.join(repeated)} given more than once; expected each key once "
            "(OpenCV would read the first and ignore the rest)"
        )


def _read_camera(fs: Any, path: Path, names: list[str]) -> StereoCamera | None:
    """The file's rectified stereo camera, or None when it describes none (or gives no image
    size, which a raw rig needs and the comparison with the sequence would miss; warned)."""
    from vslam.io.calibration import StereoRig, orbslam3_calibration_from_storage, rectify

    if not any(n in names for n in _CAMERA_MARKERS):
        return None
    if not (("Camera.width" in names and "Camera.height" in names)
            or ("LEFT.width" in names and "LEFT.height" in names)):
        log.warning("%s: camera entries without Camera.width/Camera.height: the file's camera "
                    "is not compared with the sequence's (whose calibration is used)", path)
        return None
    cal = orbslam3_calibration_from_storage(fs, path)
    if isinstance(cal, StereoRig):
        return rectify(cal, alpha=0.0)[0]
    return cal
