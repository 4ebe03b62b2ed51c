"""EuRoC / ASL stereo reader: ``euroc:PATH`` → undistorted, rectified pairs + left-camera GT.

Layout: ``PATH/mav0/cam{0,1}/data.csv`` (``#timestamp [ns],filename``), ``data/*.png`` and
``sensor.yaml`` (``intrinsics`` [fu, fv, cu, cv], ``distortion_model`` radial-tangential or
equidistant, ``distortion_coefficients``, ``resolution``, ``T_BS`` = sensor pose in the body
frame). Rectification (``cv2.stereoRectify`` / ``cv2.fisheye.stereoRectify``, tables computed
once) gives the ``StereoCamera``; every frame is remapped.

Ground truth, always returned as poses of the **rectified** left camera in the world:

- ``mav0/state_groundtruth_estimate0/data.csv`` (body/IMU poses ``T_w_b``):
  ``T_w_rect = T_w_b · T_BS(cam0) · R_rect0ᵀ``;
- ``?gt=FILE`` (same CSV columns ``ns, x, y, z, qw, qx, qy, qz``) is treated as body poses
  unless ``gt_frame=cam0`` is given — or its file name contains ``cam`` (like the shared clip's
  ``V101_GT_left_cam.txt``), in which case it is already ``T_w_c0`` and
  ``T_w_rect = T_w_c0 · R_rect0ᵀ``. The choice is logged.

Options: ``gt=FILE``, ``gt_frame=body|cam0``, ``alpha=0`` (0 keeps only valid pixels, 1 keeps
all source pixels), ``tol=0.001`` (s, left/right stamp pairing tolerance).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoFrame
from vslam.errors import CalibrationError, FormatError, InputFileError, SequenceError
from vslam.io.calibration import (
    StereoRig,
    normalise_distortion_model,
    rectify,
    warn_implausible_baseline,
)
from vslam.io.sequences import (
    BaseSequence,
    SequenceSpec,
    check_tolerance,
    decode_gray_image,
    first_non_increasing,
    ns_to_seconds,
)
from vslam.trajectory import Trajectory

__all__ = [
    "EurocSequence",
    "pair_stamps",
    "read_euroc_csv",
    "read_euroc_pose_csv",
    "read_euroc_rig",
    "read_sensor_yaml",
]

log = logging.getLogger(__name__)


def read_sensor_yaml(path: Path) -> dict[str, Any]:
    """An ASL ``sensor.yaml`` (the ``%YAML:1.0`` directive PyYAML rejects is skipped)."""
    import yaml

    if not path.is_file():
        raise InputFileError(f"{path}: sensor.yaml not found")
    lines = [ln for ln in path.read_text().splitlines() if not ln.startswith("%YAML")]
    try:
        doc = yaml.safe_load("\n".join(lines))
    except yaml.YAMLError as err:
        raise FormatError(f"{path}: not valid YAML: {err}") from err
    if not isinstance(doc, dict):
        raise FormatError(f"{path}: expected a mapping of sensor fields")
    return doc


def _tbs(doc: dict[str, Any], path: Path) -> NDArray[np.float64]:
    try:
        t = doc["T_BS"]
        data = np.asarray(t["data"] if isinstance(t, dict) else t, dtype=np.float64)
        return data.reshape(4, 4)
    except (KeyError, TypeError, ValueError) as err:
        raise FormatError(f"{path}: T_BS must be a 4x4 matrix (rows, cols, data)") from err


def read_euroc_rig(cam0_yaml: Path, cam1_yaml: Path) -> tuple[StereoRig, NDArray[np.float64]]:
    """The raw stereo rig of two ``sensor.yaml`` files and ``T_BS`` of cam0 (body ← cam0)."""
    parts = []
    for path in (cam0_yaml, cam1_yaml):
        doc = read_sensor_yaml(path)
        try:
            fu, fv, cu, cv = (float(v) for v in doc["intrinsics"])
            dist = np.asarray(doc.get("distortion_coefficients", []), dtype=np.float64)
            w, h = (int(v) for v in doc["resolution"])
        except (KeyError, TypeError, ValueError) as err:
            raise FormatError(
                f"{path}: needs intrinsics [fu, fv, cu, cv], resolution [w, h] ({err})"
            ) from err
        if str(doc.get("camera_model", "pinhole")).lower() != "pinhole":
            raise CalibrationError(f"{path}: camera_model {doc['camera_model']!r}: "
                                   "only pinhole is supported")
        model = normalise_distortion_model(
            str(doc.get("distortion_model", "radial-tangential")), str(path)
        )
        k = np.array([[fu, 0, cu], [0, fv, cv], [0, 0, 1]], dtype=np.float64)
        parts.append((k, dist, (w, h), model, _tbs(doc, path)))
    (k0, d0, s0, m0, tbs0), (k1, d1, s1, m1, tbs1) = parts
    if s0 != s1:
        raise CalibrationError(f"{cam1_yaml}: resolution {s1} differs from cam0's {s0}")
    if m0 != m1:
        raise CalibrationError(f"{cam1_yaml}: distortion model differs from cam0's")
    for path, tbs in ((cam0_yaml, tbs0), (cam1_yaml, tbs1)):
        rot = tbs[:3, :3]
        if np.abs(rot.T @ rot - np.eye(3)).max() > 1e-6 or np.linalg.det(rot) <= 0:
            raise CalibrationError(f"{path}: T_BS rotation is not orthonormal")
    t_c1_c0 = np.linalg.solve(tbs1, tbs0)  # T_c1_b · T_b_c0
    rig = StereoRig(k0, d0, k1, d1, t_c1_c0, s0[0], s0[1], m0,
                    source=f"{cam0_yaml.parent.parent}")
    warn_implausible_baseline(rig.baseline, rig.source, "T_BS of cam0/cam1 (sensor.yaml)",
                              float(k0[0, 0]))
    return rig, tbs0


def read_euroc_csv(path: Path) -> tuple[NDArray[np.int64], list[str]]:
    """``data.csv`` of a camera: ns stamps (strictly increasing) and file names."""
    if not path.is_file():
        raise InputFileError(f"{path}: camera data.csv not found")
    stamps: list[int] = []
    names: list[str] = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        ts, sep, name = line.partition(",")
        try:
            stamps.append(int(ts))
        except ValueError as err:
            raise FormatError(
                f"{path}:{lineno}: expected 'timestamp_ns,filename', got {line[:60]!r}"
            ) from err
        names.append(name.strip() if sep else f"{ts}.png")
    arr = np.asarray(stamps, dtype=np.int64)
    if (i := first_non_increasing(arr)) is not None:
        raise FormatError(
            f"{path}: timestamps not strictly increasing at entry {i + 1} "
            f"({arr[i]} after {arr[i - 1]})"
        )
    return arr, names


def read_euroc_pose_csv(path: Path, name: str = "") -> Trajectory:
    """A pose CSV (``ns, x, y, z, qw, qx, qy, qz[, …]``) as a Trajectory (xyzw inside)."""
    if not path.is_file():
        raise InputFileError(f"{path}: ground-truth file not found")
    stamps: list[int] = []
    rows: list[list[float]] = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        cols = line.split(",")
        try:
            ts = cols[0].strip().split(".")[0]
            stamps.append(int(ts))
            rows.append([float(c) for c in cols[1:8]])
        except ValueError as err:
            raise FormatError(f"{path}:{lineno}: expected 'ns, x, y, z, qw, qx, qy, qz'") from err
        if len(rows[-1]) != 7:
            raise FormatError(f"{path}:{lineno}: expected at least 8 comma-separated columns")
    if not rows:
        raise FormatError(f"{path}: no poses found")
    ns = np.asarray(stamps, dtype=np.int64)
    if (i := first_non_increasing(ns)) is not None:
        raise FormatError(f"{path}: timestamps not strictly increasing at pose {i + 1}")
    data = np.asarray(rows, dtype=np.float64)
    q_xyzw = data[:, [4, 5, 6, 3]]
    return Trajectory(ns_to_seconds(ns), data[:, :3], q_xyzw, name=name)


def pair_stamps(
    left: NDArray[np.int64], right: NDArray[np.int64], tol_ns: int
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Mutual-nearest pairing of two increasing stamp arrays within ``tol_ns``: (li, ri)."""
    if left.size == 0 or right.size == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)

    def nearest(a: NDArray[np.int64], b: NDArray[np.int64]) -> NDArray[np.intp]:
        j = np.clip(np.searchsorted(b, a), 1, b.size - 1) if b.size > 1 else np.zeros(
            a.size, np.intp)
        if b.size > 1:
            prev = j - 1
            j = np.where(np.abs(a - b[prev]) <= np.abs(b[j] - a), prev, j)
        return j.astype(np.intp)

    lr = nearest(left, right)
    rl = nearest(right, left)
    li = np.arange(left.size)
    ok = (rl[lr] == li) & (np.abs(left - right[lr]) <= tol_ns)
    return li[ok], lr[ok]


