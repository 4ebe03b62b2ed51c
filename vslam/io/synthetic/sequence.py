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
from vslam.io.base import BaseSequence
from vslam.io.synthetic.calib import CalibErrors
from vslam.io.synthetic.ins import InsNoise, ins_camera_trajectory
from vslam.io.synthetic.light import Lighting, LightParams
from vslam.io.synthetic.paths import (
    MAX_PATH_SAMPLES,
    PATH_NAMES,
    RobotPath,
    make_path,
    site_xy,
)
from vslam.io.synthetic.render import SensorModel, SyntheticWorld, default_camera
from vslam.io.synthetic.rig import CameraMount, camera_poses_from_robot, robot_poses
from vslam.io.synthetic.terrain import (
    HeightField,
    TerrainParams,
    VibrationParams,
    body_poses,
    vibration,
)
from vslam.io.synthetic.world import PRESETS, WorldParams
from vslam.trajectory import Trajectory

__all__ = [
    "COMMON_KEYS",
    "PATH_KEYS",
    "SITE_DEFAULTS",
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
    # Work-site keys (None: the preset's value, else SITE_DEFAULTS): terrain, vibration,
    # calibration errors, light and air.
    terrain: float | None = None
    terrain_wl_min: float | None = None
    terrain_wl_max: float | None = None
    stones: float | None = None
    stone_height: float | None = None
    ruts: float | None = None
    vibration: float | None = None
    vibration_m: float | None = None
    shutter: float | None = None
    calib_baseline_scale: float | None = None
    calib_rot_deg: float | None = None
    calib_fx_scale: float | None = None
    calib_cx_px: float | None = None
    clouds: float | None = None
    cloud_scale: float | None = None
    wind: float | None = None
    shade: float | None = None
    ae_tau: float | None = None
    glare: float | None = None
    sun_az: float | None = None
    sun_el: float | None = None
    haze: float | None = None
    # Losing tracking on purpose (issue 16): black frames, a jump along the path, where the run
    # begins (fraction of a lap), another sensor-noise draw of the same world.
    blackout: tuple[tuple[float, float], ...] = ()
    kidnap: tuple[float, float] | None = None
    start: float = 0.0
    noise_seed: int | None = None

    def site(self, key: str) -> float:
        """Effective work-site value of ``key``: the URI's, else the preset's, else default."""
        val = getattr(self, key)
        if val is not None:
            return float(val)
        base = (PRESET_SITE.get(self.preset, {}) if self.preset in PRESETS
                else load_preset_file(Path(self.preset), site=True))
        return float(base.get(key, SITE_DEFAULTS[key]))

    def terrain_params(self) -> TerrainParams:
        """Ground roughness of this sequence."""
        return TerrainParams(rms=self.site("terrain"), wl_min=self.site("terrain_wl_min"),
                             wl_max=self.site("terrain_wl_max"), stones=self.site("stones"),
                             stone_height=self.site("stone_height"),
                             rut_depth=self.site("ruts"), seed=self.seed)

    def vibration_params(self) -> VibrationParams:
        """Rig vibration of this sequence."""
        return VibrationParams(amp_deg=self.site("vibration"), amp_m=self.site("vibration_m"),
                               seed=self.seed)

    def calib_errors(self) -> CalibErrors:
        """Errors of the calibration handed to SLAM."""
        return CalibErrors(baseline_scale=self.site("calib_baseline_scale"),
                           rot_deg=self.site("calib_rot_deg"),
                           fx_scale=self.site("calib_fx_scale"), cx_px=self.site("calib_cx_px"))

    def light_params(self) -> LightParams:
        """Light and air of this sequence."""
        return LightParams(clouds=self.site("clouds"), cloud_scale=self.site("cloud_scale"),
                           wind=self.site("wind"), shade=self.site("shade"),
                           ae_tau=self.site("ae_tau"), glare=self.site("glare"),
                           sun_az_deg=self.site("sun_az"), sun_el_deg=self.site("sun_el"),
                           haze=self.site("haze"), seed=self.seed)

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
        base = {k: v for k, v in base.items() if k not in SITE_DEFAULTS}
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
        q = {f.name: _uri_value(getattr(self, f.name)) for f in fields(self)
             if f.name != "name" and getattr(self, f.name) != getattr(default, f.name)}
        return f"synthetic:{self.name}" + (f"?{urlencode(q)}" if q else "")


def _uri_value(val: Any) -> Any:
    """A config value as its URI text (``blackout`` and ``kidnap`` are ``A:B`` lists)."""
    if isinstance(val, tuple):
        items = val if val and isinstance(val[0], tuple) else (val,)
        return ",".join(":".join(f"{x:g}" for x in item) for item in items)
    return val


def _times(key: str, text: str, what: str) -> list[float]:
    """Colon-separated finite non-negative numbers of option ``key`` (``what`` says the form)."""
    try:
        vals = [float(v) for v in text.split(":")]
    except ValueError:
        vals = []
    if not vals or not all(math.isfinite(v) and v >= 0 for v in vals):
        raise SequenceError(f"synthetic option {key}={text!r}: expected {what}")
    return vals


def _blackout(key: str, text: str) -> tuple[tuple[float, float], ...]:
    """``T0:T1[,T2:T3…]`` seconds: windows of black frames, each with T0 < T1."""
    what = "T0:T1[,T2:T3...] in seconds with 0 <= T0 < T1"
    spans = []
    for part in text.split(","):
        vals = _times(key, part, what)
        if len(vals) != 2 or not vals[0] < vals[1]:
            raise SequenceError(f"synthetic option {key}={text!r}: expected {what}")
        spans.append((vals[0], vals[1]))
    return tuple(spans)


def _kidnap(key: str, text: str) -> tuple[float, float]:
    """``T[:F]``: at T seconds the camera jumps F of a lap ahead on the path (default 0.25)."""
    what = "T[:F] (jump at T s by a fraction 0 < F < 1 of a lap, default 0.25)"
    vals = _times(key, text, what)
    if len(vals) == 1:
        vals.append(KIDNAP_LAP_FRACTION)
    if len(vals) != 2 or not 0.0 < vals[1] < 1.0:
        raise SequenceError(f"synthetic option {key}={text!r}: expected {what}")
    return (vals[0], vals[1])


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
    "terrain": _num(float, 0.0, 0.5),
    "terrain_wl_min": _num(float, 0.05, 100.0),
    "terrain_wl_max": _num(float, 0.05, 100.0),
    "stones": _num(float, 0.0, 10.0),
    "stone_height": _num(float, 0.0, 0.5),
    "ruts": _num(float, 0.0, 0.5),
    "vibration": _num(float, 0.0, 2.0),
    "vibration_m": _num(float, 0.0, 0.05),
    "shutter": _num(float, 0.0, 0.1),
    "calib_baseline_scale": _num(float, 0.9, 1.1),
    "calib_rot_deg": _num(float, -2.0, 2.0),
    "calib_fx_scale": _num(float, 0.9, 1.1),
    "calib_cx_px": _num(float, -50.0, 50.0),
    "clouds": _num(float, 0.0, 0.9),
    "cloud_scale": _num(float, 1.0, 10000.0),
    "wind": _num(float, 0.0, 50.0),
    "shade": _num(float, 0.0, 0.9),
    "ae_tau": _num(float, 0.0, 60.0),
    "glare": _num(float, 0.0, 1.0),
    "sun_az": _num(float, -360.0, 360.0),
    "sun_el": _num(float, 1.0, 89.0),
    "haze": _num(float, 0.0, 0.1),
    "blackout": _blackout,
    "kidnap": _kidnap,
    "start": _num(float, 0.0, 0.999999),
    "noise_seed": _num(int, 0, 2**31 - 1),
}

