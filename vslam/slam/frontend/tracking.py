"""Stereo tracking as ORB-SLAM does it: motion model, reference keyframe, local map, keyframes.

The state machine, holding the map lock for one frame: constant-velocity prediction (else
descriptor matches to the last frame / reference keyframe), pose optimisation, the local map
(:mod:`.motion_model`, :mod:`.local_map`), ORB-SLAM's stereo keyframe rules
(:mod:`.keyframe_decision`; the rest of local mapping is the back-end's ``LocalMapper``),
relocalisation when lost (:mod:`.relocalization`; a new map when it keeps failing), and a
frozen camera or blank frames held, then re-tracked without a prediction (:mod:`.freeze`).
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time

import numpy as np

from vslam.arrays import F64, I64
from vslam.camera import StereoCamera
from vslam.slam import constants as orb
from vslam.slam.backend.keyframe_db import KeyframeDatabase
from vslam.slam.backend.local_mapping import KeyframeHook, LocalMapper, LocalMappingOptions
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.constants import MIN_INIT_FEATURES, MIN_TRACK_FEATURES
from vslam.slam.frontend.frame import Frame, Pyramid
from vslam.slam.frontend.freeze import FreezeState
from vslam.slam.frontend.keyframe_decision import (
    KeyframeTiming,
    add_keyframe_points,
    create_stereo_points,
    keyframe_wanted,
)
from vslam.slam.frontend.local_map import keyframe_points, local_keyframes, search_local_points
from vslam.slam.frontend.motion_model import (
    add_visual_odometry_points,
    drop_dead_points,
    match_by_motion,
    match_last_frame,
    match_reference_keyframe,
)
from vslam.slam.frontend.pose_opt import optimize_frame_pose
from vslam.slam.frontend.relocalization import pnp_hypothesis, relocalization_candidates
from vslam.slam.frontend.track_types import TrackerOptions, TrackResult, TrackState
from vslam.slam.geometry import invert, orthonormalize
from vslam.slam.settings import Settings

__all__ = ["TrackResult", "TrackState", "Tracker", "TrackerOptions"]

log = logging.getLogger(__name__)


#: Local mapping run inside tracking: triangulation and the hooks, no BA, no culling.
INLINE_MAPPING = LocalMappingOptions(
    threaded=False, local_ba=False, fuse=False, cull_keyframes=False, place_index=False
)


class Tracker:
    """Stateful stereo tracker over one active :class:`Map` (a new one after a reset)."""

    def __init__(
        self,
        settings: Settings,
        camera: StereoCamera,
        pyramid: Pyramid,
        hooks: list[KeyframeHook] | None = None,
        options: TrackerOptions | None = None,
        mapper: LocalMapper | None = None,
        map_corrected: threading.Event | None = None,
    ) -> None:
        """Without ``mapper`` an inline one runs ``hooks`` (no BA, no culling of keyframes);
        with one, ``hooks`` must be empty (the mapper calls its own). ``map_corrected`` is
        set by the back-end after it moved keyframes and points (loop closing's
        ``on_correction``; :meth:`notify_map_corrected` sets it too)."""
        self.settings = settings
        self.camera = camera
        self.pyramid = pyramid
        self.th_depth = settings.depth_threshold(camera)
        self.options = options or TrackerOptions()
        if mapper is None:
            opt = dataclasses.replace(
                INLINE_MAPPING,
                triangulate=self.options.triangulate,
                triangulation_neighbours=self.options.triangulation_neighbours,
            )
            mapper = LocalMapper(camera, pyramid, self.th_depth, hooks, opt)
        elif hooks:
            raise ValueError("pass the hooks to the LocalMapper, not to the Tracker")
        self.mapper = mapper
        self.lock = mapper.lock
        self.max_frames = round(settings.fps) if settings.fps > 0 else orb.DEFAULT_MAX_FRAMES
        self.map = Map(pyramid, map_id=0, lock=self.lock)
        self.maps: list[Map] = [self.map]
        self.state = TrackState.NOT_INITIALIZED
        self.last_frame: Frame | None = None
        self.last_T_ref: F64 | None = None  # last frame's pose relative to its reference KF
        self.velocity: F64 | None = None
        self.ref_kf: KeyFrame | None = None
        self.last_kf_frame = -(10**9)
        self.last_reloc_frame = -(10**9)
        self.last_good_T_cw: F64 = np.eye(4)
        self.next_kf_id = 0
        self.n_frames = 0
        self.lost_in_row = 0
        self.lost_frames = 0
        self.relocalizations = 0
        self.new_maps = 0
        self.maps_merged = 0  # inactive maps merged into the active one (map merging)
        self.new_map_frames: list[int] = []
        self.n_inliers = 0
        self.n_matched_inliers = 0
        #: Fresh frames after a freeze re-tracked without a prediction.
        self.freeze_retracks = 0
        self._freeze = FreezeState()
        self._velocity_dt = 0.0  # seconds the velocity spans
        self._last_ref: KeyFrame | None = None
        self._map_corrected = map_corrected if map_corrected is not None else threading.Event()
        #: Per frame: ms waited for the map lock (local mapping's structural updates).
        self.lock_wait_ms: list[float] = []
        #: Per keyframe: ms waited for room in the mapper's queue (backpressure).
        self.backpressure_ms: list[float] = []
        #: Where relocalisation candidates came from: "place_index" or "brute_force".
        self.reloc_sources: list[str] = []

    @property
    def frozen_frames(self) -> int:
        """Frames whose stereo pair repeated the previous one (held, not tracked)."""
        return self._freeze.frozen_frames

    @property
    def hooks(self) -> list[KeyframeHook]:
        """The back-end hooks local mapping calls after each keyframe."""
        return self.mapper.hooks

    @property
    def database(self) -> KeyframeDatabase | None:
        """The place index used for relocalisation (None: brute-force candidates)."""
        return self.mapper.database

    def notify_map_corrected(self) -> None:
        """The back-end moved keyframes and points (a loop closure) inside a keyframe hook:
        the frame being made a keyframe (inline mapping), or the last frame (threaded), takes
        the corrected pose and point positions."""
        self._map_corrected.set()

    # ================================================================ public entry
    def track(self, frame: Frame) -> TrackResult:
        """Track one frame under the map lock; updates map and state."""
        t0 = time.perf_counter()
        with self.lock:
            self.lock_wait_ms.append((time.perf_counter() - t0) * 1e3)
            if self._map_corrected.is_set():
                self._refresh_after_correction()
            res = self._track(frame)
        if res.keyframe:
            self.backpressure_ms.append(self.mapper.wait_for_room())
        return res

    def _refresh_after_correction(self) -> None:
        """A loop correction happened in the mapper thread: the last frame's matched points
        take their corrected positions (its pose follows its reference keyframe already)."""
        self._map_corrected.clear()
        last = self.last_frame
        if last is None:
            return
        live = drop_dead_points(self.map, last)
        last.point_xyz[live] = self.map.pos[last.point_ids[live]]

    def _track(self, frame: Frame) -> TrackResult:
        self.n_frames += 1
        fid = self.n_frames
        if frame.frozen:
            return self._hold(frame)
        if self.state is TrackState.OK and frame.n < MIN_TRACK_FEATURES:
            return self._hold_blank(frame)
        self._freeze.live(frame.index)
        if self.state is TrackState.NOT_INITIALIZED:
            return self._initialize(frame, fid)
        if self.state is TrackState.OK and self._freeze.take_retrack():
            if frame.n >= MIN_TRACK_FEATURES and self._retrack(frame, fid):
                self.freeze_retracks += 1
                log.info("frame %d: re-tracked after the hold", frame.index)
                return self._after_success(frame, fid, relocalized=True, gap=self._freeze.blank)
            if self._freeze.blank and not self.options.localization_only:
                # a new map on this frame (merged back at a known place), not 30 lost ones
                self._start_new_map("not re-tracked after the blank frames")
                return self._initialize(frame, fid)
            # the same candidates just failed: lost, relocalisation retried from the next frame
            log.warning("frame %d: not re-tracked after the freeze: lost", frame.index)
            self.state = TrackState.LOST
            self.velocity = None
            return self._lost("not re-tracked after the freeze")
        if self.state is TrackState.OK:
            ok = frame.n >= MIN_TRACK_FEATURES and self._track_frame(frame, fid)
            if ok:
                return self._after_success(frame, fid, relocalized=False)
            log.info("frame %d: tracking lost", frame.index)
            self.state = TrackState.LOST
            self.velocity = None
        # LOST: try to relocalise this very frame
        if frame.n >= MIN_TRACK_FEATURES and self._relocalize(frame, fid):
            self.relocalizations += 1
            self.last_reloc_frame = fid
            self.state = TrackState.OK
            log.info("frame %d: relocalised", frame.index)
            return self._after_success(frame, fid, relocalized=True)
        return self._lost("relocalisation failed")

    def _lost(self, why: str) -> TrackResult:
        """One more frame without a pose; a new map after ``max_lost_frames`` in a row."""
        self.lost_frames += 1
        self.lost_in_row += 1
        if self.lost_in_row >= self.settings.max_lost_frames and not self.options.localization_only:
            self._start_new_map(f"{why} on {self.lost_in_row} frames")
        return TrackResult(None, TrackState.LOST)

    def _hold_blank(self, frame: Frame) -> TrackResult:
        """A pair with too few features while tracking (darkness, a lens cap): no pose, held
        like a frozen camera so the next pair with features is re-tracked (:meth:`_retrack`),
        not only relocalised; a blackout longer than ``max_lost_frames`` starts a new map."""
        self._freeze.hold(frame.index, True, self.velocity, blank=True)
        self.velocity = None
        frame.T_cw = None
        return self._lost("no features")

    # ================================================================ frozen camera
    def _hold(self, frame: Frame) -> TrackResult:
        """A frozen-camera frame: publish nothing and keep the state as it was. The camera may
        move while its images repeat: the velocity is dropped (the held time breaks the
        constant-velocity assumption) and the next fresh frame is re-tracked."""
        tracking = self.state is TrackState.OK
        self._freeze.hold(frame.index, tracking, self.velocity)
        if tracking:
            self.velocity = None
        frame.T_cw = None
        return TrackResult(None, self.state, held=True)

    def _retrack(self, frame: Frame, fid: int) -> bool:
        """Re-tracking after a hold, at relocalisation's bar (>= 50 inliers): EPnP RANSAC on
        the reference keyframe, then the place-index candidates, refined on the local map; then,
        as a hypothesis to verify, the pre-hold velocity extrapolated over the held time."""
        if self._retrack_prior_free(frame, fid):
            return True
        return self._retrack_extrapolated(frame, fid)

    def _retrack_extrapolated(self, frame: Frame, fid: int) -> bool:
        """Constant velocity over the held time; accepted only on relocalisation's inliers."""
        last = self.last_frame
        if last is None or self.ref_kf is None:
            return False
        ext = self._freeze.extrapolated(self._velocity_dt, frame.timestamp - last.timestamp)
        if ext is None:
            return False
        if self.ref_kf.bad:
            self.ref_kf = self.ref_kf.resolve()[0]
        last.T_cw = self._last_frame_pose()
        self._update_last_frame(last)
        self.velocity, steps = ext
        self.last_reloc_frame = fid  # wide local-map window, >= 50 inliers to accept
        ok = self._track_motion_model(frame, last) and self._track_local_map(frame, fid)
        log.debug("frame %d: extrapolated over %.1f frames: %s (%d inliers)", frame.index,
                  steps, "accepted" if ok else "rejected", self.n_matched_inliers)
        self.velocity = None
        if not ok:
            frame.clear_matches()
            frame.T_cw = None
        return ok

    def _retrack_prior_free(self, frame: Frame, fid: int) -> bool:
        """EPnP RANSAC against the reference keyframe, then the place-index candidates."""
        mp = self.map
        tried: set[int] = set()
        if self.ref_kf is not None:
            ref = self.ref_kf.resolve()[0]
            if ref.id in mp.keyframes:
                tried.add(ref.id)
                if self._relocalize_kf(frame, ref, fid):
                    return True
        return self._relocalize_on(frame, self._reloc_candidates(frame), fid, tried) is not None

    # ================================================================ initialisation
    def _initialize(self, frame: Frame, fid: int) -> TrackResult:
        n_depth = int(frame.has_depth.sum())
        need = min(MIN_INIT_FEATURES, self.settings.n_features // 2)
        if frame.n <= need or n_depth < orb.MIN_INIT_DEPTH_POINTS:
            if self.maps and self.map.n_keyframes == 0 and self.n_frames > 1:
                self.lost_frames += 1
            return TrackResult(None, TrackState.NOT_INITIALIZED)
        frame.T_cw = self.last_good_T_cw.copy()
        kf = KeyFrame.from_frame(self._new_kf_id(), frame, self.map.map_id)
        self.map.add_keyframe(kf)
        ids = create_stereo_points(
            self.map, kf, frame, np.flatnonzero(frame.has_depth), self.camera
        )
        self.state = TrackState.OK
        self.ref_kf = kf
        self._last_ref = kf
        self.last_kf_frame = fid
        self.lost_in_row = 0
        self.last_frame = frame
        self.last_T_ref = np.eye(4)
        self.last_good_T_cw = frame.T_cw.copy()
        self.velocity = None
        self.mapper.insert(self.map, kf)
        log.info("map %d initialised with %d points", self.map.map_id, ids.size)
        return TrackResult(frame.T_cw.copy(), TrackState.OK, keyframe=True, n_inliers=ids.size,
                           ref_kf=kf, new_map=self.map.map_id > 0, T_c_ref=np.eye(4))

    def _new_kf_id(self) -> int:
        kid = self.next_kf_id
        self.next_kf_id += 1
        return kid

    def _start_new_map(self, why: str = "relocalisation failed") -> None:
        """Keep the active map in the Atlas and start a new one from the last good pose."""
        self.new_maps += 1
        self.new_map_frames.append(self.n_frames)
        new_id = max(m.map_id for m in self.maps) + 1  # unique after a loaded Atlas too
        log.warning("%s: starting map %d", why, new_id)
        self._freeze.cancel()
        self.map = Map(self.pyramid, map_id=new_id, lock=self.lock)
        self.maps.append(self.map)
        self.state = TrackState.NOT_INITIALIZED
        self.last_frame = None
        self.ref_kf = None
        self.velocity = None
        self.lost_in_row = 0

    def map_merged(self, old: Map, S: F64) -> None:
        """Map merging (under the map lock): the active map absorbed ``old`` and moved into its
        frame (``p_old = S p``); the last poses follow, the last frame's points refresh."""
        self.maps.remove(old)
        self.maps_merged += 1
        S_inv = invert(S)
        self.last_good_T_cw = orthonormalize(self.last_good_T_cw @ S_inv)
        if self.last_frame is not None and self.last_frame.T_cw is not None:
            self.last_frame.T_cw = orthonormalize(self.last_frame.T_cw @ S_inv)
        self._map_corrected.set()

    # ================================================================ per-frame tracking
    def _last_frame_pose(self) -> F64:
        """Last frame's pose re-derived from its reference keyframe (picks up BA updates)."""
        assert self.last_frame is not None and self.ref_kf is not None
        if self.last_T_ref is None:
            return self.last_frame.T_cw  # type: ignore[return-value]
        return orthonormalize(self.last_T_ref @ self.last_ref_kf_pose())

    def last_ref_kf_pose(self) -> F64:
        """T_cw of the reference keyframe of the last frame (via its parent when culled)."""
        assert self._last_ref is not None
        return self._last_ref.final_T_cw()

    def _track_frame(self, frame: Frame, fid: int) -> bool:
        last = self.last_frame
        if last is None or self.ref_kf is None:
            return False
        if self.ref_kf.bad:  # culled by local mapping: its live ancestor
            self.ref_kf = self.ref_kf.resolve()[0]
        last.T_cw = self._last_frame_pose()
        self._update_last_frame(last)
        ok = False
        settled = fid >= self.last_reloc_frame + orb.RELOC_WIDE_SEARCH_FRAMES
        if self.velocity is not None and settled:
            ok = self._track_motion_model(frame, last)
        if not ok:
            ok = self._track_last_frame_descriptors(frame, last)
        if not ok:
            ok = self._track_reference_kf(frame, last)
        if not ok:
            return False
        return self._track_local_map(frame, fid)

    def _update_last_frame(self, last: Frame) -> None:
        """The last frame's dead matches dropped, its free stereo features as VO points."""
        add_visual_odometry_points(self.map, self.camera, last)

    def _pose_from_matches(self, frame: Frame, T_init: F64) -> int:
        """Optimise ``frame.T_cw`` from its current matches; mark outliers; #map inliers."""
        # far stereo matches (depth > ThDepth·b) enter as monocular ones (option far_as_mono)
        mono_beyond = self.th_depth if self.options.far_as_mono else None
        n_map, n_all = optimize_frame_pose(frame, T_init, self.camera, self.pyramid, mono_beyond)
        if n_all is not None:
            self.n_matched_inliers = n_all
        return n_map

    def _accept(self, frame: Frame, T_init: F64, *, map_only: bool) -> bool:
        """Optimise from the matches just made and drop the outliers; accepted at >= 10
        inliers (map points only, or with the visual-odometry points)."""
        n_map = self._pose_from_matches(frame, T_init)
        frame.drop_outliers()
        return (n_map if map_only else self.n_matched_inliers) >= orb.MIN_POSE_INLIERS

    def _track_motion_model(self, frame: Frame, last: Frame) -> bool:
        """Predict with constant velocity; search the last frame's points by projection."""
        assert self.velocity is not None and last.T_cw is not None
        T_pred = orthonormalize(self.velocity @ last.T_cw)
        found = match_by_motion(
            self.camera, self.pyramid, self.map, frame, last, T_pred, self.options
        )
        return found and self._accept(frame, T_pred, map_only=False)

    def _track_last_frame_descriptors(self, frame: Frame, last: Frame) -> bool:
        """Prediction-free fallback: ratio-test descriptor matches to the last frame's points,
        optimised from the last pose (stereo makes the zero-motion start unproblematic)."""
        assert last.T_cw is not None
        found = match_last_frame(self.map, frame, last, self.options)
        return found and self._accept(frame, last.T_cw, map_only=False)

    def _track_reference_kf(self, frame: Frame, last: Frame) -> bool:
        """Match descriptors against the reference keyframe, start from the last pose."""
        assert self.ref_kf is not None and last.T_cw is not None
        found = match_reference_keyframe(self.map, frame, self.ref_kf)
        return found and self._accept(frame, last.T_cw, map_only=True)

    # ---------------------------------------------------------------- local map
    def _track_local_map(self, frame: Frame, fid: int) -> bool:
        """Search the local map's points, optimise again; ORB-SLAM's inlier bars decide."""
        mp = self.map
        local, ref = local_keyframes(mp, frame)
        if ref is not None:
            self.ref_kf = ref
        pts = keyframe_points(mp, local) if local else np.zeros(0, np.int64)
        matched_pts = frame.point_ids[frame.point_ids >= 0]
        mp.increase_visible(matched_pts[mp.alive[matched_pts]])
        cand = pts[~np.isin(pts, matched_pts)]
        assert frame.T_cw is not None
        if cand.size:
            self._search_local_points(frame, cand, fid)
        n_map = self._pose_from_matches(frame, frame.T_cw)
        inl = frame.map_inliers()
        found = frame.point_ids[inl]
        mp.increase_found(found[mp.alive[found]])
        frame.drop_outliers()
        self.n_inliers = n_map
        n_all = self.n_matched_inliers
        recently_reloc = fid < self.last_reloc_frame + self.max_frames
        if n_map < orb.MIN_POSE_INLIERS:
            return False
        if recently_reloc and n_all < orb.RELOC_MIN_INLIERS:
            return False
        return n_all >= orb.TRACK_LOCAL_MIN_INLIERS

    def _search_local_points(self, frame: Frame, cand: I64, fid: int) -> None:
        """Project map points ``cand`` into the frame; the wide radius just after relocalising."""
        wide = fid < self.last_reloc_frame + orb.RELOC_WIDE_SEARCH_FRAMES
        search_local_points(self.map, self.camera, self.pyramid, frame, cand, wide)

    # ---------------------------------------------------------------- after success
    def _after_success(
        self, frame: Frame, fid: int, *, relocalized: bool, gap: bool = False
    ) -> TrackResult:
        assert frame.T_cw is not None
        if self.last_frame is not None and self.last_frame.T_cw is not None and not relocalized:
            self.velocity = orthonormalize(frame.T_cw @ invert(self.last_frame.T_cw))
            self._velocity_dt = frame.timestamp - self.last_frame.timestamp
        else:
            self.velocity = None
        self.lost_in_row = 0
        is_kf = False
        map_ms = 0.0
        if not self.options.localization_only and self._need_keyframe(frame, fid, gap):
            t0 = time.perf_counter()
            self._create_keyframe(frame, fid)
            map_ms = (time.perf_counter() - t0) * 1e3
            is_kf = True
        assert self.ref_kf is not None
        if self.ref_kf.bad:
            self.ref_kf = self.ref_kf.resolve()[0]
        self._last_ref = self.ref_kf
        if is_kf:
            self.last_T_ref = np.eye(4)  # the new keyframe, possibly moved by local BA
        else:
            self.last_T_ref = orthonormalize(frame.T_cw @ invert(self.ref_kf.T_cw))
        self.last_frame = frame
        self.last_good_T_cw = frame.T_cw.copy()
        return TrackResult(
            frame.T_cw.copy(),
            TrackState.OK,
            keyframe=is_kf,
            relocalized=relocalized,
            n_inliers=self.n_inliers,
            ref_kf=self.ref_kf,
            map_ms=map_ms,
            T_c_ref=self.last_T_ref.copy(),
        )

    def _need_keyframe(self, frame: Frame, fid: int, gap: bool = False) -> bool:
        """ORB-SLAM's stereo keyframe rule with an idle local mapper; no relocalisation lockout
        after blank frames (``gap``: the camera moved unseen; anchor what follows here)."""
        lockout = 0 if gap else self.options.reloc_keyframe_lockout
        if fid < self.last_reloc_frame + lockout and self.map.n_keyframes > self.max_frames:
            return False
        assert self.ref_kf is not None
        idle = self.mapper.idle
        backpressure = self.mapper.options.backpressure
        timing = KeyframeTiming(fid >= self.last_kf_frame + self.max_frames, idle, backpressure)
        if not keyframe_wanted(
            self.map, self.ref_kf, frame, self.th_depth, self.n_matched_inliers, timing
        ):
            return False
        if idle:
            return True
        # busy mapper (ORB-SLAM, stereo): interrupt its BA, insert unless the queue is full
        # (with backpressure the queue has room: tracking waited for it after the last one)
        self.mapper.interrupt_ba()
        return backpressure or self.mapper.queue_len < self.mapper.options.max_queue

    def _create_keyframe(self, frame: Frame, fid: int) -> None:
        """New keyframe: observations of tracked points and new close stereo points, then
        local mapping (queued, or inline with the hooks)."""
        mp = self.map
        kf = KeyFrame.from_frame(self._new_kf_id(), frame, mp.map_id)
        mp.add_keyframe(kf)
        add_keyframe_points(mp, kf, frame, self.camera, self.th_depth, self.options.min_new_points)
        self.mapper.insert(mp, kf)
        if self._map_corrected.is_set() and self.mapper.options.threaded is False:
            self._map_corrected.clear()
            frame.T_cw = kf.T_cw.copy()
            live = drop_dead_points(mp, frame)
            frame.point_xyz[live] = mp.pos[frame.point_ids[live]]
        self.ref_kf = kf
        self.last_kf_frame = fid

    # ---------------------------------------------------------------- relocalisation
    def _relocalize(self, frame: Frame, fid: int) -> bool:
        """Descriptor votes pick candidate keyframes; EPnP RANSAC then refinement."""
        if self.map.n_keyframes == 0:
            return False
        kf = self._relocalize_on(frame, self._reloc_candidates(frame), fid)
        if kf is not None:
            self.ref_kf = kf
        return kf is not None

    def _relocalize_on(
        self, frame: Frame, kids: list[int], fid: int, skip: set[int] | None = None
    ) -> KeyFrame | None:
        """The first keyframe of ``kids`` (not in ``skip``) the frame relocalises on; None
        leaves the frame unmatched and without a pose."""
        for kid in kids:
            if skip is not None and kid in skip:
                continue
            kf = self.map.keyframes[kid]
            if self._relocalize_kf(frame, kf, fid):
                return kf
        frame.clear_matches()
        frame.T_cw = None
        return None

    def _reloc_candidates(self, frame: Frame) -> list[int]:
        """Candidate keyframes for relocalisation (the place index's, else brute force)."""
        cands, source = relocalization_candidates(self.map, self.database, frame)
        self.reloc_sources.append(source)
        return cands

    def _relocalize_kf(self, frame: Frame, kf: KeyFrame, fid: int) -> bool:
        """EPnP RANSAC on ``kf``, refined; widened on its neighbourhood below 50 inliers."""
        mp = self.map
        frame.clear_matches()
        hyp = pnp_hypothesis(mp, self.camera, frame, kf)
        if hyp is None:
            return False
        frame.point_ids[hyp.feat] = hyp.point_ids
        frame.point_xyz[hyp.feat] = hyp.point_xyz
        n_map = self._pose_from_matches(frame, hyp.T_cw)
        frame.drop_outliers()
        log.debug(
            "relocalisation on keyframe %d: %d matches, %d PnP inliers, %d after refinement",
            kf.id,
            hyp.n_matches,
            hyp.feat.size,
            n_map,
        )
        if n_map < orb.MIN_POSE_INLIERS:
            return False
        if n_map < orb.RELOC_MIN_INLIERS and not self._widen_relocalization(frame, kf, fid):
            return False
        self.last_frame = None
        self.last_reloc_frame = fid
        return self._track_local_map(frame, fid)

    def _widen_relocalization(self, frame: Frame, kf: KeyFrame, fid: int) -> bool:
        """Projection search of ``kf``'s covisible neighbourhood; True at >= 50 inliers."""
        mp = self.map
        local = [kf.id, *mp.covisible(kf.id, orb.COVISIBLE_NEIGHBOURS)]
        pts = keyframe_points(mp, local)
        pts = pts[~np.isin(pts, frame.point_ids)]
        self.last_reloc_frame = fid  # widen the search radius (th = 5)
        if pts.size:
            self._search_local_points(frame, pts, fid)
        n_map = self._pose_from_matches(frame, frame.T_cw)  # type: ignore[arg-type]
        frame.drop_outliers()
        log.debug("relocalisation on keyframe %d: %d inliers after the wide search", kf.id, n_map)
        return n_map >= orb.RELOC_MIN_INLIERS
