"""The stereo SLAM system: ``Slam(settings, camera).track(frame) -> Pose | None``.

Wraps the front end (ORB extraction + stereo matching), the tracker, local mapping (a
background thread by default, see :mod:`vslam.slam.backend.local_mapping`, which calls the keyframe
hooks of the back-end, e.g. loop closing) and the bookkeeping needed for the three output
trajectories: online poses as published, keyframe poses after the last optimisation (culled
keyframes left out), and every frame re-derived from its reference keyframe at the end
(through the spanning-tree parent when that keyframe was culled). World = first camera frame.

``Settings.deterministic`` runs the same steps at fixed points instead: local mapping and
loop closing inline right after each keyframe, in order, the bundle adjustments (local and
global) in this process, and every random choice seeded from ``seed`` (OpenCV's and numpy's
generators, the loop-verification RANSAC), so the same input gives the same bytes.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from vslam.arrays import F64
from vslam.camera import StereoCamera, StereoFrame
from vslam.errors import SettingsError, VslamError
from vslam.slam.backend import BackendUnavailableError
from vslam.slam.backend.ba_worker import BAWorker
from vslam.slam.backend.keyframe_db import KeyframeDatabase
from vslam.slam.backend.local_mapping import (
    KeyframeHook,
    LocalMapper,
    LocalMappingOptions,
    LockingKeyframeHook,
)
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.blas import single_threaded_blas
from vslam.slam.frontend.frame import Frame, FrontEnd, Pyramid
from vslam.slam.frontend.tracking import Tracker, TrackerOptions, TrackState
from vslam.slam.geometry import invert
from vslam.slam.settings import Settings, canonical_values, settings_hash
from vslam.trajectory import Trajectory

if TYPE_CHECKING:
    import os

    from vslam.slam.backend.map_io import MapMeta
    from vslam.slam.places.loop_closing import LoopCloser
    from vslam.slam.places.vocabulary import Vocabulary

__all__ = ["Pose", "Slam", "deterministic_seed"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Pose:
    """A published pose: timestamp (s) and ``T_wc`` (camera in world, 4×4)."""

    timestamp: float
    T_wc: F64 = field(repr=False)
    keyframe: bool = False
    relocalized: bool = False

    @property
    def position(self) -> F64:
        """Camera centre in the world."""
        return self.T_wc[:3, 3].copy()


def _make_loop_closer(
    camera: StereoCamera,
    on_correction: Callable[[], None],
    offload: Callable[..., Any],
    seed: int | None = None,
) -> LoopCloser:
    """The loop-closing hook (``seed`` given: deterministic, global BA inline, verification
    seeded). Loop closing was asked for (``System.LoopClosing``), so a back-end that cannot
    run (gtsam, the vocabulary) is an error that says so, not a run silently without loops."""
    try:
        from vslam.slam.backend.global_ba import GlobalBAParams
        from vslam.slam.places.loop_closing import LoopCloser, LoopClosingParams

        params = None
        if seed is not None:
            params = LoopClosingParams(global_ba=GlobalBAParams(mode="inline"), seed=seed)
        return LoopCloser(camera, params=params, on_correction=on_correction, offload=offload)
    except (ImportError, VslamError) as err:
        raise BackendUnavailableError(
            f"System.LoopClosing: loop closing cannot run ({err}); install what it needs "
            "or turn it off (--no-loop-closure, or System.LoopClosing: 0)"
        ) from err


def _attach_map_merger(closer: LoopCloser | None, tracker: Tracker, seed: int | None) -> Any:
    """Atlas map merging, with loop closing (it shares its place index); None without."""
    if closer is None:
        return None
    from vslam.slam.places.map_merge import attach_map_merger

    return attach_map_merger(closer, tracker, seed)


def _place_database(loop_closer: LoopCloser | None) -> KeyframeDatabase | None:
    """The relocalisation place index over loop closing's vocabulary (else the default one)."""
    vocab = None if loop_closer is None else loop_closer.vocab
    return KeyframeDatabase(vocab) if vocab is not None else KeyframeDatabase.default()


