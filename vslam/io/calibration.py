"""Stereo calibration: the raw two-camera rig, its validation, and rectification to a StereoCamera.

``StereoRig`` holds both cameras' intrinsics + distortion, ``T_c1_c0`` (maps points from the left
camera frame c0 into the right camera frame c1) and the image size. ``rectify(rig)`` returns the
rectified ``StereoCamera`` and a ``Rectification`` (remap tables computed once, plus ``R_rect0``
that rotates c0 coordinates into the rectified left frame: ``x_rect = R_rect0 · x_c0``).

Readers: ORB-SLAM3 settings YAML (legacy ``Camera.fx``/``Camera.bf``/``LEFT.*`` and v1.0
``Camera1.*``/``Stereo.T_c1_c2``/``Stereo.b``), Kalibr camchain YAML, ROS ``CameraInfo`` pairs.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from vslam.arrays import F64
from vslam.camera import StereoCamera
from vslam.errors import CalibrationError, FormatError, InputFileError
from vslam.io.opencv_yaml import open_opencv_yaml, read_matrix, read_real, read_string

__all__ = [
    "BASELINE_RANGE",
    "DistortionModel",
    "GivenRectification",
    "Rectification",
    "StereoRig",
    "normalise_distortion_model",
    "open_opencv_yaml",
    "orbslam3_calibration_from_storage",
    "read_calibration",
    "read_kalibr_camchain",
    "read_orbslam3_calibration",
    "rectify",
    "rig_from_given",
    "warn_implausible_baseline",
]

log = logging.getLogger(__name__)

DistortionModel = Literal["radtan", "equidistant"]

#: ‖RᵀR − I‖∞ above this means "not a rotation".
ORTHO_TOL = 1e-6
#: Below this fraction of valid rectified pixels the calibration is reported as not rectifying.
MIN_VALID_FRACTION = 0.5

_MODEL_ALIASES = {
    "radtan": "radtan", "radial-tangential": "radtan", "plumb_bob": "radtan",
    "rational_polynomial": "radtan", "pinhole": "radtan", "none": "radtan", "": "radtan",
    "equidistant": "equidistant", "equi": "equidistant", "fisheye": "equidistant",
    "kannalabrandt8": "equidistant", "kannala_brandt": "equidistant",
}


def normalise_distortion_model(name: str, where: str) -> DistortionModel:
    key = name.strip().lower()
    if key not in _MODEL_ALIASES:
        raise CalibrationError(
            f"{where}: unknown distortion model {name!r}: expected radial-tangential "
            "(radtan, plumb_bob) or equidistant (fisheye, KannalaBrandt8)"
        )
    return _MODEL_ALIASES[key]  # type: ignore[return-value]


#: Stereo baselines (m) outside this range are warned as a likely units mistake: 1 cm is below
#: any stereo camera sold, 5 m above any rig on one vehicle.
BASELINE_RANGE = (0.01, 5.0)


def warn_implausible_baseline(baseline: float, where: str, field: str,
                              fx: float | None = None) -> None:
    """Log a warning naming ``field`` (where the baseline came from) and the likely units
    mistake when ``baseline`` (m) is outside :data:`BASELINE_RANGE`; ``fx`` (px) lets the
    warning give the value the bf/baseline confusion would have meant."""
    lo, hi = BASELINE_RANGE
    if not math.isfinite(baseline) or lo <= baseline <= hi:
        return
    if baseline > hi:
        hints = [f"millimetres read as metres (then {baseline / 1000:.4g} m)"]
        if fx:
            hints.append(f"bf (px·m) given as the baseline (then bf/fx = {baseline / fx:.4g} m)")
    elif fx:
        hints = [f"the baseline (m) given where bf = baseline·fx (px·m) was expected (then "
                 f"{baseline * fx:.4g} m)"]
    else:
        hints = ["a units mistake"]
    log.warning("%s: stereo baseline %.6g m from %s is outside the plausible %g..%g m: %s?",
                where, baseline, field, lo, hi, " or ".join(hints))


def _k(fx: float, fy: float, cx: float, cy: float) -> F64:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, eq=False)
class GivenRectification:
    """A rectification fixed by the source (ROS CameraInfo R/P, ORB-SLAM legacy LEFT.R/P)."""

    R0: F64
    P0: F64
    R1: F64
    P1: F64


@dataclass(frozen=True, eq=False)
class StereoRig:
    """An unrectified stereo pair: K, distortion and model per camera, ``T_c1_c0``, image size.

    Validated at construction: finite values, positive focal lengths, an orthonormal
    right-handed rotation, a non-zero baseline; violations raise ``CalibrationError``.
    """

    K0: F64
    D0: F64
    K1: F64
    D1: F64
    T_c1_c0: F64
    width: int
    height: int
    model: DistortionModel = "radtan"
    given: GivenRectification | None = None
    topics: tuple[str, str] | None = None
    source: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        where = self.source or "stereo calibration"
        arrays = {
            "K0": (self.K0, (3, 3)), "K1": (self.K1, (3, 3)), "T_c1_c0": (self.T_c1_c0, (4, 4)),
        }
        for name, (arr, shape) in arrays.items():
            a = np.asarray(arr, dtype=np.float64)
            if a.shape != shape:
                raise CalibrationError(f"{where}: {name} must be {shape}, got {a.shape}")
            object.__setattr__(self, name, a)
        for name in ("D0", "D1"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), np.float64).ravel())
        for name in ("K0", "K1", "D0", "D1", "T_c1_c0"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise CalibrationError(f"{where}: {name} has non-finite values")
        for name in ("K0", "K1"):
            k = getattr(self, name)
            if k[0, 0] <= 0 or k[1, 1] <= 0:
                raise CalibrationError(f"{where}: {name} focal lengths must be > 0")
        rot = self.T_c1_c0[:3, :3]
        err = float(np.abs(rot.T @ rot - np.eye(3)).max())
        if err > ORTHO_TOL or np.linalg.det(rot) <= 0:
            raise CalibrationError(
                f"{where}: stereo rotation is not orthonormal (|RᵀR−I| = {err:.2e}, "
                f"det = {np.linalg.det(rot):.6f}): expected a proper rotation"
            )
        if not np.linalg.norm(self.T_c1_c0[:3, 3]) > 0:
            raise CalibrationError(f"{where}: stereo baseline must be > 0 m, got 0")
        if self.width <= 0 or self.height <= 0:
            raise CalibrationError(f"{where}: image size must be positive, got "
                                   f"{self.width}x{self.height}")
        if self.model == "equidistant":
            for name in ("D0", "D1"):
                if getattr(self, name).size != 4:
                    raise CalibrationError(f"{where}: equidistant {name} needs 4 coefficients")
        elif self.model != "radtan":
            raise CalibrationError(f"{where}: unknown distortion model {self.model!r}")

    @property
    def baseline(self) -> float:
        """Distance between the optical centres (m)."""
        return float(np.linalg.norm(self.T_c1_c0[:3, 3]))

    def is_rectified(self, tol: float = 1e-12) -> bool:
        """True when images need no remap: no distortion, equal K, pure −x translation."""
        t = self.T_c1_c0[:3, 3]
        return bool(
            self.given is None
            and not np.any(self.D0) and not np.any(self.D1)
            and np.allclose(self.K0, self.K1, rtol=0, atol=tol)
            and self.K0[0, 1] == 0
            and np.allclose(self.T_c1_c0[:3, :3], np.eye(3), rtol=0, atol=tol)
            and abs(t[1]) <= tol * abs(t[0]) and abs(t[2]) <= tol * abs(t[0]) and t[0] < 0
        )


@dataclass(frozen=True, eq=False)
class Rectification:
    """Remap tables (None when the input is already rectified) and ``R_rect0``."""

    R_rect0: F64
    maps_left: tuple[NDArray[Any], NDArray[Any]] | None = None
    maps_right: tuple[NDArray[Any], NDArray[Any]] | None = None
    valid_fraction: float = 1.0

    @property
    def identity(self) -> bool:
        """True when frames pass through unchanged."""
        return self.maps_left is None

    def apply(
        self, left: NDArray[np.uint8], right: NDArray[np.uint8]
    ) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        """Rectify one raw pair with the precomputed tables (bilinear)."""
        if self.maps_left is None or self.maps_right is None:
            return left, right
        import cv2

        lt = cv2.remap(left, *self.maps_left, interpolation=cv2.INTER_LINEAR)
        rt = cv2.remap(right, *self.maps_right, interpolation=cv2.INTER_LINEAR)
        return lt, rt


def _valid_fraction(mapx: F64, mapy: F64, width: int, height: int) -> float:
    inside = (mapx >= 0) & (mapx <= width - 1) & (mapy >= 0) & (mapy <= height - 1)
    return float(inside.mean())


def _given_is_identity(rig: StereoRig) -> bool:
    """True when a given rectification changes nothing (no distortion, R = I, P = [K|t])."""
    g = rig.given
    assert g is not None
    return bool(
        not np.any(rig.D0) and not np.any(rig.D1)
        and np.array_equal(g.R0, np.eye(3)) and np.array_equal(g.R1, np.eye(3))
        and np.array_equal(g.P0[:, :3], rig.K0) and np.array_equal(g.P1[:, :3], rig.K1)
        and np.array_equal(rig.K0, rig.K1) and g.P1[1, 3] == 0 and g.P1[2, 3] == 0
        and g.P0[0, 3] == 0
    )


def rectify(rig: StereoRig, alpha: float = 0.0) -> tuple[StereoCamera, Rectification]:
    """Rectified StereoCamera + remap tables (computed once) for a rig.

    Radial-tangential rigs use ``cv2.stereoRectify``, equidistant ones
    ``cv2.fisheye.stereoRectify`` (``CALIB_ZERO_DISPARITY``; ``alpha``/balance 0 keeps only valid
    pixels). A rectification given by the source (R0, R1, P0, P1) is used as given, except
    that both images are remapped into P0's 3×3 (the StereoCamera's intrinsics; P1 only gives
    the baseline −P1[0,3]/P1[0,0]); an already rectified rig passes through without
    remapping (so written sequences read back bit-identical).
    Raises CalibrationError if the result is vertical, has baseline ≤ 0 or maps no pixel.
    """

    where = rig.source or "stereo calibration"
    if not 0.0 <= alpha <= 1.0:  # also NaN
        raise CalibrationError(f"{where}: alpha={alpha}: expected 0 (valid pixels only) .. 1 "
                               "(all source pixels)")
    size = (int(rig.width), int(rig.height))
    if rig.is_rectified():
        k = rig.K0
        cam = StereoCamera(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]),
                           float(-rig.T_c1_c0[0, 3]), size[0], size[1])
        return cam, Rectification(np.eye(3))
    if rig.given is not None and _given_is_identity(rig):
        p = rig.given.P0
        cam = StereoCamera(float(p[0, 0]), float(p[1, 1]), float(p[0, 2]), float(p[1, 2]),
                           float(-rig.given.P1[0, 3] / rig.given.P1[0, 0]), size[0], size[1])
        if not cam.baseline > 0:
            raise CalibrationError(f"{where}: rectified baseline must be > 0 m")
        return cam, Rectification(np.eye(3))
    if rig.given is not None:
        r0, r1, p0, p1 = rig.given.R0, rig.given.R1, rig.given.P0, rig.given.P1
    else:
        r0, r1, p0, p1 = _opencv_rectify(rig, size, alpha, where)
    p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
    if not (np.all(np.isfinite(p0)) and np.all(np.isfinite(p1))) or p0[0, 0] <= 0:
        raise CalibrationError(f"{where}: rectification produced a non-finite or invalid P")
    if abs(p1[1, 3]) > 1e-6 * max(abs(p1[0, 3]), 1.0):
        raise CalibrationError(
            f"{where}: rig is vertical (P2[1,3] = {p1[1, 3]:.4g}): only horizontal stereo "
            "is supported"
        )
    baseline = float(-p1[0, 3] / p1[0, 0])
    if not baseline > 0:
        raise CalibrationError(
            f"{where}: rectified baseline must be > 0 m, got {baseline:.6g} "
            "(cameras swapped, or T_c1_c0 given in the wrong direction?)"
        )
    cam = StereoCamera(float(p0[0, 0]), float(p0[1, 1]), float(p0[0, 2]), float(p0[1, 2]),
                       baseline, size[0], size[1])
    if not np.array_equal(p0[:, :3], p1[:, :3]):
        log.info("%s: right projection's 3x3 differs from the left's; the right image is "
                 "remapped into the left's (fx %.6g, cx %.6g, cy %.6g)", where,
                 p0[0, 0], p0[0, 2], p0[1, 2])
    maps, valid = _remap_tables(rig, r0, r1, p0[:, :3], size)
    if valid == 0:
        raise CalibrationError(f"{where}: calibration does not rectify: no output pixel maps "
                               "inside the input image")
    if valid < MIN_VALID_FRACTION:
        log.warning("%s: only %.0f%% of rectified pixels map inside the input image; "
                    "check the calibration", where, 100 * valid)
    return cam, Rectification(np.asarray(r0, np.float64), maps[0], maps[1], valid)


def _opencv_rectify(rig: StereoRig, size: tuple[int, int], alpha: float, where: str
                    ) -> tuple[F64, F64, F64, F64]:
    """(R0, R1, P0, P1) from OpenCV's stereo rectification of a raw rig (fisheye for
    equidistant); CalibrationError naming ``where`` when OpenCV refuses it."""
    import cv2

    rot, t = rig.T_c1_c0[:3, :3].copy(), rig.T_c1_c0[:3, 3].reshape(3, 1).copy()
    try:
        if rig.model == "equidistant":
            r0, r1, p0, p1, _ = cv2.fisheye.stereoRectify(
                rig.K0, rig.D0.reshape(4, 1), rig.K1, rig.D1.reshape(4, 1), size, rot, t,
                flags=cv2.CALIB_ZERO_DISPARITY, newImageSize=size, balance=alpha,
                fov_scale=1.0)
        else:
            r0, r1, p0, p1, *_ = cv2.stereoRectify(
                rig.K0, rig.D0, rig.K1, rig.D1, size, rot, t, flags=cv2.CALIB_ZERO_DISPARITY,
                alpha=alpha)
    except cv2.error as err:
        raise CalibrationError(f"{where}: OpenCV cannot rectify this rig: {err}") from err
    return r0, r1, p0, p1


def _remap_tables(rig: StereoRig, r0: F64, r1: F64, k_rect: F64, size: tuple[int, int]
                  ) -> tuple[list[Any], float]:
    """Both images' remap tables into ``k_rect`` (P0's 3×3, the StereoCamera's intrinsics) and
    the smaller fraction of valid pixels. A given P1 may have its own 3×3 (ROS allows cx' ≠ cx),
    and a right image remapped into it would shift every disparity by cx' − cx; R1 alone makes
    the right frame parallel to the left, so viewing it through P0's K is exact."""
    import cv2

    maps, fractions = [], []
    for k, d, r in ((rig.K0, rig.D0, r0), (rig.K1, rig.D1, r1)):
        if rig.model == "equidistant":
            mx, my = cv2.fisheye.initUndistortRectifyMap(k, d.reshape(4, 1), r, k_rect, size,
                                                         cv2.CV_32FC1)
        else:
            mx, my = cv2.initUndistortRectifyMap(k, d, r, k_rect, size, cv2.CV_32FC1)
        fractions.append(_valid_fraction(mx, my, size[0], size[1]))
        maps.append(cv2.convertMaps(mx, my, cv2.CV_16SC2))
    return maps, min(fractions)


# ---------------------------------------------------------------------------- ORB-SLAM3


def _open_fs(path: Path) -> Any:
    return open_opencv_yaml(path)[0]


#: Largest image side read from a settings file (rectification tables are width × height).
_MAX_SIDE = 16384


def _size(fs: Any, path: Path, prefix: str = "Camera") -> tuple[int, int]:
    w = read_real(fs, f"{prefix}.width", path, required=False)
    h = read_real(fs, f"{prefix}.height", path, required=False)
    if w is None or h is None:
        w = read_real(fs, "LEFT.width", path, required=False)
        h = read_real(fs, "LEFT.height", path, required=False)
    if w is None or h is None:
        raise FormatError(f"{path}: missing Camera.width/Camera.height (ORB-SLAM3 settings)")
    if not all(math.isfinite(v) and v == int(v) and 1 <= v <= _MAX_SIDE for v in (w, h)):
        raise FormatError(f"{path}: image size {w!r}x{h!r}: expected whole numbers of pixels in "
                          f"[1, {_MAX_SIDE}] (Camera.width/Camera.height)")
    return int(w), int(h)


def rig_from_given(
    k0: F64, d0: F64, k1: F64, d1: F64, given: GivenRectification, width: int, height: int,
    model: DistortionModel, source: str,
) -> StereoRig:
    """Rig whose extrinsics are implied by a rectification (R, P per camera)."""
    if given.P1[0, 0] == 0:
        raise CalibrationError(f"{source}: right projection P has fx = 0")
    b = -given.P1[0, 3] / given.P1[0, 0]
    t = np.eye(4)
    t[:3, :3] = given.R1.T @ given.R0
    t[:3, 3] = -given.R1.T @ np.array([b, 0.0, 0.0])
    if not b > 0:
        raise CalibrationError(
            f"{source}: baseline from the right projection must be > 0 m, got {b:.6g}"
        )
    return StereoRig(k0, d0, k1, d1, t, width, height, model, given, source=source)


def read_orbslam3_calibration(path: str | Path) -> StereoRig | StereoCamera:
    """Stereo calibration from an ORB-SLAM3 (or ORB-SLAM2) settings file (``%YAML:1.0``).

    Rectified inputs (legacy ``Camera.fx…Camera.bf`` without ``LEFT.*``, or v1.0
    ``Camera.type: "Rectified"`` with ``Stereo.b``) give a ``StereoCamera``; raw ones give a
    ``StereoRig`` (legacy ``LEFT.K/D/R/P`` + ``RIGHT.*``, or v1.0 ``Camera1.*``, ``Camera2.*``,
    ``Stereo.T_c1_c2`` where ORB-SLAM3's c1/c2 are left/right and T_c1_c2 maps right → left).
    """
    path = Path(path)
    fs = _open_fs(path)
    try:
        return orbslam3_calibration_from_storage(fs, path)
    finally:
        fs.release()


def orbslam3_calibration_from_storage(fs: Any, path: Path) -> StereoRig | StereoCamera:
    """:func:`read_orbslam3_calibration` on an already open ``cv2.FileStorage`` (``path``
    names it in messages); the caller releases ``fs``."""
    src = str(path)
    ctype = read_string(fs, "Camera.type").strip().lower()
    if not fs.getNode("Camera1.fx").empty():
        width, height = _size(fs, path)
        intr = [read_real(fs, f"Camera1.{k}", path) for k in ("fx", "fy", "cx", "cy")]
        if ctype == "rectified":
            b = read_real(fs, "Stereo.b", path)
            assert b is not None
            if not b > 0:
                raise CalibrationError(f"{path}: Stereo.b must be > 0 m, got {b}")
            warn_implausible_baseline(b, src, "Stereo.b", intr[0])
            return StereoCamera(*[float(v) for v in intr if v is not None], baseline=b,
                                width=width, height=height)
        intr2 = [read_real(fs, f"Camera2.{k}", path) for k in ("fx", "fy", "cx", "cy")]
        if ctype in ("kannalabrandt8", "kannala_brandt8", "fisheye"):
            model: DistortionModel = "equidistant"
            keys = ("k1", "k2", "k3", "k4")
        elif ctype in ("pinhole", ""):
            model = "radtan"
            keys = ("k1", "k2", "p1", "p2", "k3")
        else:
            raise FormatError(f"{path}: Camera.type {ctype!r}: expected PinHole, "
                              "KannalaBrandt8 or Rectified")

        def dist(cam: str) -> F64:
            vals = [read_real(fs, f"{cam}.{k}", path, required=k != "k3" or model ==
                             "equidistant") for k in keys]
            return np.array([v for v in vals if v is not None], dtype=np.float64)

        t12 = read_matrix(fs, "Stereo.T_c1_c2", path)
        assert t12 is not None
        if t12.shape != (4, 4):
            if t12.shape == (3, 4):
                t12 = np.vstack([t12, [0, 0, 0, 1]])
            else:
                raise FormatError(f"{path}: Stereo.T_c1_c2 must be 4x4, got {t12.shape}")
        rot = t12[:3, :3]
        if np.abs(rot.T @ rot - np.eye(3)).max() > ORTHO_TOL:
            raise CalibrationError(f"{path}: Stereo.T_c1_c2 rotation is not orthonormal")
        t_c1_c0 = np.eye(4)
        t_c1_c0[:3, :3] = rot.T
        t_c1_c0[:3, 3] = -rot.T @ t12[:3, 3]
        rig = StereoRig(_k(*intr), dist("Camera1"), _k(*intr2), dist("Camera2"),  # type: ignore[arg-type]
                        t_c1_c0, width, height, model, source=src)
        warn_implausible_baseline(rig.baseline, src, "Stereo.T_c1_c2", intr[0])
        return rig
    # legacy ORB-SLAM2 / ORB-SLAM3 0.x format
    width, height = _size(fs, path)
    lk = read_matrix(fs, "LEFT.K", path, required=False)
    if lk is not None:
        mats = {f"{side}.{m}": read_matrix(fs, f"{side}.{m}", path)
                for side in ("LEFT", "RIGHT") for m in ("K", "D", "R", "P")}
        given = GivenRectification(mats["LEFT.R"], mats["LEFT.P"], mats["RIGHT.R"],
                                   mats["RIGHT.P"])  # type: ignore[arg-type]
        model = "equidistant" if ctype in ("kannalabrandt8", "fisheye") else "radtan"
        rig = rig_from_given(mats["LEFT.K"], mats["LEFT.D"], mats["RIGHT.K"],  # type: ignore[arg-type]
                              mats["RIGHT.D"], given, width, height, model, src)  # type: ignore[arg-type]
        warn_implausible_baseline(rig.baseline, src, "RIGHT.P (-P[0,3]/P[0,0])",
                                  float(given.P1[0, 0]))
        return rig
    fx, fy, cx, cy, bf = (read_real(fs, f"Camera.{k}", path)
                          for k in ("fx", "fy", "cx", "cy", "bf"))
    assert fx is not None and fy is not None and cx is not None and cy is not None
    assert bf is not None
    ks = [read_real(fs, f"Camera.{k}", path, required=False) for k in ("k1", "k2", "p1", "p2")]
    if any(v for v in ks if v is not None):
        log.warning("%s: Camera.k1..p2 are non-zero but no LEFT./RIGHT. rectification is "
                    "given; images are assumed already rectified and distortion ignored",
                    path)
    if not bf > 0:
        raise CalibrationError(f"{path}: Camera.bf must be > 0, got {bf}")
    if not fx > 0:
        raise CalibrationError(f"{path}: Camera.fx must be > 0, got {fx}")
    warn_implausible_baseline(bf / fx, src, "Camera.bf / Camera.fx", fx)
    return StereoCamera(fx, fy, cx, cy, baseline=bf / fx, width=width, height=height)


# ---------------------------------------------------------------------------- Kalibr


def read_kalibr_camchain(path: str | Path) -> StereoRig:
    """Stereo rig from a Kalibr ``camchain.yaml`` (cam0 = left, cam1 = right).

    Uses ``intrinsics`` [fu, fv, pu, pv], ``distortion_model`` radtan/equidistant,
    ``distortion_coeffs``, ``resolution`` and ``cam1.T_cn_cnm1`` (= T_c1_c0); ``rostopic`` of
    both cameras becomes ``rig.topics``.
    """
    import yaml

    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"{path}: calibration file not found")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise FormatError(f"{path}: not valid YAML: {err}") from err
    if not isinstance(doc, Mapping) or "cam0" not in doc or "cam1" not in doc:
        raise FormatError(f"{path}: expected a Kalibr camchain with cam0 and cam1")
    cams = []
    for name in ("cam0", "cam1"):
        c = doc[name]
        try:
            if str(c.get("camera_model", "pinhole")).lower() != "pinhole":
                raise CalibrationError(
                    f"{path}: {name}.camera_model {c['camera_model']!r}: only pinhole is supported"
                )
            intr = [float(v) for v in c["intrinsics"]]
            dist = np.array([float(v) for v in c.get("distortion_coeffs", [])], dtype=np.float64)
            res = [int(v) for v in c["resolution"]]
            model = normalise_distortion_model(
                str(c.get("distortion_model", "radtan")), f"{path}: {name}"
            )
        except CalibrationError:
            raise
        except (KeyError, TypeError, ValueError) as err:
            raise FormatError(f"{path}: {name}: missing or malformed field ({err})") from err
        if len(intr) != 4 or len(res) != 2:
            raise FormatError(f"{path}: {name}: intrinsics needs 4 values, resolution 2")
        cams.append((_k(*intr), dist, res, model, str(c.get("rostopic", ""))))
    try:
        t = np.asarray(doc["cam1"]["T_cn_cnm1"], dtype=np.float64)
    except (KeyError, ValueError) as err:
        raise FormatError(f"{path}: cam1.T_cn_cnm1 missing or not a 4x4 matrix") from err
    if t.shape != (4, 4):
        raise FormatError(f"{path}: cam1.T_cn_cnm1 must be 4x4, got {t.shape}")
    if cams[0][3] != cams[1][3]:
        raise CalibrationError(f"{path}: cam0 and cam1 use different distortion models")
    if cams[0][2] != cams[1][2]:
        raise CalibrationError(f"{path}: cam0 and cam1 resolutions differ")
    topics = (cams[0][4], cams[1][4]) if cams[0][4] and cams[1][4] else None
    rig = StereoRig(cams[0][0], cams[0][1], cams[1][0], cams[1][1], t, cams[0][2][0],
                    cams[0][2][1], cams[0][3], topics=topics, source=str(path))
    warn_implausible_baseline(rig.baseline, str(path), "cam1.T_cn_cnm1", float(rig.K0[0, 0]))
    return rig


def __getattr__(name: str) -> Any:
    """The CameraInfo readers moved to :mod:`vslam.io.camera_info`; the old import path works."""
    if name in ("from_camera_info", "from_rectified_camera_info"):
        from vslam.io import camera_info

        return getattr(camera_info, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def read_calibration(path: str | Path) -> StereoRig | StereoCamera:
    """Read a calibration file, telling Kalibr camchains from ORB-SLAM3 settings by content."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"{path}: calibration file not found")
    head = path.read_text(errors="replace")[:4096]
    directive = any(ln.startswith("%YAML") for ln in head.splitlines())  # comments may precede
    if directive or "Camera.fx" in head or "Camera1.fx" in head:
        return read_orbslam3_calibration(path)
    return read_kalibr_camchain(path)