#: How far along the path (fraction of a lap) ``kidnap=T`` moves the camera by default.
KIDNAP_LAP_FRACTION = 0.25
#: Options that move the camera along the path, so only closed paths (laps) take them.
LAP_KEYS = ("start", "kidnap")

#: Defaults of the work-site keys (all effects off, exact calibration).
SITE_DEFAULTS: dict[str, float] = {
    "terrain": 0.0, "terrain_wl_min": 0.5, "terrain_wl_max": 5.0, "stones": 0.0,
    "stone_height": 0.04, "ruts": 0.0, "vibration": 0.0, "vibration_m": 0.0, "shutter": 0.008,
    "calib_baseline_scale": 1.0, "calib_rot_deg": 0.0, "calib_fx_scale": 1.0,
    "calib_cx_px": 0.0, "clouds": 0.0, "cloud_scale": 30.0, "wind": 3.0, "shade": 0.0,
    "ae_tau": 0.5, "glare": 0.0, "sun_az": 30.0, "sun_el": 25.0, "haze": 0.0,
}

#: Work-site keys of the built-in presets (their world keys are in ``world.PRESETS``);
#: ``datasets/presets/<name>.yaml`` holds both.
PRESET_SITE: dict[str, dict[str, float]] = {
    "rough-site": {
        "terrain": 0.03, "terrain_wl_min": 0.5, "terrain_wl_max": 5.0, "stones": 0.05,
        "stone_height": 0.05, "ruts": 0.04, "vibration": 0.08, "vibration_m": 0.002,
        "shutter": 0.01, "calib_baseline_scale": 1.003, "calib_rot_deg": 0.05,
        "calib_fx_scale": 1.002, "calib_cx_px": 0.5, "clouds": 0.5, "shade": 0.45,
        "ae_tau": 0.6, "glare": 0.35, "haze": 0.004,
    },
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
    lap_keys = [k for k in LAP_KEYS if k in values]
    if lap_keys and name not in ("lemniscate", "square-loop"):
        raise SequenceError(f"synthetic:{name}: option(s) {', '.join(lap_keys)} move the camera "
                            "by a fraction of a lap: expected a closed path (lemniscate, "
                            "square-loop)")
    cfg = SyntheticConfig(name=name, **values)
    if cfg.preset not in PRESETS and not Path(cfg.preset).is_file():
        raise SequenceError(
            f"synthetic:{name}: preset {cfg.preset!r} is neither a built-in "
            f"({', '.join(sorted(PRESETS))}) nor an existing YAML file")
    return cfg


def load_preset_file(path: Path, site: bool = False) -> dict[str, Any]:
    """World parameters from a preset YAML file (a mapping of ``WorldParams`` fields and
    work-site keys); ``site=True`` returns the work-site keys (terrain, calibration, light)
    instead of the world parameters."""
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
    allowed = set(WorldParams.field_names()) | set(SITE_DEFAULTS)
    bad = sorted(set(data) - allowed)
    if bad:
        raise SequenceError(f"{path}: unknown world parameter(s) {', '.join(bad)}: expected "
                            f"some of {', '.join(sorted(allowed))}")
    if site:
        return {k: COMMON_KEYS[k](k, str(v)) for k, v in data.items() if k in SITE_DEFAULTS}
    return {k: v for k, v in data.items() if k not in SITE_DEFAULTS}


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
        #: The calibration the world renders with; ``camera`` is the one handed to SLAM.
        self.true_camera = default_camera(config.width, config.height, config.hfov,
                                          self.mount.baseline)
        self.calib_errors = config.calib_errors()
        camera = self.calib_errors.given_camera(self.true_camera)
        self.path = config.path()
        tp = config.terrain_params()
        self.height_field = HeightField(tp) if tp.active else None
        self.vibration = config.vibration_params()
        self._rough = self.height_field is not None or self.vibration.active
        stamps = self.path.timestamps
        if self._rough:
            self._cam_mats = self._body(stamps) @ self.mount.T_base_cleft()
        elif config.start or config.kidnap:
            self._cam_mats = camera_poses_from_robot(*self.base_at(stamps), self.mount)
        else:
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
        ins_base = self._body(t_ins) if self._rough else robot_poses(*self.base_at(t_ins))
        self.ins = ins_camera_trajectory(ins_base, t_ins,
                                         self.mount.T_base_cleft(), noise, config.seed,
                                         config.ins_rate)
        self._world: SyntheticWorld | None = None

    @property
    def world(self) -> SyntheticWorld:
        """The rendering world (built on first access: ~1–3 s)."""
        if self._world is None:
            c = self.config
            noise_seed = c.seed if c.noise_seed is None else c.noise_seed
            sensor = SensorModel(noise=c.noise, exposure=c.exposure, blur=c.blur, seed=noise_seed)
            light = c.light_params()
            lighting = None
            if light.active:
                lighting = Lighting(light, self.true_camera)
                lighting.set_exposure(self._cam_mats, self.path.timestamps)
            t_lr = (None if self.calib_errors.rot_deg == 0
                    else self.calib_errors.true_right(self.mount.T_cleft_cright()))
            self._world = SyntheticWorld(c.world_params(), self.true_camera, self.mount, sensor,
                                         path_xy=self.site_path(), cache=True,
                                         T_cleft_cright=t_lr, lighting=lighting)
        return self._world

    def path_time(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Where on the path (its own time, s) the camera is at stamps ``t``: shifted by
        ``start`` and, from the kidnap on, by the kidnap's jump; ``t`` itself without them."""
        c = self.config
        if not (c.start or c.kidnap):
            return t
        lap_s = self.path.curve.lap_length / self.path.speed
        tau = np.asarray(t, dtype=np.float64) + c.start * lap_s
        if c.kidnap is not None:
            tau = tau + np.where(np.asarray(t) >= c.kidnap[0], c.kidnap[1] * lap_s, 0.0)
        return tau

    def base_at(self, t: NDArray[np.float64],
                around: float | None = None) -> tuple[NDArray[np.float64], ...]:
        """(x, y, yaw) of the robot base at stamps ``t``; with ``around`` (a frame stamp) all
        of ``t`` is placed relative to that frame, so an exposure never straddles a kidnap."""
        if around is None:
            return self.path.at(self.path_time(t))
        t = np.asarray(t, dtype=np.float64)
        return self.path.at(self.path_time(np.array([around]))[0] + (t - around))

    def _body(self, t: NDArray[np.float64], around: float | None = None) -> NDArray[np.float64]:
        """(N,4,4) 6-DoF base poses at times ``t`` on the rough ground, with vibration."""
        x, y, yaw = self.base_at(t, around)
        vib = vibration(t, self.vibration) if self.vibration.active else None
        return body_poses(x, y, yaw, self.height_field, vib=vib)

    def _motion_px(self, index: int) -> tuple[float, float] | None:
        """Image motion (px) of the optical axis over the shutter (vibration blur)."""
        if not self.vibration.active:
            return None
        sh = self.config.site("shutter")
        t0 = float(self.path.timestamps[index])
        a, b = (self._body(np.array([t0 - 0.5 * sh, t0 + 0.5 * sh]), around=t0)
                @ self.mount.T_base_cleft())
        d = a[:3, :3].T @ b[:3, :3] @ np.array([0.0, 0.0, 1.0])
        c = self.true_camera
        return (c.fx * d[0] / d[2], c.fy * d[1] / d[2])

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
        t = float(self.path.timestamps[index])
        if any(t0 <= t < t1 for t0, t1 in self.config.blackout):
            black = np.zeros((self.config.height, self.config.width), dtype=np.uint8)
            return StereoFrame(t, black, black.copy(), index)
        if self._rough or self.world.lighting is not None:
            left, right = self.world.render(  # type: ignore[misc]
                self._cam_mats[index], index=index, exposure_poses=self._exposure(index),
                time=float(self.path.timestamps[index]), motion_px=self._motion_px(index))
        else:
            left, right = self.world.render(self._cam_mats[index], index=index,
                                            exposure_poses=self._exposure(index))  # type: ignore
        return StereoFrame(float(self.path.timestamps[index]), left, right, index)

    def _exposure(self, index: int) -> NDArray[np.float64] | None:
        """Left-camera poses across the shutter interval when motion blur is on."""
        blur = self.config.blur
        if blur <= 0:
            return None
        t0 = float(self.path.timestamps[index])
        t = t0 + np.linspace(-0.5, 0.5, 3) * blur / self.config.rate
        if self._rough:
            return self._body(t, around=t0) @ self.mount.T_base_cleft()
        return camera_poses_from_robot(*self.base_at(t, around=t0), self.mount)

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
