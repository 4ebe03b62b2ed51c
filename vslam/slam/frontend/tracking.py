"""Stereo tracking as ORB-SLAM does it: motion model, reference keyframe, local map, keyframes.

Per frame: predict with a constant-velocity model and search the last frame's points by
projection (falling back to descriptor matching against the reference keyframe), optimise the
pose, then track the local map (covisible keyframes and their points) and optimise again.
Keyframes are inserted by ORB-SLAM's stereo rules (observations of the tracked points and new
close stereo points are added here); the rest of local mapping runs in
:class:`~vslam.slam.backend.local_mapping.LocalMapper` (a thread, or inline). Tracking holds the map
lock for one frame. When tracking is lost the frame is relocalised against candidate
keyframes from the place index (brute-force descriptor votes without a vocabulary), by
descriptor matches + EPnP RANSAC + refinement; when that keeps failing a new map is started
from the last good pose.

A frozen camera (a stereo pair repeating the previous one, ``Frame.frozen``) is held: no pose
is published for it, it feeds neither the motion model nor the keyframes, and the first fresh
pair after it is re-tracked without a prediction (EPnP RANSAC against the reference keyframe
and place-index candidates, then the local map with the wide relocalisation window); when that
fails the frame is lost rather than given a confident wrong pose.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from enum import Enum

import cv2
import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoCamera
from vslam.slam import constants as orb
from vslam.slam.backend.keyframe_db import KeyframeDatabase
from vslam.slam.backend.local_mapping import KeyframeHook, LocalMapper, LocalMappingOptions
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.constants import MIN_INIT_FEATURES, MIN_TRACK_FEATURES, TH_HIGH, TH_LOW
from vslam.slam.frontend.frame import Frame, Pyramid
from vslam.slam.frontend.matching import (
    knn_match,
    orientation_consistent,
    search_by_projection,
)
from vslam.slam.frontend.pose_opt import optimize_pose
from vslam.slam.geometry import invert, orthonormalize, se3_exp, se3_log, transform
from vslam.slam.settings import Settings

__all__ = ["TrackResult", "TrackState", "Tracker", "TrackerOptions"]

log = logging.getLogger(__name__)

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class TrackerOptions:
    """Implementation choices of the tracker (not ORB-SLAM3 settings); defaults are tuned.

    ``min_new_points``: a new keyframe gets at least this many closest stereo points (ORB-SLAM:
    100). ``triangulate``: create points from unmatched features with covisible keyframes.
    ``far_as_mono``: far stereo matches (depth > ThDepth·b) enter the pose optimisation as
    monocular observations. ``motion_model_ratio``: optional ratio test in the constant-velocity
    projection search (ORB-SLAM: none). ``reloc_keyframe_lockout``: frames after a
    relocalisation without new keyframes (ORB-SLAM: one second; inline mapping needs fewer).
    ``map_descriptors_for_last_frame``: match the last frame's map points by the map point's
    descriptor (ORB-SLAM) rather than the last observation's.
    """

    min_new_points: int = 100
    triangulate: bool = True
    far_as_mono: bool = True
    motion_model_ratio: float | None = None
    reloc_keyframe_lockout: int = 2
    map_descriptors_for_last_frame: bool = True
    triangulation_neighbours: int = 6


class TrackState(Enum):
    """Tracker state, as ORB-SLAM names them."""

    NOT_INITIALIZED = "not_initialized"
    OK = "ok"
    LOST = "lost"


@dataclass(frozen=True, slots=True)
class TrackResult:
    """Outcome of one frame: pose ``T_cw`` (None when lost) and what happened."""

    T_cw: F64 | None = field(repr=False)
    state: TrackState
    keyframe: bool = False
    relocalized: bool = False
    new_map: bool = False
    n_inliers: int = 0
    ref_kf: KeyFrame | None = field(default=None, repr=False)
    map_ms: float = 0.0
    #: The frame's pose relative to ``ref_kf`` when it was tracked (identity for a keyframe).
    T_c_ref: F64 | None = field(default=None, repr=False)
    #: A frozen-camera frame: not tracked, the pose held (no pose published for it).
    held: bool = False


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
        opt = options or TrackerOptions()
        self.options = opt
        self.min_new_points = opt.min_new_points
        self.triangulate = opt.triangulate
        self.far_as_mono = opt.far_as_mono
        self.mm_ratio = opt.motion_model_ratio
        self.reloc_kf_lockout = opt.reloc_keyframe_lockout
        self.map_desc_for_last = opt.map_descriptors_for_last_frame
        self.n_triangulation_neighbours = opt.triangulation_neighbours
        if mapper is None:
            mapper = LocalMapper(
                camera,
                pyramid,
                self.th_depth,
                hooks,
                LocalMappingOptions(
                    threaded=False,
                    local_ba=False,
                    triangulate=opt.triangulate,
                    triangulation_neighbours=opt.triangulation_neighbours,
                    fuse=False,
                    cull_keyframes=False,
                    place_index=False,
                ),
            )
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
        self.new_map_frames: list[int] = []
        self.n_inliers = 0
        self.n_matched_inliers = 0
        #: Frames whose stereo pair repeated the previous one (held, not tracked).
        self.frozen_frames = 0
        #: Fresh frames after a freeze re-tracked without a prediction.
        self.freeze_retracks = 0
        self._held_in_row = 0
        self._retrack_after_freeze = False
        self._held_velocity: F64 | None = None  # the velocity when the freeze began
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
        pid = last.point_ids
        m = pid >= 0
        m[m] = self.map.alive[pid[m]]
        pid[(pid >= 0) & ~m] = -1
        last.point_xyz[m] = self.map.pos[pid[m]]

    def _track(self, frame: Frame) -> TrackResult:
        self.n_frames += 1
        fid = self.n_frames
        if frame.frozen:
            return self._hold(frame)
        if self._held_in_row:
            log.info("frame %d: camera live again after %d frozen frames",
                     frame.index, self._held_in_row)
            self._held_in_row = 0
        if self.state is TrackState.NOT_INITIALIZED:
            return self._initialize(frame, fid)
        if self.state is TrackState.OK and self._retrack_after_freeze:
            self._retrack_after_freeze = False
            if frame.n >= MIN_TRACK_FEATURES and self._retrack(frame, fid):
                self.freeze_retracks += 1
                log.info("frame %d: re-tracked after the freeze", frame.index)
                return self._after_success(frame, fid, relocalized=True)
            # the same candidates just failed: lost, relocalisation retried from the next frame
            log.warning("frame %d: not re-tracked after the freeze: lost", frame.index)
            self.state = TrackState.LOST
            self.velocity = None
            self.lost_frames += 1
            self.lost_in_row += 1
            return TrackResult(None, TrackState.LOST)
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
        self.lost_frames += 1
        self.lost_in_row += 1
        if self.lost_in_row >= self.settings.max_lost_frames:
            self._start_new_map()
        return TrackResult(None, TrackState.LOST)

    # ================================================================ frozen camera
    def _hold(self, frame: Frame) -> TrackResult:
        """A frozen-camera frame: publish nothing and keep the state as it was.

        The camera may be moving while its images repeat, so the last pose is not this frame's
        pose; the velocity is dropped (the held time breaks the constant-velocity assumption)
        and the next fresh frame is re-tracked without a prediction.
        """
        if self._held_in_row == 0:
            log.warning(
                "frame %d: stereo pair repeats the previous one (frozen camera): holding",
                frame.index,
            )
        self._held_in_row += 1
        self.frozen_frames += 1
        if self.state is TrackState.OK:
            if not self._retrack_after_freeze:
                self._held_velocity = self.velocity
            self.velocity = None
            self._retrack_after_freeze = True
        frame.T_cw = None
        return TrackResult(None, self.state, held=True)

    def _retrack(self, frame: Frame, fid: int) -> bool:
        """Re-tracking after a freeze, held to relocalisation's bar (>= 50 inliers).

        First prediction-free: EPnP RANSAC against the reference keyframe, then the place-index
        candidates, refined on the local map. Then, as a hypothesis to verify and not a
        prediction to trust, the pre-freeze velocity extrapolated over the held time (the
        vehicle may have kept moving, or stopped) with the wide projection search.
        """
        if self._retrack_prior_free(frame, fid):
            return True
        return self._retrack_extrapolated(frame, fid)

    def _retrack_extrapolated(self, frame: Frame, fid: int) -> bool:
        """Constant velocity over the held time; accepted only on relocalisation's inliers."""
        last, vel, dt = self.last_frame, self._held_velocity, self._velocity_dt
        if last is None or vel is None or dt <= 0 or self.ref_kf is None:
            return False
        if self.ref_kf.bad:
            self.ref_kf = self.ref_kf.resolve()[0]
        steps = (frame.timestamp - last.timestamp) / dt
        if not np.isfinite(steps) or steps <= 0:
            return False
        last.T_cw = self._last_frame_pose()
        self._update_last_frame(last)
        self.velocity = orthonormalize(se3_exp(steps * se3_log(vel)))
        self.last_reloc_frame = fid  # wide local-map window, >= 50 inliers to accept
        ok = self._track_motion_model(frame, last) and self._track_local_map(frame, fid)
        log.debug("frame %d: extrapolated over %.1f frames: %s (%d inliers)",
                  frame.index, steps, "accepted" if ok else "rejected", self.n_matched_inliers)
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
        for kid in self._reloc_candidates(frame):
            if kid not in tried and self._relocalize_kf(frame, mp.keyframes[kid], fid):
                return True
        frame.clear_matches()
        frame.T_cw = None
        return False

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
        idx = np.flatnonzero(frame.has_depth)
        xyz_c = self.camera.backproject(frame.xy[idx], frame.depth[idx])
        xyz_w = transform(invert(frame.T_cw), xyz_c)
        ids = self.map.create_points(kf, idx, xyz_w)
        frame.point_ids[idx] = ids
        frame.point_xyz[idx] = xyz_w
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
        return TrackResult(
            frame.T_cw.copy(),
            TrackState.OK,
            keyframe=True,
            n_inliers=ids.size,
            ref_kf=kf,
            new_map=self.map.map_id > 0,
            T_c_ref=np.eye(4),
        )

    def _new_kf_id(self) -> int:
        kid = self.next_kf_id
        self.next_kf_id += 1
        return kid

    def _start_new_map(self) -> None:
        """Abandon the active map and start a new one from the last good pose."""
        self.new_maps += 1
        self.new_map_frames.append(self.n_frames)
        log.warning(
            "relocalisation failed %d times: starting map %d", self.lost_in_row, self.map.map_id + 1
        )
        self.map = Map(self.pyramid, map_id=self.map.map_id + 1, lock=self.lock)
        self.maps.append(self.map)
        self.state = TrackState.NOT_INITIALIZED
        self.last_frame = None
        self.ref_kf = None
        self.velocity = None
        self.lost_in_row = 0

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
        """Give the last frame's stereo features without map points temporary points.

        ORB-SLAM's visual-odometry points: backprojected from the last frame's own stereo at
        its (possibly BA-updated) pose; they help frame-to-frame tracking, never enter the map.
        """
        assert last.T_cw is not None
        last.point_ids[last.point_ids == -2] = -1
        alive = last.point_ids >= 0
        alive[alive] = self.map.alive[last.point_ids[alive]]
        last.point_ids[(last.point_ids >= 0) & ~alive] = -1
        tmp = np.flatnonzero((last.point_ids == -1) & last.has_depth)
        if tmp.size:
            xyz_c = self.camera.backproject(last.xy[tmp], last.depth[tmp])
            last.point_xyz[tmp] = transform(invert(last.T_cw), xyz_c)
            last.point_ids[tmp] = -2
        last.outlier[:] = False

    def _last_frame_desc(self, last: Frame, sel: I64) -> NDArray[np.uint8]:
        """Descriptors of the last frame's points: the map point's, or the feature's own."""
        desc = last.descriptors[sel].copy()
        if self.map_desc_for_last:
            pid = last.point_ids[sel]
            m = pid >= 0
            desc[m] = self.map.desc[pid[m]]
        return desc

    def _pose_from_matches(self, frame: Frame, T_init: F64) -> int:
        """Optimise ``frame.T_cw`` from its current matches; mark outliers; #map inliers."""
        m = np.flatnonzero(frame.matched())
        if m.size < 3:
            return 0
        ur = frame.u_right[m]
        if self.far_as_mono:
            # far stereo matches (depth > ThDepth·b) carry little depth information: mono
            ur = np.where(frame.depth[m] > self.th_depth, -1.0, ur)
        obs = np.column_stack([frame.xy[m], ur])
        info = self.pyramid.inv_level_sigma2[frame.octave[m]]
        res = optimize_pose(T_init, frame.point_xyz[m], obs, info, self.camera)
        frame.T_cw = res.T_cw
        frame.outlier[:] = False
        frame.outlier[m] = ~res.inliers
        self.n_matched_inliers = int(res.inliers.sum())
        return int((res.inliers & (frame.point_ids[m] >= 0)).sum())

    def _drop_outliers(self, frame: Frame) -> None:
        frame.point_ids[frame.outlier] = -1
        frame.outlier[:] = False

    def _track_motion_model(self, frame: Frame, last: Frame) -> bool:
        """Predict with constant velocity; search the last frame's points by projection."""
        assert self.velocity is not None and last.T_cw is not None
        T_pred = orthonormalize(self.velocity @ last.T_cw)
        frame.clear_matches()
        sel = np.flatnonzero(last.point_ids != -1)
        if sel.size == 0:
            return False
        n = 0
        for th in (orb.MOTION_MODEL_RADIUS, orb.MOTION_MODEL_RADIUS_WIDE):
            n = self._search_last_frame(frame, last, sel, T_pred, th)
            if n >= orb.MOTION_MODEL_MIN_MATCHES:
                break
        if n < orb.MOTION_MODEL_MIN_MATCHES:
            return False
        self._pose_from_matches(frame, T_pred)
        self._drop_outliers(frame)
        return self.n_matched_inliers >= orb.MIN_POSE_INLIERS

    def _track_last_frame_descriptors(self, frame: Frame, last: Frame) -> bool:
        """Prediction-free fallback: ratio-test descriptor matches to the last frame's points,
        optimised from the last pose (stereo makes the zero-motion start unproblematic)."""
        assert last.T_cw is not None
        frame.clear_matches()
        sel = np.flatnonzero(last.point_ids != -1)
        if sel.size < orb.MIN_DESCRIPTOR_MATCHES:
            return False
        qi, ti = knn_match(frame.descriptors, self._last_frame_desc(last, sel),
                           ratio=orb.REFERENCE_RATIO, th=TH_LOW)
        if qi.size:
            keep = orientation_consistent(frame.angle[qi], last.angle[sel[ti]])
            qi, ti = qi[keep], ti[keep]
        if qi.size < orb.MIN_DESCRIPTOR_MATCHES:
            return False
        src = sel[ti]
        frame.point_ids[qi] = last.point_ids[src]
        frame.point_xyz[qi] = last.point_xyz[src]
        self._pose_from_matches(frame, last.T_cw)
        self._drop_outliers(frame)
        return self.n_matched_inliers >= orb.MIN_POSE_INLIERS

    def _search_last_frame(
        self, frame: Frame, last: Frame, sel: I64, T_pred: F64, th: float
    ) -> int:
        frame.clear_matches()
        pw = last.point_xyz[sel]
        cam = self.camera
        proj, inb = cam.project_visible(transform(T_pred, pw))
        # forward/backward motion relative to the last frame decides the allowed octaves
        t_lc = (last.T_cw @ invert(T_pred))[:3, 3]
        forward = t_lc[2] > cam.baseline
        backward = -t_lc[2] > cam.baseline
        oc = last.octave[sel].astype(np.int64)
        if forward:
            lo, hi = oc, np.full_like(oc, orb.ANY_OCTAVE)
        elif backward:
            lo, hi = np.zeros_like(oc), oc
        else:
            lo, hi = oc - orb.OCTAVE_WINDOW, oc + orb.OCTAVE_WINDOW
        idx = np.flatnonzero(inb)
        radius = th * self.pyramid.scale_factors[oc[idx]]
        pi, fi, _ = search_by_projection(
            frame.xy,
            frame.octave,
            frame.descriptors,
            proj[idx, :2],
            radius,
            self._last_frame_desc(last, sel[idx]),
            lo[idx],
            hi[idx],
            feat_u_right=frame.u_right,
            u_right=proj[idx, 2],
            th=TH_HIGH,
            ratio=self.mm_ratio,
            ratio_any_level=True,
        )
        if pi.size:
            keep = orientation_consistent(frame.angle[fi], last.angle[sel[idx[pi]]])
            pi, fi = pi[keep], fi[keep]
        src = sel[idx[pi]]
        frame.point_ids[fi] = last.point_ids[src]
        frame.point_xyz[fi] = last.point_xyz[src]
        return int(fi.size)

    def _track_reference_kf(self, frame: Frame, last: Frame) -> bool:
        """Match descriptors against the reference keyframe, start from the last pose."""
        kf = self.ref_kf
        assert kf is not None and last.T_cw is not None
        frame.clear_matches()
        has = np.flatnonzero(kf.point_ids >= 0)
        has = has[self.map.alive[kf.point_ids[has]]]
        if has.size < orb.MIN_DESCRIPTOR_MATCHES:
            return False
        qi, ti = knn_match(frame.descriptors, kf.descriptors[has], ratio=orb.REFERENCE_RATIO,
                           th=TH_LOW)
        if qi.size:
            keep = orientation_consistent(frame.angle[qi], kf.angle[has[ti]])
            qi, ti = qi[keep], ti[keep]
        if qi.size < orb.MIN_DESCRIPTOR_MATCHES:
            return False
        pid = kf.point_ids[has[ti]]
        frame.point_ids[qi] = pid
        frame.point_xyz[qi] = self.map.pos[pid]
        n_map = self._pose_from_matches(frame, last.T_cw)
        self._drop_outliers(frame)
        return n_map >= orb.MIN_POSE_INLIERS

    # ---------------------------------------------------------------- local map
    def _local_keyframes(self, frame: Frame) -> tuple[list[int], KeyFrame | None]:
        """Keyframes observing the frame's points, plus their best neighbours (≤ 80)."""
        mp = self.map
        pids = frame.point_ids[frame.point_ids >= 0]
        pids = pids[mp.alive[pids]]
        if pids.size == 0:
            return [], None
        rows = mp.rows_with_points(pids)
        ks, cnt = np.unique(mp.obs_kf[rows], return_counts=True)
        order = np.argsort(-cnt, kind="stable")
        ks = [int(k) for k in ks[order] if int(k) in mp.keyframes]
        if not ks:
            return [], None
        ref = mp.keyframes[ks[0]]
        local = list(ks[: orb.MAX_LOCAL_KEYFRAMES])
        seen = set(local)
        for k in list(local):
            if len(local) >= orb.MAX_LOCAL_KEYFRAMES:
                break
            extra = [*mp.covisible(k, orb.COVISIBLE_NEIGHBOURS)]
            par = mp.parent.get(k)
            if par is not None:
                extra.append(par)
            for e in extra:
                if e not in seen and e in mp.keyframes:
                    seen.add(e)
                    local.append(e)
                    break
        return local, ref

    def _track_local_map(self, frame: Frame, fid: int) -> bool:
        mp = self.map
        local, ref = self._local_keyframes(frame)
        if ref is not None:
            self.ref_kf = ref
        if local:
            pts = np.unique(np.concatenate([mp.keyframes[k].point_ids for k in local]))
            pts = pts[pts >= 0]
            pts = pts[mp.alive[pts]]
        else:
            pts = np.zeros(0, np.int64)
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
        self._drop_outliers(frame)
        self.n_inliers = n_map
        n_all = self.n_matched_inliers
        recently_reloc = fid < self.last_reloc_frame + self.max_frames
        if n_map < orb.MIN_POSE_INLIERS:
            return False
        if recently_reloc and n_all < orb.RELOC_MIN_INLIERS:
            return False
        return n_all >= orb.TRACK_LOCAL_MIN_INLIERS

    def _search_local_points(self, frame: Frame, cand: I64, fid: int) -> None:
        mp = self.map
        cam = self.camera
        T = frame.T_cw
        assert T is not None
        pw = mp.pos[cand]
        proj, inb = cam.project_visible(transform(T, pw))
        centre = -T[:3, :3].T @ T[:3, 3]
        po = pw - centre
        dist = np.linalg.norm(po, axis=1)
        ok = (inb & (dist >= orb.MIN_DIST_FACTOR * mp.min_dist[cand])
              & (dist <= orb.MAX_DIST_FACTOR * mp.max_dist[cand]))
        view_cos = np.einsum("ij,ij->i", po, mp.normals(cand)) / np.maximum(dist, 1e-9)
        ok &= view_cos >= orb.MIN_VIEW_COS
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            return
        cand, proj, dist, view_cos = cand[idx], proj[idx], dist[idx], view_cos[idx]
        mp.increase_visible(cand)
        level = mp.predict_level(cand, dist)
        recent = fid < self.last_reloc_frame + orb.RELOC_WIDE_SEARCH_FRAMES
        th = orb.LOCAL_MAP_RADIUS_RELOC if recent else orb.LOCAL_MAP_RADIUS
        cone = np.where(view_cos > orb.VIEW_COS_NARROW, orb.RADIUS_NARROW, orb.RADIUS_WIDE)
        radius = th * cone * self.pyramid.scale_factors[level]
        free = frame.point_ids < 0
        pi, fi, _ = search_by_projection(
            frame.xy,
            frame.octave,
            frame.descriptors,
            proj[:, :2],
            radius,
            mp.desc[cand],
            level - 1,
            level,
            feat_free=free,
            feat_u_right=frame.u_right,
            u_right=proj[:, 2],
            th=TH_HIGH,
            ratio=orb.LOCAL_MAP_RATIO,
        )
        frame.point_ids[fi] = cand[pi]
        frame.point_xyz[fi] = mp.pos[cand[pi]]

    # ---------------------------------------------------------------- after success
    def _after_success(self, frame: Frame, fid: int, *, relocalized: bool) -> TrackResult:
        assert frame.T_cw is not None
        if self.last_frame is not None and self.last_frame.T_cw is not None and not relocalized:
            self.velocity = orthonormalize(frame.T_cw @ invert(self.last_frame.T_cw))
            self._velocity_dt = frame.timestamp - self.last_frame.timestamp
        else:
            self.velocity = None
        self.lost_in_row = 0
        is_kf = False
        map_ms = 0.0
        if self._need_keyframe(frame, fid):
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

    def _need_keyframe(self, frame: Frame, fid: int) -> bool:
        """ORB-SLAM's stereo keyframe rule with an idle local mapper."""
        mp = self.map
        n_kfs = mp.n_keyframes
        if fid < self.last_reloc_frame + self.reloc_kf_lockout and n_kfs > self.max_frames:
            return False
        ref = self.ref_kf
        assert ref is not None
        min_obs = orb.KF_MIN_OBS_FEW if n_kfs <= 2 else orb.KF_MIN_OBS
        rp = ref.point_ids[ref.point_ids >= 0]
        rp = rp[mp.alive[rp]]
        n_ref = int((mp.n_obs[rp] >= min_obs).sum())
        close = frame.has_depth & (frame.depth < self.th_depth)
        tracked = frame.map_inliers()
        n_tracked_close = int((close & tracked).sum())
        n_untracked_close = int((close & ~tracked).sum())
        need_close = (n_tracked_close < orb.KF_CLOSE_TRACKED_MAX
                      and n_untracked_close > orb.KF_CLOSE_UNTRACKED_MIN)
        ratio = orb.KF_REF_RATIO_FIRST if n_kfs < 2 else orb.KF_REF_RATIO
        n_inl = int(tracked.sum())
        idle = self.mapper.idle
        backpressure = self.mapper.options.backpressure
        c1a = fid >= self.last_kf_frame + self.max_frames
        c1b = idle or backpressure  # with backpressure a busy mapper still takes keyframes
        c1c = n_inl < orb.KF_REF_RATIO_LOW * n_ref or need_close
        # > 15 inliers counts visual-odometry matches too, so a thinning map is replenished
        c2 = ((n_inl < ratio * n_ref or need_close)
              and max(n_inl, self.n_matched_inliers) > orb.KF_MIN_INLIERS)
        if not ((c1a or c1b or c1c) and c2):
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
        tracked = np.flatnonzero(frame.map_inliers())
        pids = frame.point_ids[tracked]
        alive = mp.alive[pids]
        mp.add_observations(kf, tracked[alive], pids[alive])
        # new points: features with depth, closest first, until far and > 100 processed
        cand = np.flatnonzero(frame.has_depth)
        cand = cand[np.argsort(frame.depth[cand], kind="stable")]
        if cand.size:
            rank = np.arange(1, cand.size + 1)
            keep = (frame.depth[cand] <= self.th_depth) | (rank <= self.min_new_points)
            cand = cand[keep]
            new = cand[kf.point_ids[cand] < 0]
            xyz_c = self.camera.backproject(frame.xy[new], frame.depth[new])
            xyz_w = transform(invert(kf.T_cw), xyz_c)
            ids = mp.create_points(kf, new, xyz_w)
            frame.point_ids[new] = ids
            frame.point_xyz[new] = xyz_w
        mp.update_connections(kf.id)
        self.mapper.insert(mp, kf)
        if self._map_corrected.is_set() and self.mapper.options.threaded is False:
            self._map_corrected.clear()
            frame.T_cw = kf.T_cw.copy()
            pid = frame.point_ids
            m = pid >= 0
            m[m] = mp.alive[pid[m]]
            pid[(pid >= 0) & ~m] = -1
            frame.point_xyz[m] = mp.pos[pid[m]]
        self.ref_kf = kf
        self.last_kf_frame = fid

    # ---------------------------------------------------------------- relocalisation
    def _relocalize(self, frame: Frame, fid: int) -> bool:
        """Descriptor votes pick candidate keyframes; EPnP RANSAC then refinement."""
        mp = self.map
        if mp.n_keyframes == 0:
            return False
        cands = self._reloc_candidates(frame)
        for kid in cands:
            if self._relocalize_kf(frame, mp.keyframes[kid], fid):
                self.ref_kf = mp.keyframes[kid]
                return True
        frame.clear_matches()
        frame.T_cw = None
        return False

    def _reloc_candidates(self, frame: Frame) -> list[int]:
        """Keyframes sharing words with the frame (place index); without a vocabulary, or when
        the index has none of this map's keyframes, the ones observing most brute-force
        descriptor matches."""
        mp = self.map
        db = self.database
        if db is not None and len(db):
            cands = db.candidates(mp, frame.descriptors)
            if cands:
                self.reloc_sources.append("place_index")
                return cands
        self.reloc_sources.append("brute_force")
        live = mp.point_ids()
        if live.size < orb.MIN_DESCRIPTOR_MATCHES:
            return []
        qi, ti = knn_match(frame.descriptors, mp.desc[live], ratio=orb.RELOC_CANDIDATE_RATIO,
                           th=TH_HIGH)
        if qi.size < orb.MIN_DESCRIPTOR_MATCHES:
            return []
        rows = mp.rows_with_points(live[ti])
        ks, cnt = np.unique(mp.obs_kf[rows], return_counts=True)
        order = np.argsort(-cnt, kind="stable")
        return [int(k) for k in ks[order][: orb.RELOC_MAX_CANDIDATES] if int(k) in mp.keyframes]

    def _relocalize_kf(self, frame: Frame, kf: KeyFrame, fid: int) -> bool:
        mp = self.map
        frame.clear_matches()
        has = np.flatnonzero(kf.point_ids >= 0)
        has = has[mp.alive[kf.point_ids[has]]]
        if has.size < orb.MIN_DESCRIPTOR_MATCHES:
            return False
        qi, ti = knn_match(frame.descriptors, kf.descriptors[has], ratio=orb.RELOC_RATIO,
                           th=TH_HIGH)
        if qi.size < orb.MIN_DESCRIPTOR_MATCHES:
            return False
        pid = kf.point_ids[has[ti]]
        obj = mp.pos[pid].astype(np.float64)
        img = frame.xy[qi].astype(np.float64)
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            obj,
            img,
            self.camera.K,
            None,
            iterationsCount=orb.PNP_ITERATIONS,
            reprojectionError=orb.PNP_REPROJECTION_PX,
            confidence=orb.PNP_CONFIDENCE,
            flags=cv2.SOLVEPNP_EPNP,
        )
        if not ok or inliers is None or len(inliers) < orb.MIN_POSE_INLIERS:
            log.debug("relocalisation on keyframe %d: %d matches, PnP failed", kf.id, qi.size)
            return False
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(rvec)[0]
        T[:3, 3] = tvec.ravel()
        inl = inliers.ravel()
        frame.point_ids[qi[inl]] = pid[inl]
        frame.point_xyz[qi[inl]] = obj[inl]
        n_map = self._pose_from_matches(frame, T)
        self._drop_outliers(frame)
        log.debug("relocalisation on keyframe %d: %d matches, %d PnP inliers, %d after refinement",
                  kf.id, qi.size, len(inliers), n_map)
        if n_map < orb.MIN_POSE_INLIERS:
            return False
        if n_map < orb.RELOC_MIN_INLIERS:
            # widen with a projection search of the keyframe's neighbourhood
            local = [kf.id, *mp.covisible(kf.id, orb.COVISIBLE_NEIGHBOURS)]
            pts = np.unique(np.concatenate([mp.keyframes[k].point_ids for k in local]))
            pts = pts[(pts >= 0)]
            pts = pts[mp.alive[pts] & ~np.isin(pts, frame.point_ids)]
            self.last_reloc_frame = fid  # widen the search radius (th = 5)
            if pts.size:
                self._search_local_points(frame, pts, fid)
            n_map = self._pose_from_matches(frame, frame.T_cw)  # type: ignore[arg-type]
            self._drop_outliers(frame)
            log.debug("relocalisation on keyframe %d: %d inliers after the wide search",
                      kf.id, n_map)
            if n_map < orb.RELOC_MIN_INLIERS:
                return False
        self.last_frame = None
        self.last_reloc_frame = fid
        return self._track_local_map(frame, fid)