class EurocSequence(BaseSequence):
    """An ASL/EuRoC stereo recording, rectified on the fly with maps computed once.

    Left frames without a right partner within ``tol`` (or whose files are missing) are
    dropped at open time and counted (``skipped_frames``, ``unpaired_right``, one warning);
    images that are empty, truncated or fail to decode are dropped while iterating, each with a
    warning at that frame and a record in ``skipped``.
    """

    OPTIONS: ClassVar[frozenset[str]] = frozenset({"gt", "gt_frame", "alpha", "tol"})

    def __init__(
        self, path: Path, uri: str = "", gt_path: Path | None = None,
        gt_frame: str | None = None, alpha: float = 0.0, tol: float = 0.001,
    ) -> None:
        path = Path(path)
        where = uri or f"euroc:{path}"
        tol = check_tolerance(tol, where)
        if not 0.0 <= alpha <= 1.0:  # also NaN
            raise SequenceError(f"{where}: alpha={alpha}: expected 0 (valid pixels only) .. 1 "
                                "(all source pixels)")
        mav0 = path if path.name == "mav0" else path / "mav0"
        if not mav0.is_dir():
            raise InputFileError(f"{path}: EuRoC folder not found (no mav0/)")
        cam0, cam1 = mav0 / "cam0", mav0 / "cam1"
        rig, tbs0 = read_euroc_rig(cam0 / "sensor.yaml", cam1 / "sensor.yaml")
        self.rig = rig
        camera, self.rectification = rectify(rig, alpha=alpha)
        ts0, names0 = read_euroc_csv(cam0 / "data.csv")
        ts1, names1 = read_euroc_csv(cam1 / "data.csv")
        files0 = [cam0 / "data" / n for n in names0]
        files1 = [cam1 / "data" / n for n in names1]
        has0 = np.array([f.is_file() for f in files0], dtype=bool)
        has1 = np.array([f.is_file() for f in files1], dtype=bool)
        i1_ok = np.flatnonzero(has1)
        li, rj = pair_stamps(ts0, ts1[i1_ok], round(tol * 1e9))
        rj = i1_ok[rj]
        li_keep = li[has0[li]]
        rj_keep = rj[has0[li]]
        gt = self._ground_truth_of(mav0, gt_path, gt_frame, tbs0, self.rectification.R_rect0)
        super().__init__(uri or f"euroc:{path}", camera, gt)
        self.path = path
        self._left = [files0[i] for i in li_keep]
        self._right = [files1[j] for j in rj_keep]
        self._index = li_keep
        self._ns = ts0[li_keep]
        paired = np.zeros(ts0.size, bool)
        paired[li] = True
        for i in np.flatnonzero(~has0):
            self._skip("missing left image", index=int(i), file=files0[i])
        for i in np.flatnonzero(~paired & has0):
            self._skip("right frame missing", f"no cam1 image within {tol} s", index=int(i),
                       file=files0[i])
        self.unpaired_right = int(ts1.size - rj_keep.size)
        if self.skipped_frames or self.unpaired_right:
            (log.warning if self.skipped_frames else log.info)(
                "%s: %d left frame(s) dropped (%s); %d right frame(s) without a left partner",
                self.uri, self.skipped_frames,
                ", ".join(f"{n} {w}" for w, n in sorted(self.skip_reasons.items())) or "none",
                self.unpaired_right,
            )
        if not self._left:
            raise SequenceError(f"{self.uri}: no stereo pair found (cam0/cam1 stamps never "
                                f"match within {tol} s)")

    @staticmethod
    def _ground_truth_of(
        mav0: Path, gt_path: Path | None, gt_frame: str | None,
        tbs0: NDArray[np.float64], r_rect0: NDArray[np.float64],
    ) -> Trajectory | None:
        """Ground truth moved to the rectified left camera (see module docstring)."""
        if gt_path is None:
            cand = mav0 / "state_groundtruth_estimate0" / "data.csv"
            if not cand.is_file():
                return None
            gt_path, frame = cand, gt_frame or "body"
        else:
            frame = gt_frame or ("cam0" if "cam" in gt_path.name.lower() else "body")
        if frame not in ("body", "cam0"):
            raise SequenceError(f"gt_frame={frame!r}: expected 'body' or 'cam0'")
        log.info("ground truth %s read as %s poses", gt_path, frame)
        traj = read_euroc_pose_csv(gt_path, name="euroc gt")
        t_c0_rect = np.eye(4)
        t_c0_rect[:3, :3] = r_rect0.T
        m = (tbs0 @ t_c0_rect) if frame == "body" else t_c0_rect
        if np.array_equal(m, np.eye(4)):
            return traj  # e.g. a folder written by write_euroc: GT is already the camera
        return traj.right_multiply(m)

    @classmethod
    def from_spec(cls, spec: SequenceSpec) -> EurocSequence:
        """Open ``euroc:PATH[?gt=FILE&gt_frame=body|cam0&alpha=A&tol=S]``."""
        spec.check_params(cls.OPTIONS)
        p = spec.params
        try:
            alpha = float(p.get("alpha", 0.0))
        except ValueError as err:
            raise SequenceError(f"{spec.uri}: alpha={p['alpha']!r}: expected a number in "
                                "0..1") from err
        tol = check_tolerance(p.get("tol", 0.001), spec.uri)
        gt = Path(p["gt"]).expanduser() if p.get("gt") else None
        return cls(spec.path(), uri=spec.uri, gt_path=gt, gt_frame=p.get("gt_frame"),
                   alpha=alpha, tol=tol)

    def __len__(self) -> int:
        return len(self._left)

    def timestamps(self) -> NDArray[np.float64]:
        """Stamps (s) of the paired frames."""
        return ns_to_seconds(self._ns)

    def timestamps_ns(self) -> NDArray[np.int64]:
        """Stamps (ns) of the paired frames, as recorded."""
        return self._ns.copy()

    def _frames(self) -> Iterator[StereoFrame]:
        w, h = self.camera.width, self.camera.height
        size = (self.rig.height, self.rig.width)
        stamps = ns_to_seconds(self._ns)
        for lf, rf, idx, t in zip(self._left, self._right, self._index, stamps, strict=True):
            pair = []
            for path in (lf, rf):
                img, why = decode_gray_image(path)
                if img is None:
                    self._skip("unreadable image", why, index=int(idx), file=path, warn=True)
                    break
                if img.shape != size:
                    self._skip("wrong image size", f"{img.shape[1]}x{img.shape[0]}, expected "
                               f"{size[1]}x{size[0]} (sensor.yaml)", index=int(idx), file=path,
                               warn=True)
                    break
                pair.append(img)
            if len(pair) != 2:
                continue
            left, right = self.rectification.apply(pair[0], pair[1])
            if left.shape != (h, w):
                self._skip("wrong image size", "after rectification", index=int(idx), file=lf,
                           warn=True)
                continue
            yield StereoFrame(float(t), left, right, int(idx))