def seed_global_rngs(seed: int) -> int:
    """Seed OpenCV's and numpy's global generators from ``seed`` folded into 32 bits (numpy's
    unsigned seed; OpenCV takes the same bits as a signed C int). Returns the folded seed."""
    import cv2

    s = int(seed) % 2**32
    cv2.setRNGSeed(s - 2**32 if s >= 2**31 else s)
    np.random.seed(s)
    return s


def deterministic_seed(seed: int | None) -> int:
    """The seed of a deterministic run: ``seed`` (0 when none was given), folded into 32 bits;
    OpenCV's and numpy's generators are seeded (:func:`seed_global_rngs`)."""
    return seed_global_rngs(0 if seed is None else seed)


def _timings(mapper: LocalMapper, tracker: Tracker) -> dict[str, list[float]]:
    """The per-stage ms lists: front end and tracking per frame, the mapper's and tracking's
    waits filled where they happen (the mapper thread, the map lock, the mapper's queue)."""
    return {
        "extract": [],
        "stereo": [],
        "track": [],
        "map": [],
        "total": [],
        # filled by the mapper (thread): per keyframe
        "local_ba": mapper.ba_ms,
        "local_mapping": mapper.process_ms,
        "mapping_lock": mapper.max_lock_ms,
        # per frame: ms tracking waited for the map lock
        "lock_wait": tracker.lock_wait_ms,
        # per keyframe: ms tracking waited for room in the mapper's queue
        "backpressure": tracker.backpressure_ms,
    }


