"""Named synthetic stereo sequences: a path driven through a procedural world, rendered lazily.

``open_synthetic("lemniscate", {"laps": "0.5", "seed": "3"})`` is what
``open_sequence("synthetic:lemniscate?laps=0.5&seed=3")`` calls. Frames are rendered on demand
while iterating (memory bounded); ground truth is exact, ``ins`` is the noisy GNSS/INS view.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any
from urllib.parse import urlencode

import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoFrame
from vslam.errors import SequenceError
from vslam.io.sequences import BaseSequence
from vslam.io.synthetic.ins import InsNoise, ins_camera_trajectory
from vslam.io.synthetic.paths import (
    MAX_PATH_SAMPLES,
    PATH_NAMES,
    RobotPath,
    make_path,
    site_xy,
)
from vslam.io.synthetic.render import SensorModel, SyntheticWorld, default_camera
from vslam.io.synthetic.rig import CameraMount, robot_poses
from vslam.io.synthetic.world import PRESETS, WorldParams
from vslam.trajectory import Trajectory

__all__ = [
    "COMMON_KEYS",
    "PATH_KEYS",
    "SyntheticConfig",
    "SyntheticSequence",
    "load_preset_file",
    "open_synthetic",
    "parse_synthetic_params",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SyntheticConfig:
    """Everything that defines a synthetic sequence (parsed and validated URI options)."""

    name: str = "lemniscate"
    laps: float | None = None
    distance: float | None = None
    side: float | None = None
    duration: float | None = None
    speed: float = 0.3
    rate: float = 20.0
    seed: int = 0
    width: int = 752
    height: int = 480
    hfov: float = 90.0
    noise: float = 2.0
    exposure: float = 0.04
    blur: float = 0.0
    preset: str = "default"
    density: float | None = None
    contrast: float | None = None
    repetition: float | None = None
    min_distance: float | None = None
    max_distance: float | None = None
    ins_tau: float = 0.0
    ins_rate: float = 20.0

    def world_params(self) -> WorldParams:
        """World parameters: the preset (a built-in name or a YAML file) plus overrides."""
        over: dict[str, float | int] = {"seed": self.seed}
        if self.density is not None:
            over["density"] = self.density
        if self.contrast is not None:
            over["ground_contrast"] = self.contrast
        if self.repetition is not None:
            over["repetition"] = self.repetition
        if self.min_distance is not None:
            over["min_distance"] = self.min_distance
        if self.max_distance is not None:
            over["max_distance"] = self.max_distance
        base: dict[str, Any] = (dict(PRESETS[self.preset]) if self.preset in PRESETS
                                else load_preset_file(Path(self.preset)))
        merged = {**base, **over}
        far = float(merged.get("max_distance", WorldParams.max_distance))
        radius = float(merged.get("backdrop_radius", WorldParams.backdrop_radius))
        merged["backdrop_radius"] = max(radius, far + 60.0)  # horizon ring beyond the objects
        try:
            return WorldParams(**merged)
        except SequenceError as err:
            raise SequenceError(f"{self.uri()}: {err}") from None

    def path(self) -> RobotPath:
        """The robot path of this sequence."""
        kw: dict[str, float | None] = {"speed": self.speed, "rate": self.rate,
                                       "duration": self.duration}
        if self.name == "lemniscate":
            kw["laps"] = 2.0 if self.laps is None else self.laps
        elif self.name == "square-loop":
            kw["laps"] = 1.0 if self.laps is None else self.laps
            kw["side"] = 10.0 if self.side is None else self.side
        else:
            kw["distance"] = 30.0 if self.distance is None else self.distance
        return make_path(self.name, **kw)

    def uri(self) -> str:
        """Canonical ``synthetic:NAME?…`` URI listing the options that differ from defaults."""
        default = SyntheticConfig(name=self.name)
        q = {f.name: getattr(self, f.name) for f in fields(self)
             if f.name != "name" and getattr(self, f.name) != getattr(default, f.name)}
        return f"synthetic:{self.name}" + (f"?{urlencode(q)}" if q else "")


def _num(kind: type, lo: float, hi: float) -> Callable[[str, str], Any]:
    def parse(key: str, text: str) -> Any:
        try:
            val = kind(float(text)) if kind is int and float(text).is_integer() else kind(text)
        except ValueError:
            raise SequenceError(
                f"synthetic option {key}={text!r}: expected a {kind.__name__} in [{lo}, {hi}]"
            ) from None
        if not (isinstance(val, int) or math.isfinite(val)) or not lo <= val <= hi:
            raise SequenceError(
                f"synthetic option {key}={text!r}: expected a {kind.__name__} in [{lo}, {hi}]")
        return val
    return parse


def _text(key: str, text: str) -> str:
    if not text:
        raise SequenceError(f"synthetic option {key}: expected a non-empty value")
    return text


#: Options every synthetic sequence accepts, with their parsers.
COMMON_KEYS: dict[str, Callable[[str, str], Any]] = {
    "duration": _num(float, 0.05, 36000.0),
    "speed": _num(float, 0.01, 20.0),
    "rate": _num(float, 1.0, 200.0),
    "seed": _num(int, 0, 2**31 - 1),
    "width": _num(int, 64, 4096),
    "height": _num(int, 48, 4096),
    "hfov": _num(float, 10.0, 150.0),
    "noise": _num(float, 0.0, 50.0),
    "exposure": _num(float, 0.0, 0.5),
    "blur": _num(float, 0.0, 1.0),
    "preset": _text,
    "density": _num(float, 0.0, 10.0),
    "contrast": _num(float, 0.0, 3.0),
    "repetition": _num(float, 0.0, 1.0),
    "min_distance": _num(float, 0.5, 500.0),
    "max_distance": _num(float, 1.0, 1000.0),
    "ins_tau": _num(float, 0.0, 3600.0),
    "ins_rate": _num(float, 1.0, 1000.0),
}

#: Path-specific options per sequence name.
PATH_KEYS: dict[str, dict[str, Callable[[str, str], Any]]] = {
    "lemniscate": {"laps": _num(float, 0.001, 1000.0)},
    "square-loop": {"laps": _num(float, 0.001, 1000.0), "side": _num(float, 1.0, 1000.0)},
    "straight": {"distance": _num(float, 0.1, 100000.0)},
}


def parse_synthetic_params(name: str, params: Mapping[str, str]) -> SyntheticConfig:
    """Validate URI options of ``synthetic:NAME`` into a :class:`SyntheticConfig`."""
    if name not in PATH_KEYS:
        raise SequenceError(f"synthetic:{name}: unknown sequence {name!r}: expected one of "
                            f"{', '.join(PATH_NAMES)}")
    valid = {**COMMON_KEYS, **PATH_KEYS[name]}
    unknown = sorted(set(params) - set(valid))
    if unknown:
        raise SequenceError(
            f"synthetic:{name}: unknown option(s) {', '.join(unknown)}: valid keys are "
            f"{', '.join(sorted(valid))}")
    values = {k: valid[k](k, str(v)) for k, v in params.items()}
    cfg = SyntheticConfig(name=name, **values)
    if cfg.preset not in PRESETS and not Path(cfg.preset).is_file():
        raise SequenceError(
            f"synthetic:{name}: preset {cfg.preset!r} is neither a built-in "
            f"({', '.join(sorted(PRESETS))}) nor an existing YAML file")
    return cfg


def load_preset_file(path: Path) -> dict[str, Any]:
    """World parameters from a preset YAML file (a mapping of ``WorldParams`` fields)."""
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise SequenceError(f"{path}: cannot read world preset: {err}") from err
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise SequenceError(f"{path}: world preset must be a mapping of parameter: value")
    data = {k: v for k, v in data.items() if k not in ("name", "description")}
    allowed = set(WorldParams.field_names())
    bad = sorted(set(data) - allowed)
    if bad:
        raise SequenceError(f"{path}: unknown world parameter(s) {', '.join(bad)}: expected "
                            f"some of {', '.join(sorted(allowed))}")
    return data


class SyntheticSequence(BaseSequence):
    """A named path through a procedural world, rendered frame by frame while iterating.

    Attributes: ``uri``, ``camera`` (rectified, default 752×480, HFOV 90°), ``ground_truth``
    (exact left-camera trajectory), ``ins`` (the same seen by the emulated GNSS/INS), ``path``
    (robot base SE(2) poses), ``config``; ``world`` (a :class:`SyntheticWorld`, built on first
    use) renders frames. ``frame(i)`` renders any frame directly.
    """

    def __init__(self, config: SyntheticConfig, mount: CameraMount | None = None,
                 ins_noise: InsNoise | None = None) -> None:
        self.config = config
        self.mount = mount or CameraMount()
        camera = default_camera(config.width, config.height, config.hfov, self.mount.baseline)
        self.path = config.path()
        self._cam_mats = self.path.camera_matrices(self.mount)
        gt = Trajectory.from_matrices(self.path.timestamps, self._cam_mats, name="ground_truth")
        super().__init__(config.uri(), camera, gt)
        noise = ins_noise or InsNoise(tau=config.ins_tau)
        # The INS runs at its own 20 Hz clock (the paper's BD992), whatever the camera rate.
        if float(self.path.timestamps[-1]) * config.ins_rate > MAX_PATH_SAMPLES:
            raise SequenceError(f"{self.uri}: ins_rate={config.ins_rate:g} over "
                                f"{float(self.path.timestamps[-1]):.6g} s is more than "
                                f"{MAX_PATH_SAMPLES} INS samples; lower ins_rate or shorten it")
        t_ins = np.arange(0.0, float(self.path.timestamps[-1]) + 1e-9, 1.0 / config.ins_rate)
        bx, by, byaw = self.path.at(t_ins)
        self.ins = ins_camera_trajectory(robot_poses(bx, by, byaw), t_ins,
                                         self.mount.T_base_cleft(), noise, config.seed,
                                         config.ins_rate)
        self._world: SyntheticWorld | None = None

    @property
    def world(self) -> SyntheticWorld:
        """The rendering world (built on first access: ~1–3 s)."""
        if self._world is None:
            c = self.config
            sensor = SensorModel(noise=c.noise, exposure=c.exposure, blur=c.blur, seed=c.seed)
            self._world = SyntheticWorld(c.world_params(), self.camera, self.mount, sensor,
                                         path_xy=self.site_path(), cache=True)
        return self._world

    def __len__(self) -> int:
        return len(self.path)

    def site_path(self) -> NDArray[np.float64]:
        """(K,2) path the world is laid out around: one full lap of the named curve (plus any
        driven part beyond it), so shorter or longer runs of a name share one world."""
        curve = self.path.curve
        lap = site_xy(curve)
        if not curve.closed and self.path.length > curve.lap_length:
            return np.vstack([lap, self.path.xy[:: max(1, len(self.path) // 800)]])
        return lap

    def timestamps(self) -> NDArray[np.float64]:
        """Frame stamps (s) without rendering."""
        return self.path.timestamps.copy()

    def frame(self, index: int) -> StereoFrame:
        """Render frame ``index`` (deterministic: same seed and index → same images)."""
        if not 0 <= index < len(self):
            raise SequenceError(f"{self.uri}: frame index {index} out of range [0, {len(self)})")
        left, right = self.world.render(self._cam_mats[index], index=index,
                                        exposure_poses=self._exposure(index))  # type: ignore
        return StereoFrame(float(self.path.timestamps[index]), left, right, index)

    def _exposure(self, index: int) -> NDArray[np.float64] | None:
        """Left-camera poses across the shutter interval when motion blur is on."""
        blur = self.config.blur
        if blur <= 0:
            return None
        t = self.path.timestamps[index] + np.linspace(-0.5, 0.5, 3) * blur / self.config.rate
        x, y, yaw = self.path.at(t)
        from vslam.io.synthetic.rig import camera_poses_from_robot

        return camera_poses_from_robot(x, y, yaw, self.mount)

    def _frames(self) -> Iterator[StereoFrame]:
        for i in range(len(self)):
            yield self.frame(i)

    def close(self) -> None:
        """Drop the world (textures, helper thread) so a finished sequence frees its memory."""
        if self._world is not None:
            self._world.close()
        self._world = None


def open_synthetic(name: str, params: Mapping[str, str] | None = None) -> SyntheticSequence:
    """Open ``synthetic:NAME?key=value…``; unknown keys raise SequenceError listing valid ones.

    Names: ``lemniscate`` (19 × 10 m figure-eight, 2 laps), ``square-loop`` (10 m, 1 lap),
    ``straight`` (30 m). Common keys: ``duration speed rate seed width height hfov noise
    exposure blur preset density contrast repetition min_distance max_distance ins_tau
    ins_rate``; path keys: ``laps`` (lemniscate, square-loop), ``side`` (square-loop),
    ``distance`` (straight).
    """
    cfg = parse_synthetic_params(name, dict(params or {}))
    return SyntheticSequence(cfg)
