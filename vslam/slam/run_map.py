"""Map files in a run (``vslam run --load-map FILE --save-map FILE --localization-only``).

A run that loads or saves a map scores in the map's frame: the map file records, for each
map, its root keyframe's pose in the sequence's truth (and INS) world (``extra["roots"]``);
the map's origin there is that pose times the root's map pose (so it follows the root when an
optimisation moves it). ``ground_truth.tum``/``ins.tum`` of such a run are written in the
active map's frame, so ``--align none`` APE means something for a run that relocalised into a
loaded map: its poses come out in that map's frame, not in its own first camera's. Without an
origin for the active map the truth stays in the sequence's frame and a warning says
unaligned figures mean nothing.

The truth of two recordings of one site shares the site's world, but a bag's INS is ENU from
its own first fix: a loaded map's INS origins are used only when the run is on the recording
the map was built on (the file's ``extra["sequence"]``); otherwise the INS stays in the
sequence's frame, with a warning, and no unaligned INS figure is given.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vslam.arrays import F64
from vslam.errors import SettingsError, VslamError
from vslam.fileio import OutputPathError
from vslam.trajectory import Trajectory

if TYPE_CHECKING:
    from vslam.slam.backend.map import Map
    from vslam.slam.backend.map_io import MapMeta
    from vslam.slam.system import Slam

__all__ = ["MapPlacement", "MapRunOptions", "pose_at", "start_from_map"]

log = logging.getLogger(__name__)


#: Largest gap (s) between a keyframe's stamp and the reference sample taken as its pose.
ORIGIN_MAX_DT = 0.01
#: The references a map origin is recorded against (``ground_truth.tum``, ``ins.tum``).
REFERENCES = ("truth", "ins")


@dataclass(frozen=True, slots=True)
class MapRunOptions:
    """What a run does with map files: ``load`` one before the first frame, ``save`` the Atlas
    at the end, track ``localization_only`` (needs ``load``). Checked when built."""

    load: Path | None = None
    save: Path | None = None
    localization_only: bool = False

    def __post_init__(self) -> None:
        if self.localization_only and self.load is None:
            raise SettingsError(
                "--localization-only: needs --load-map FILE (localisation mode tracks in a "
                "loaded map and builds none)"
            )
        if self.save is not None and Path(self.save).is_dir():
            raise OutputPathError(f"{self.save}: is a folder; --save-map expects a file path")

    @property
    def used(self) -> bool:
        """Whether a map file is loaded or saved (the run then scores in the map's frame)."""
        return self.load is not None or self.save is not None


def start_from_map(slam: Slam, opts: MapRunOptions | None) -> MapMeta | None:
    """Load ``opts.load`` into ``slam`` and set its mode (before the first frame)."""
    if opts is None or opts.load is None:
        return None
    try:
        meta = slam.load_map(opts.load)
    except BaseException:
        slam.close()  # no mapper thread, BA worker or BLAS limit left behind
        raise
    slam.localization_only = opts.localization_only
    return meta


def pose_at(ref: Trajectory | None, stamp: float) -> F64 | None:
    """The 4×4 pose of ``ref`` at its sample nearest ``stamp`` (None: none within
    :data:`ORIGIN_MAX_DT`)."""
    if ref is None or not len(ref):
        return None
    i = int(np.argmin(np.abs(ref.timestamps - stamp)))
    if abs(float(ref.timestamps[i]) - stamp) > ORIGIN_MAX_DT:
        return None
    return ref[i : i + 1].matrices()[0]


def _root(mp: Map) -> Any:
    """The map's root keyframe (its first one when the root is gone)."""
    if mp.root is not None and mp.root in mp.keyframes:
        return mp.keyframes[mp.root]
    return mp.keyframes[min(mp.keyframes)]


def _recording(uri: str) -> tuple[str, ...]:
    """What identifies a recording in a sequence URI: scheme, location (a path resolved),
    fragment and options; the URI as written when it does not parse."""
    from vslam.io.sequences import parse_uri

    try:
        spec = parse_uri(uri)
    except VslamError:
        return (uri.strip(),)
    path = spec.path()
    where = str(path.resolve()) if path.exists() else spec.location
    return (spec.scheme, where, spec.fragment, *sorted(f"{k}={v}" for k, v in spec.params.items()))


def foreign_ins_reason(loaded: MapMeta | None, uri: str | None) -> str | None:
    """Why a loaded map's INS origins do not apply to this run's INS (None: they do, or
    nothing is loaded): the map was built on another recording, or its file or this run does
    not say which recording it is. A bag's INS is ENU from its own first fix, so another
    recording's INS origin places this one's by metres wrong."""
    if loaded is None:
        return None
    built_on = loaded.extra.get("sequence")
    if not isinstance(built_on, str) or not built_on:
        return "the map file does not record the recording it was built on"
    if uri is None:
        return f"the map was built on {built_on} and this run's recording is not known"
    if _recording(built_on) != _recording(uri):
        return (f"the map was built on {built_on}, this run is on {uri} (each recording's INS "
                "is in its own frame)")
    return None


def _root_poses(
    slam: Slam, refs: dict[str, Trajectory | None], loaded: MapMeta | None,
    foreign_ins: bool = False,
) -> dict[str, dict[str, Any]]:
    """Per reference, per map id: the root keyframe's id and its reference pose (``root``,
    ``T_ref_root``). Loaded maps keep the file's (their keyframe stamps belong to another
    run), but not the file's INS ones when ``foreign_ins`` (another recording's INS frame);
    this run's maps take the reference sample at their root keyframe's stamp."""
    known = dict(loaded.extra.get("roots", {})) if loaded is not None else {}
    if foreign_ins:
        known.pop("ins", None)
    loaded_ids = {str(k) for k in slam.loaded_map_ids}
    out: dict[str, dict[str, Any]] = {}
    for name in REFERENCES:
        got = {str(k): v for k, v in dict(known.get(name, {})).items()}
        for mp in slam.tracker.maps:
            key = str(mp.map_id)
            if key in got or key in loaded_ids or not mp.keyframes:
                continue
            root = _root(mp)
            T = pose_at(refs.get(name), float(root.timestamp))
            if T is not None:
                got[key] = {"root": int(root.id), "T_ref_root": T.tolist()}
        out[name] = got
    return out


def _origin(mp: Map | None, entry: Any) -> F64 | None:
    """T_ref_map of map ``mp`` from its root's reference pose and the root's current map pose
    (so a later optimisation that moves the root moves the origin with it)."""
    if mp is None or not isinstance(entry, dict):
        return None
    root = mp.keyframes.get(int(entry.get("root", -1)))
    if root is None:
        return None
    return np.asarray(entry["T_ref_root"], np.float64) @ root.T_cw


@dataclass
class MapPlacement:
    """Where the maps of a run lie in the references' worlds, and the map file's outcome."""

    opts: MapRunOptions
    loaded: MapMeta | None
    roots: dict[str, dict[str, Any]]
    active: Map
    #: The error saving the map (raised after run.json is written), None when saved or not asked.
    save_error: VslamError | None = None
    record: dict[str, Any] = field(default_factory=dict)
    #: Why the loaded map's INS origins were not used (None: used, or none loaded).
    ins_dropped: str | None = None

    @classmethod
    def of(
        cls,
        slam: Slam,
        opts: MapRunOptions,
        loaded: MapMeta | None,
        gt: Trajectory | None,
        ins: Trajectory | None,
        uri: str | None = None,
    ) -> MapPlacement | None:
        """The placement of a run on recording ``uri`` that loads or saves a map (None: it
        does neither). A loaded map's INS origins are dropped, with a warning, unless the map
        was built on this recording (:func:`foreign_ins_reason`)."""
        if not opts.used:
            return None
        file_ins = dict(loaded.extra.get("roots", {})).get("ins") if loaded is not None else None
        # only when the file has INS origins this run's INS would be placed by
        reason = foreign_ins_reason(loaded, uri) if ins is not None and file_ins else None
        if reason is not None:
            log.warning("the loaded map's INS origins are not used: %s; the INS is left in "
                        "the sequence's frame and no unaligned INS figure is given", reason)
        roots = _root_poses(slam, {"truth": gt, "ins": ins}, loaded, reason is not None)
        return cls(opts, loaded, roots, slam.map, ins_dropped=reason)

    @classmethod
    def place(
        cls,
        slam: Slam,
        opts: MapRunOptions | None,
        loaded: MapMeta | None,
        gt: Trajectory | None,
        ins: Trajectory | None,
        uri: str,
    ) -> tuple[MapPlacement | None, Trajectory | None, Trajectory | None]:
        """(placement, truth, INS) after a run: with a map file, truth and INS in the active
        map's frame and the map saved (an error kept for later); else (None, gt, ins)."""
        place = None if opts is None else cls.of(slam, opts, loaded, gt, ins, uri)
        if place is None:
            return None, gt, ins
        gt_map, ins_map = place.in_map(gt, "truth"), place.in_map(ins, "ins")
        place.save(slam, uri)
        return place, gt_map, ins_map

    def in_map(self, traj: Trajectory | None, name: str) -> Trajectory | None:
        """``traj`` (reference ``name``) in the active map's frame; as is, with a warning,
        when the map has no recorded origin for that reference."""
        if traj is None:
            return None
        T = self._origin(name)
        if T is None and name == "ins" and self.ins_dropped is not None:
            return traj  # warned when placed, with the reason
        if T is None:
            log.warning("map %d has no %s origin: %s written in the sequence's frame, so APE "
                        "without alignment means nothing", self.active.map_id, name, name)
            return traj
        T_map_ref = np.linalg.inv(T)
        return traj.transform(T_map_ref[:3, :3], T_map_ref[:3, 3]).with_name(traj.name)

    def _origin(self, name: str) -> F64 | None:
        """T_ref_map of the active map for reference ``name`` (None: not known)."""
        return _origin(self.active, self.roots.get(name, {}).get(str(self.active.map_id)))

    def frame_name(self, name: str) -> str:
        """``"map N"`` when reference ``name`` is written in map N's frame, else "sequence"."""
        return f"map {self.active.map_id}" if self._origin(name) is not None else "sequence"

    def save(self, slam: Slam, uri: str) -> None:
        """Save the Atlas to ``opts.save`` (if asked); an error is kept in :attr:`save_error`
        so the run's other outputs are written first."""
        path = self.opts.save
        if path is None:
            return
        extra = {"roots": self.roots, "sequence": uri}
        try:
            size = slam.save_map(path, extra)
        except VslamError as err:
            self.save_error = err
        except OSError as err:
            self.save_error = OutputPathError(f"{path}: cannot write the map file "
                                              f"({err.strerror or err})")
        else:
            self.record["saved_map_bytes"] = size
            log.info("%s: map saved (%d bytes)", path, size)

    def summary(
        self, slam: Slam, scored: Trajectory | None, gt: Trajectory | None,
        online: Trajectory, kfs: Trajectory, use_ins: bool,
    ) -> dict[str, Any]:
        """run.json's map record: files, mode, what was loaded, the first pose, the frames
        the references are written in and APE without alignment (meaningful in a map frame)."""
        out: dict[str, Any] = {
            "loaded_map": None if self.opts.load is None else str(self.opts.load),
            "saved_map": None if self.opts.save is None else str(self.opts.save),
            "saved_map_bytes": self.record.get("saved_map_bytes"),
            "map_save_error": None if self.save_error is None else str(self.save_error),
            "localization_only": self.opts.localization_only,
            "keyframes_loaded": slam.keyframes_loaded,
            "first_pose_frame": slam.first_pose_index,
            "ground_truth_frame": self.frame_name("truth"),
            "ins_frame": self.frame_name("ins"),
        }
        pairs = [("", scored, "ins" if use_ins else "truth")]
        if use_ins:
            pairs.append(("_truth", gt, "truth"))
        if self.ins_dropped is not None:
            out["ins_frame_reason"] = self.ins_dropped
        for suffix, ref, name in pairs:
            if ref is None or self.frame_name(name) == "sequence":
                if ref is not None and name == "ins" and self.ins_dropped is not None:
                    out.update({f"{k}{suffix}": None for k in _UNALIGNED_KEYS})
                continue
            out.update({f"{k}{suffix}": v for k, v in _unaligned(ref, online, kfs).items()})
        return out


#: run.json's APE figures without alignment (in the map's frame).
_UNALIGNED_KEYS = ("ape_odom_rmse_noalign", "ape_kf_rmse_noalign")


def _unaligned(ref: Trajectory, online: Trajectory, kfs: Trajectory) -> dict[str, float | None]:
    """APE RMSE without alignment of the online poses and the keyframes against ``ref``."""
    from vslam.metrics import ape

    out: dict[str, float | None] = {}
    for key, est in zip(_UNALIGNED_KEYS, (online, kfs), strict=True):
        if not len(est):  # e.g. no keyframe in a localisation run
            out[key] = None
            continue
        try:
            out[key] = round(float(ape(ref, est, align="none").stats.rmse), 6)
        except (VslamError, ValueError) as err:
            log.warning("%s not computed: %s", key, err)
            out[key] = None
    return out