class Slam:
    """Stereo ORB SLAM over one camera; feed frames in time order to :meth:`track`."""

    def __init__(
        self,
        settings: Settings,
        camera: StereoCamera | None = None,
        *,
        local_ba: bool = True,
        hooks: list[KeyframeHook] | None = None,
        tracker_options: TrackerOptions | None = None,
        mapping_options: LocalMappingOptions | None = None,
        seed: int | None = None,
    ) -> None:
        """``local_ba`` switches the mapper's bundle adjustment; ``mapping_options`` picks the
        rest (``threaded=False`` runs it inline; without it the tracker options'
        triangulation choices are used); ``hooks`` run before loop closing. With
        ``settings.deterministic`` the mapper runs inline whatever ``mapping_options`` say
        and ``seed`` (None: 0) seeds every random choice."""
        cam = camera if camera is not None else settings.camera
        if cam is None:
            raise SettingsError("no camera: pass one or load settings with Camera.* entries")
        self._blas_limit = single_threaded_blas()  # restored by close()
        self.settings = settings
        self.camera = cam
        self.pyramid = Pyramid.from_settings(settings)
        self.front = FrontEnd(settings, cam)
        topt = tracker_options or TrackerOptions()
        mopt = mapping_options or LocalMappingOptions(
            triangulate=topt.triangulate, triangulation_neighbours=topt.triangulation_neighbours
        )
        if not local_ba and mopt.local_ba:
            mopt = dataclasses.replace(mopt, local_ba=False)
        #: The seed of a deterministic run (None: concurrent, timing-dependent).
        self.seed: int | None = None
        if settings.deterministic:
            self.seed = deterministic_seed(seed)
            mopt = dataclasses.replace(mopt, threaded=False)  # no thread, no BA process
        # shared by the mapper (local BA), loop closing (large pose graphs) and tracking
        worker = BAWorker(mopt.threaded and mopt.ba_process)
        map_corrected = threading.Event()  # set by loop closing, read by tracking
        self.loop_closer: LoopCloser | None = None
        if settings.loop_closing:
            try:
                self.loop_closer = _make_loop_closer(
                    cam, map_corrected.set, worker.run, self.seed
                )
            except BackendUnavailableError:
                self._blas_limit.restore_original_limits()  # no system: no BLAS limit left
                raise
        locking: list[LockingKeyframeHook] = [] if self.loop_closer is None else [self.loop_closer]
        db = _place_database(self.loop_closer) if mopt.place_index else None
        self.mapper = LocalMapper(
            cam,
            self.pyramid,
            settings.depth_threshold(cam),
            list(hooks or []),
            mopt,
            database=db,
            locking_hooks=locking,
            worker=worker,
        )
        self.tracker = Tracker(
            settings, cam, self.pyramid, None, topt, mapper=self.mapper, map_corrected=map_corrected
        )
        self.map_merger = _attach_map_merger(self.loop_closer, self.tracker, self.seed)
        # an unclosed Slam must not leave the mapper thread or its BA worker process behind
        weakref.finalize(self, self.mapper.shutdown)
        self._stamps: list[float] = []
        self._online: list[F64] = []
        self._refs: list[KeyFrame] = []
        self._rel: list[F64] = []  # T_c_ref of each tracked frame
        self.keyframes_all: list[KeyFrame] = []
        self.timings = _timings(self.mapper, self.tracker)
        self.skipped_frames = 0
        self.skipped_indices: list[int] = []  # frame.index of each frame skipped above
        self.frames_seen = 0
        self._last_stamp = -np.inf
        self.last_frame: Frame | None = None
        self.first_pose_index: int | None = None  # frame.index of the first published pose
        self.keyframes_loaded = 0  # live keyframes read by load_map
        self.loaded_map_ids: tuple[int, ...] = ()  # maps read by load_map

    # ----------------------------------------------------------------- tracking
    def track(self, frame: StereoFrame) -> Pose | None:
        """Track one stereo frame; the online pose ``T_wc`` or None when lost/not started."""
        t0 = time.perf_counter()
        if self.localization_only and self.tracker.state is TrackState.NOT_INITIALIZED:
            raise SettingsError(
                "localization-only: no map to localise in; load one first "
                "(Slam.load_map, --load-map FILE)"
            )
        self.frames_seen += 1
        if not np.isfinite(frame.timestamp) or frame.timestamp <= self._last_stamp:
            log.warning(
                "frame %d: timestamp %.6f not after %.6f; skipped",
                frame.index,
                frame.timestamp,
                self._last_stamp,
            )
            self.skipped_frames += 1
            self.skipped_indices.append(int(frame.index))
            return None
        if (frame.left.shape[1], frame.left.shape[0]) != (self.camera.width, self.camera.height):
            log.debug("frame %d: image size differs from the camera's", frame.index)
        self._last_stamp = float(frame.timestamp)
        f, stage = self.front.process(frame)
        t1 = time.perf_counter()
        res = self.tracker.track(f)
        t2 = time.perf_counter()
        self.last_frame = f
        self.timings["extract"].append(stage["extract"])
        self.timings["stereo"].append(stage["stereo"])
        self.timings["track"].append((t2 - t1) * 1e3 - res.map_ms)
        if res.keyframe:
            self.timings["map"].append(res.map_ms)
            if res.ref_kf is not None:
                self.keyframes_all.append(res.ref_kf)
        self.timings["total"].append((t2 - t0) * 1e3)
        if res.state is not TrackState.OK or res.T_cw is None:
            return None
        if self.first_pose_index is None:
            self.first_pose_index = int(frame.index)
        T_cw = res.T_cw
        self._stamps.append(f.timestamp)
        self._online.append(invert(T_cw))
        ref = res.ref_kf
        assert ref is not None and res.T_c_ref is not None
        self._refs.append(ref)
        # relative to the reference as tracked (under the map lock); a keyframe is its own
        self._rel.append(res.T_c_ref)
        return Pose(f.timestamp, invert(T_cw), keyframe=res.keyframe, relocalized=res.relocalized)

    def flush(self) -> None:
        """Wait until local mapping has processed every keyframe."""
        self.mapper.flush()

    def close(self, global_ba_wait: float = 0.0) -> None:
        """Finish local mapping, let the loop closer merge a finished (or, waiting up to
        ``global_ba_wait`` s, a running) global BA, and release worker threads/processes."""
        self.mapper.close()
        if self.loop_closer is not None:
            with self.tracker.lock:
                self.loop_closer.close(self.map, global_ba_wait)
        self.front.close()
        self._blas_limit.restore_original_limits()

    # ----------------------------------------------------------------- map files
    @property
    def localization_only(self) -> bool:
        """ORB-SLAM3's localisation mode: track in the map, add no keyframes or points."""
        return self.tracker.options.localization_only

    @localization_only.setter
    def localization_only(self, on: bool) -> None:
        self.tracker.options = dataclasses.replace(self.tracker.options, localization_only=on)

    def _vocabulary(self) -> Vocabulary | None:
        """The vocabulary bags of words are stored in (the place index's, else loop closing's)."""
        db = self.mapper.database
        if db is not None:
            return db.vocab
        return None if self.loop_closer is None else self.loop_closer.vocab

    def map_settings_hash(self) -> str:
        """The settings hash a map file records: every setting's value, not the camera (checked
        on its own) and not the scheduling mode."""
        return settings_hash(dataclasses.replace(self.settings, camera=None))

    def save_map(
        self, path: str | os.PathLike[str], extra: dict[str, Any] | None = None
    ) -> int:
        """Write every map with keyframes (the Atlas) to one map file once local mapping has
        processed every keyframe; ``extra`` is stored as free JSON. Returns the file size."""
        from vslam.slam.backend.map_io import MapFileError, MapMeta, save_map

        self.flush()
        with self.tracker.lock:
            maps = [m for m in self.tracker.maps if m.n_keyframes > 0]
            if not maps:
                raise MapFileError(f"{path}: maps: a map with keyframes to save, none was built")
            active = self.map.map_id if self.map.n_keyframes else maps[-1].map_id
            notes = {"next_kf_id": self.tracker.next_kf_id,
                     "settings": dataclasses.replace(self.settings, camera=None).to_dict(),
                     **(extra or {})}
            db = self.mapper.database
            meta = MapMeta.of(self.camera, dataclasses.replace(self.settings, camera=None), db,
                              active, notes)
            vocab = self._vocabulary() if meta.vocabulary is not None else None
            return save_map(path, maps, meta, vocabulary=vocab)

    def load_map(self, path: str | os.PathLike[str]) -> MapMeta:
        """Start from the Atlas of a map file (before the first frame): its active map becomes
        the tracker's, keyframes are indexed for relocalisation and loop closing, and
        tracking starts lost, relocalising into it. A map file for another camera, settings
        or vocabulary is refused (:class:`~vslam.slam.backend.map_io.MapFileError`)."""
        from vslam.slam.backend.map_io import index_keyframes, load_map

        t = self.tracker
        if self.frames_seen or t.map.n_keyframes or len(t.maps) > 1:
            raise SettingsError(f"{path}: a map file is loaded before the first frame")
        maps, meta = load_map(path, expect_camera=self.camera, vocabulary=self._vocabulary(),
                              lock=t.lock)
        _check_map_settings(path, meta, self.map_settings_hash(), self.settings)
        order = list(meta.place_order) or sorted(k for m in maps for k in m.keyframes)
        with t.lock:
            t.maps = maps
            t.map = next(m for m in maps if m.map_id == meta.active_map)
            ids = [k for m in maps for k in m.keyframes]
            t.next_kf_id = max(max(ids) + 1, int(meta.extra.get("next_kf_id", 0)))
            t.state = TrackState.LOST
            if self.mapper.database is not None:
                index_keyframes(self.mapper.database, maps, order)
            if self.loop_closer is not None:
                by_id = {k: kf for m in maps for k, kf in m.keyframes.items()}
                for k in order:
                    if k in by_id:
                        self.loop_closer.index.add(k, self.loop_closer.vocab.keyframe_bow(by_id[k]))
        self.keyframes_loaded = len(ids)
        self.loaded_map_ids = tuple(m.map_id for m in maps)
        log.info("%s: %d maps, %d keyframes loaded; active map %d", path, len(maps), len(ids),
                 meta.active_map)
        return meta

    # ----------------------------------------------------------------- accessors
    @property
    def mode(self) -> str:
        """``"deterministic"`` (fixed-point scheduling, seeded) or ``"concurrent"``."""
        return "deterministic" if self.settings.deterministic else "concurrent"

    @property
    def map(self) -> Map:
        """The active map."""
        return self.tracker.map

    @property
    def n_keyframes(self) -> int:
        """Live keyframes over all maps (culled ones not counted)."""
        return sum(not k.bad for k in self.keyframes_all)

    @property
    def n_keyframes_created(self) -> int:
        """Keyframes ever inserted (live + culled)."""
        return len(self.keyframes_all)

    @property
    def n_map_points(self) -> int:
        """Live points over all maps."""
        return sum(m.n_points for m in self.tracker.maps)

    def online_trajectory(self, name: str = "frames") -> Trajectory:
        """Every tracked frame's pose as it was published."""
        if not self._stamps:
            return Trajectory.empty(name)
        return Trajectory.from_matrices(np.array(self._stamps), np.stack(self._online), name)

    def keyframe_trajectory(self, name: str = "keyframes") -> Trajectory:
        """Live (not culled) keyframe poses after the last optimisation, in time order."""
        self.flush()
        kfs = sorted((k for k in self.keyframes_all if not k.bad), key=lambda k: k.timestamp)
        if not kfs:
            return Trajectory.empty(name)
        mats = invert(np.stack([k.T_cw for k in kfs]))
        return Trajectory.from_matrices(np.array([k.timestamp for k in kfs]), mats, name)

    def final_trajectory(self, name: str = "frames_final") -> Trajectory:
        """Every tracked frame re-derived from its reference keyframe's final pose."""
        if not self._stamps:
            return Trajectory.empty(name)
        self.flush()
        ref_cw = np.stack([k.final_T_cw() for k in self._refs])
        T_cw = np.einsum("nij,njk->nik", np.stack(self._rel), ref_cw)
        return Trajectory.from_matrices(np.array(self._stamps), invert(T_cw), name)

    @property
    def loops_closed(self) -> int:
        """Loops closed (0 when loop closing is off)."""
        return 0 if self.loop_closer is None else self.loop_closer.loops_closed

    @property
    def lost_frames(self) -> int:
        """Frames on which no pose was published after the map was started."""
        return self.tracker.lost_frames

    @property
    def relocalizations(self) -> int:
        """Successful relocalisations."""
        return self.tracker.relocalizations

    @property
    def n_maps(self) -> int:
        """Maps kept at this point (maps started minus maps merged into another)."""
        return len(self.tracker.maps)

    @property
    def maps_created(self) -> int:
        """Maps started (the first + one per reset after failed relocalisation)."""
        return 1 + self.tracker.new_maps

    @property
    def maps_merged(self) -> int:
        """Maps merged into another (Atlas map merging)."""
        return self.tracker.maps_merged


def _check_map_settings(
    path: str | os.PathLike[str], meta: MapMeta, expected: str, settings: Settings
) -> None:
    """Refuse a map built with other settings, naming the settings that differ (when the map
    file lists them in ``extra["settings"]``)."""
    if meta.settings_hash == expected:
        return
    from vslam.slam.backend.map_io import MapFileError

    theirs = meta.extra.get("settings")
    ours = canonical_values(dataclasses.replace(settings, camera=None))
    diff = "; the map file does not list its settings"
    if isinstance(theirs, dict):
        keys = sorted(k for k in set(theirs) | set(ours) if k != "camera"
                      and theirs.get(k) != ours.get(k))
        if keys:
            more = f" and {len(keys) - 4} more" if len(keys) > 4 else ""
            diff = "; they differ in " + ", ".join(
                f"{k} (map {theirs.get(k)!r}, this run {ours.get(k)!r})"
                for k in keys[:4]) + more
        else:
            diff = ("; the settings the map file lists equal this run's, so its hash was "
                    "computed otherwise (another version of the workbench?)")
    raise MapFileError(
        f"{path}: settings_hash: expected the settings the map was built with "
        f"({meta.settings_hash}), this run's are {expected}{diff}"
    )
