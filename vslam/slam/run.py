"""Run the SLAM over a sequence and write its results: trajectories, run.json, optional .rrd.

``run_slam(uri_or_sequence, settings, out_dir)`` writes ``frames.tum`` (poses as published
online), ``keyframes.tum`` (keyframes after the last optimisation), ``frames_final.tum``
(every frame re-derived from its reference keyframe) and ``run.json`` (counts, timing, CPU and
memory use, measured by :class:`~vslam.slam.resources.ResourceMonitor`, and APE/RPE when the
sequence has ground truth).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vslam.camera import StereoCamera
from vslam.errors import SequenceError, SettingsError, VslamError
from vslam.fileio import OutputPathError, write_json_atomic
from vslam.io.realtime import READ_AHEAD_MIB, ReadAhead, RealtimeReplay, check_speed
from vslam.io.sequences import SkippedFrame
from vslam.sequence import StereoSequence
from vslam.slam.resources import ResourceMonitor
from vslam.slam.run_map import MapPlacement, MapRunOptions, start_from_map
from vslam.slam.settings import Settings, settings_hash
from vslam.slam.startup import first_pose_age_s
from vslam.slam.system import Pose, Slam, seed_global_rngs
from vslam.trajectory import Trajectory

__all__ = ["ResourceMonitor", "RunResult", "camera_mismatch", "run_slam"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class RunResult:
    """What a run produced: the output folder, the run.json record and the trajectories."""

    out_dir: Path
    summary: dict[str, Any] = field(repr=False)
    online: Trajectory = field(repr=False)
    keyframes: Trajectory = field(repr=False)
    final: Trajectory = field(repr=False)


def _percentile(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 2) if values else None


class _RerunLog:
    """Images, features, trajectory and map points to a Rerun recording file."""

    def __init__(self, path: Path, camera: StereoCamera) -> None:
        import rerun as rr

        self.rr = rr
        # An explicit recording stream, not rerun's global one: no process-wide state.
        self.rec = rr.RecordingStream("vslam_run")
        self.rec.save(str(path))
        self.camera = camera
        self._traj: list[np.ndarray] = []
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Y_DOWN, static=True)

    def close(self) -> None:
        """Flush everything logged to the file and close the sink."""
        self.rec.flush()
        self.rec.disconnect()

    def log(self, i: int, slam: Slam, left: np.ndarray, pose: Pose | None) -> None:
        rr, rec = self.rr, self.rec
        rec.set_time("frame", sequence=i)
        rec.log("camera/image", rr.Image(left))
        f = slam.last_frame
        if f is not None and f.n:
            tracked = f.point_ids >= 0
            colors = np.where(tracked[:, None], [[255, 64, 64]], [[64, 128, 255]]).astype(np.uint8)
            rec.log("camera/image/features", rr.Points2D(f.xy, colors=colors, radii=2.0))
        if pose is not None:
            T = pose.T_wc
            rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            rec.log(
                "world/camera",
                rr.Pinhole(
                    focal_length=[self.camera.fx, self.camera.fy],
                    principal_point=[self.camera.cx, self.camera.cy],
                    resolution=[self.camera.width, self.camera.height],
                ),
            )
            self._traj.append(T[:3, 3].copy())
            rec.log("world/trajectory", rr.LineStrips3D([np.array(self._traj)]))
            if pose.keyframe:
                mp = slam.map
                ids = mp.point_ids()
                rec.log("world/map_points", rr.Points3D(mp.pos[ids], radii=0.03))


def _metrics(gt: Trajectory | None, online: Trajectory, kfs: Trajectory) -> dict[str, Any]:
    """APE (SE(3)-aligned) of keyframes and online poses, RPE over 1 m of the online poses."""
    out: dict[str, Any] = {}
    if gt is None:
        return out
    from vslam.metrics import ape, rpe

    for key, fn in (
        ("ape_kf_rmse", lambda: ape(gt, kfs, align="se3")),
        ("ape_odom_rmse", lambda: ape(gt, online, align="se3")),
        ("rpe_odom_rmse", lambda: rpe(gt, online, delta=1.0, unit="m", align="se3")),
    ):
        try:
            out[key] = round(float(fn().stats.rmse), 6)
        except (VslamError, ValueError) as err:
            log.warning("%s not computed: %s", key, err)
            out[key] = None
    return out


def run_slam(
    uri_or_sequence: str | StereoSequence,
    settings: Settings,
    out_dir: str | os.PathLike[str],
    max_frames: int | None = None,
    rerun_path: str | os.PathLike[str] | None = None,
    progress: bool = True,
    *,
    seed: int | None = None,
    local_ba: bool = True,
    reference: str = "auto",
    strict: bool = False,
    realtime_speed: float | None = None,
    maps: MapRunOptions | None = None,
) -> RunResult:
    """Track a whole sequence (or its first ``max_frames``) and write the run's outputs.

    ``reference`` picks what the APE/RPE figures are scored against: ``"ins"`` (the sequence's INS
    channel, as the paper scored ORB-SLAM3 against its INS-RTK), ``"truth"`` (exact ground truth)
    or ``"auto"`` (INS when the sequence has one, else ground truth). With an INS the exact-truth
    figures are also reported under ``*_truth`` keys.

    Frames the sequence drops (missing, empty, truncated or undecodable images) or the SLAM refuses
    are counted in ``run.json`` (``skipped_frames``, ``skipped``: index, file, reason); ``strict``
    stops at the first, writes the outputs up to it (``completed: false``), raises SequenceError.

    ``realtime_speed`` (None: every frame, as fast as tracking goes) replays the sequence in real
    time at that multiple of the camera's rate (:class:`~vslam.io.realtime.RealtimeReplay`): the
    tracker gets the newest released frame, older ones are dropped (no pose in frames.tum), and
    ``run.json``'s ``realtime`` records dropped frames and pose latency. Frames are then read
    ahead, so ``strict`` stops at the first frame tracked after the reader met the skipped one.

    ``settings.deterministic`` runs the back-end inline at each keyframe, seeded from
    ``seed`` (None: 0): the same call writes the same bytes (``run.json``'s ``mode``).
    ``maps`` loads and/or saves a map file; truth is then in the map's frame (:mod:`.run_map`).
    """
    out = _output_folder(Path(out_dir))
    speed = _replay_speed(realtime_speed, settings)
    _seed_rngs(seed)
    with _open(uri_or_sequence) as seq:
        camera = seq.camera
        ins = getattr(seq, "ins", None)
        uri = getattr(seq, "uri", str(uri_or_sequence))
        _check_reference(reference, uri, ins)  # before tracking, not after
        _warn_camera_mismatch(settings, camera)
        skips = _SkipWatch(seq)
        stopped = skips.first_new() if strict else None  # dropped when the sequence opened
        slam = Slam(settings, camera, local_ba=local_ba, seed=seed)
        loaded = start_from_map(slam, maps)  # a refused map file: before tracking
        rr_log = _RerunLog(Path(rerun_path), camera) if rerun_path else None
        run = _track_frames(
            seq, slam, max_frames, _RunControl(strict, speed, progress), skips, stopped, rr_log
        )
        # as ORB-SLAM3, let a running global BA finish (not when the run stops on an error)
        slam.close(global_ba_wait=0.0 if run.stopped else 300.0)
        if rr_log is not None:
            rr_log.close()
        gt = seq.ground_truth
    online, kfs, final = _write_trajectories(slam, out)
    place, gt, ins = MapPlacement.place(slam, maps, loaded, gt, ins, uri)  # and saves the map
    use_ins, scored, figures = _score(reference, uri, gt, ins, online, kfs, out)
    error = _strict_error(run.stopped, out)
    skipped = skips.records(slam, run.last_index)
    summary: dict[str, Any] = {
        "sequence": uri,
        "completed": error is None,
        "error": error,
        **_count_figures(slam, len(online), skipped),
        **_timing_figures(slam, run),
        "reference": ("ins" if use_ins else "truth") if scored is not None else None,
        **figures,
        **_run_config(slam, settings, camera, local_ba, strict, seed),
        # real-time replay (None: every frame tracked, as fast as tracking goes)
        "realtime": run.replay.summary() if run.replay is not None else None,
        "wall_s": round(run.monitor.wall, 3),
        **(place.summary(slam, scored, gt, online, kfs, use_ins) if place is not None else {}),
    }
    write_json_atomic(out / "run.json", summary)
    _raise_after_outputs(error, place)
    return RunResult(out, summary, online, kfs, final)


def _raise_after_outputs(error: str | None, place: MapPlacement | None) -> None:
    """The run's error once every output is written: --strict's stop, else the map save's."""
    if error is not None:
        raise SequenceError(error)
    if place is not None and place.save_error is not None:
        raise place.save_error


def _warn_camera_mismatch(settings: Settings, camera: StereoCamera) -> None:
    """Warn when the settings file's camera is not the sequence's (the sequence's is used)."""
    mismatch = camera_mismatch(settings.camera, camera)
    if mismatch:
        log.warning(
            "%s: the settings file's camera differs from the sequence's (%s); using the sequence's",
            settings.source or "settings",
            mismatch,
        )


def _replay_speed(realtime_speed: float | None, settings: Settings) -> float | None:
    """The checked real-time replay speed (None: none); refused in a deterministic run, as a
    replay drops frames by the wall clock and so cannot repeat."""
    if realtime_speed is None:
        return None
    if settings.deterministic:
        raise SettingsError(
            "--deterministic: not with --realtime (a real-time replay drops frames by the "
            "wall clock, so it cannot repeat); drop one of the two"
        )
    return check_speed(realtime_speed)


def _strict_error(stopped: SkippedFrame | None, out: Path) -> str | None:
    """run.json's error when --strict stopped the run at a skipped frame (None: it did not)."""
    if stopped is None:
        return None
    return (
        f"{stopped.describe()}: --strict stops the run at a skipped frame (outputs up to "
        f"it written to {out})"
    )


def _seed_rngs(seed: int | None) -> None:
    """Seed OpenCV's and numpy's global generators (RANSAC) when a seed is given."""
    if seed is not None:
        seed_global_rngs(seed)


def _open(uri_or_sequence: str | StereoSequence) -> AbstractContextManager[Any]:
    """The sequence as a context manager: opened from a URI, or the given one as is."""
    if isinstance(uri_or_sequence, str):
        from vslam.io import open_sequence

        return open_sequence(uri_or_sequence)
    return nullcontext(uri_or_sequence)


@dataclass(frozen=True, slots=True)
class _RunControl:
    """How frames are fed: ``strict`` stops at a skipped frame, ``speed`` replays in real
    time (None: every frame), ``progress`` shows a bar."""

    strict: bool
    speed: float | None
    progress: bool


@dataclass(frozen=True, eq=False)
class _Tracked:
    """What the tracking loop leaves: the skipped frame it stopped at (strict), the last frame
    index tracked, the real-time replay (if any), the resource figures, the first pose's time."""

    stopped: SkippedFrame | None
    last_index: int | None
    replay: RealtimeReplay[Any] | None
    monitor: ResourceMonitor
    first_pose_s: float | None = None


def _track_frames(
    seq: Any,
    slam: Slam,
    max_frames: int | None,
    ctl: _RunControl,
    skips: _SkipWatch,
    stopped: SkippedFrame | None,
    rr_log: _RerunLog | None,
) -> _Tracked:
    """Feed the sequence's frames (read ahead and replayed in real time with a speed) to the
    SLAM under a resource monitor and a progress bar; stops early on a skipped frame (strict)."""
    n_total = len(seq)
    n_run = n_total if max_frames is None else min(n_total, int(max_frames))
    bar = _progress(ctl.progress)
    last_index: int | None = None
    first_pose_s: float | None = None
    feed: ReadAhead[Any] | None = None
    replay: RealtimeReplay[Any] | None = None
    frames: Any = seq
    if ctl.speed is not None:
        pair_bytes = max(2 * seq.camera.width * seq.camera.height, 1)
        feed = ReadAhead(
            seq,
            None if n_run >= n_total else n_run,
            buffer=max(2, int(READ_AHEAD_MIB * 2**20 // pair_bytes)),
        )
        replay = RealtimeReplay(feed, ctl.speed)
        frames = replay.frames()
    strict = ctl.strict
    with ResourceMonitor() as mon, bar, feed or nullcontext():
        task = bar.add_task("tracking", total=n_run, fps="") if bar else None
        t_start = time.perf_counter()
        for i, frame in enumerate(() if stopped else frames):
            if replay is None and i >= n_run:
                break
            skips.take()  # frames the reader dropped before this one are in the run
            if strict and (stopped := skips.first_new()) is not None:
                break
            pose = slam.track(frame)
            if first_pose_s is None and pose is not None:
                first_pose_s = first_pose_age_s()
            if replay is not None and pose is not None:
                replay.pose_ready()
            last_index = int(frame.index)
            if strict and (stopped := skips.slam_skip(slam)) is not None:
                break
            if rr_log is not None:
                rr_log.log(i if replay is None else int(frame.index), slam, frame.left, pose)
            if bar is not None and task is not None:
                done = i + 1 + (len(replay.dropped) if replay is not None else 0)
                fps = (i + 1) / max(time.perf_counter() - t_start, 1e-9)
                bar.update(task, completed=done, fps=f"{fps:5.1f} fps")
        else:
            skips.take()  # the sequence ran out: drops after its last frame count too
            skips.exhausted = feed is None or feed.exhausted
            if strict and stopped is None:
                stopped = skips.first_new()
    return _Tracked(stopped, last_index, replay, mon, first_pose_s)


def _write_trajectories(slam: Slam, out: Path) -> tuple[Trajectory, Trajectory, Trajectory]:
    """Write frames.tum, keyframes.tum and frames_final.tum; (online, keyframes, final)."""
    from vslam.io import write_trajectory

    online = slam.online_trajectory("frames")
    kfs = slam.keyframe_trajectory("keyframes")
    final = slam.final_trajectory("frames_final")
    write_trajectory(online, out / "frames.tum", "tum")
    write_trajectory(kfs, out / "keyframes.tum", "tum")
    write_trajectory(final, out / "frames_final.tum", "tum")
    return online, kfs, final


def _check_reference(reference: str, uri: str, ins: Trajectory | None) -> None:
    """Refuse a ``reference`` that is unknown or names an INS the sequence does not have."""
    if reference not in ("auto", "ins", "truth"):
        raise SettingsError(f"reference: expected auto, ins or truth, got {reference!r}")
    if reference == "ins" and ins is None:
        raise SettingsError(f"{uri}: --reference ins but the sequence has no INS channel")


def _score(
    reference: str,
    uri: str,
    gt: Trajectory | None,
    ins: Trajectory | None,
    online: Trajectory,
    kfs: Trajectory,
    out: Path,
) -> tuple[bool, Trajectory | None, dict[str, Any]]:
    """APE/RPE against the reference picked by ``reference`` (and against exact truth too when
    that is the INS); writes ground_truth.tum / ins.tum. (INS used, the reference, figures).
    ``reference`` was checked (:func:`_check_reference`) before tracking."""
    from vslam.io import write_trajectory

    use_ins = ins is not None and reference != "truth"
    scored = ins if use_ins else gt
    figures = _metrics(scored, online, kfs)
    if use_ins and gt is not None:
        figures.update({f"{k}_truth": v for k, v in _metrics(gt, online, kfs).items()})
    if gt is not None:
        write_trajectory(gt, out / "ground_truth.tum", "tum")
    if ins is not None:
        write_trajectory(ins, out / "ins.tum", "tum")
    return use_ins, scored, figures


def _count_figures(slam: Slam, n_tracked: int, skipped: list[SkippedFrame]) -> dict[str, Any]:
    """run.json's counts: frames, tracking outcome, skipped and frozen frames, map, loops."""
    lc = slam.loop_closer
    return {
        "frames": slam.frames_seen,
        "tracked_frames": n_tracked,
        "lost_frames": slam.lost_frames,
        "relocalizations": slam.relocalizations,
        "maps": slam.n_maps,
        "maps_created": slam.maps_created,
        "maps_merged": slam.maps_merged,
        "new_map_frames": list(slam.tracker.new_map_frames),
        "skipped_frames": len(skipped),
        "skipped": [r.as_dict() for r in skipped],
        "frozen_frames": slam.tracker.frozen_frames,  # held: repeated stereo pairs, not tracked
        "retracked_after_hold": slam.tracker.freeze_retracks,  # after frozen or blank frames
        "keyframes": slam.n_keyframes,
        "keyframes_created": slam.n_keyframes_created,
        "map_points": slam.n_map_points,
        "loops_closed": slam.loops_closed,
        "loop_ms_p50": _percentile(lc.loop_ms, 50) if lc is not None else None,
        "place_query_ms_p50": _percentile(lc.place_query_ms, 50) if lc is not None else None,
        "global_ba_merges": len(lc.global_ba_merges) if lc is not None else None,
        "reassociation_global_ba": len(lc.reassociations) if lc is not None else None,
    }


def _timing_figures(slam: Slam, run: _Tracked) -> dict[str, Any]:
    """run.json's speed: start-up to the first pose, fps, per-stage ms percentiles, lock
    waits, CPU and memory."""
    tm = slam.timings
    mon = run.monitor
    return {
        "first_pose_s": round(run.first_pose_s, 3) if run.first_pose_s is not None else None,
        "fps": round(slam.frames_seen / max(mon.wall, 1e-9), 2),
        "track_ms_p50": _percentile(tm["total"], 50),
        "track_ms_p95": _percentile(tm["total"], 95),
        "extract_ms_p50": _percentile(tm["extract"], 50),
        "stereo_ms_p50": _percentile(tm["stereo"], 50),
        "track_stage_ms_p50": _percentile(tm["track"], 50),
        "map_ms_p50": _percentile(tm["map"], 50),
        "local_ba_ms_p50": _percentile(tm.get("local_ba", []), 50),
        "local_ba_ms_p95": _percentile(tm.get("local_ba", []), 95),
        "local_mapping_ms_p50": _percentile(tm.get("local_mapping", []), 50),
        "lock_wait_ms_max": _percentile(tm.get("lock_wait", []), 100),
        "backpressure_ms_max": _percentile(tm.get("backpressure", []), 100),
        **mon.figures(),
    }


def _run_config(
    slam: Slam,
    settings: Settings,
    camera: StereoCamera,
    local_ba: bool,
    strict: bool,
    seed: int | None,
) -> dict[str, Any]:
    """run.json's record of what ran: front end, back-end switches, scheduling mode and
    seed (a deterministic run's is the one it used), camera and settings."""
    used = dataclasses.replace(settings, camera=camera)
    return {
        "frontend": slam.front.backend,
        "mode": slam.mode,
        "seed": slam.seed if slam.seed is not None else seed,
        "local_ba": local_ba,
        "loop_closure": slam.loop_closer is not None,
        "camera": dataclasses.asdict(camera),
        # the settings as run: the camera is the sequence's (the one actually used)
        "settings": used.to_dict(),
        # the sweep's and the map file's hash: of the settings values, without a camera (the
        # sequence's is recorded under "camera", a settings file's under settings_file_camera)
        "settings_hash": settings_hash(dataclasses.replace(settings, camera=None)),
        "settings_file": settings.source or None,
        "settings_file_camera": (
            dataclasses.asdict(settings.camera) if settings.camera is not None else None
        ),
        "strict": strict,
    }


def _output_folder(out: Path) -> Path:
    """Create the output folder; an existing file or an uncreatable path is one-line error."""
    if out.exists() and not out.is_dir():
        raise OutputPathError(
            f"{out}: exists and is not a folder; --out expects a folder "
            "(new or existing) for frames.tum, run.json, ..."
        )
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputPathError(
            f"{out}: cannot create the output folder ({err.strerror or err})"
        ) from err
    return out


#: Relative baseline and pixel tolerance under which two rectified cameras are the same one
#: (a settings file's T_c1_c2 and intrinsics are rounded copies of the sequence's calibration).
CAMERA_PX_TOL = 0.05
CAMERA_BASELINE_RTOL = 1e-3


def camera_mismatch(file_camera: StereoCamera | None, camera: StereoCamera) -> str:
    """What differs between a settings file's (rectified) camera and the sequence's, or ""
    when they agree within :data:`CAMERA_PX_TOL` px and :data:`CAMERA_BASELINE_RTOL`."""
    if file_camera is None:
        return ""
    diffs = [
        f"{k} {getattr(file_camera, k):.6g} vs {getattr(camera, k):.6g}"
        for k in ("fx", "fy", "cx", "cy")
        if abs(getattr(file_camera, k) - getattr(camera, k)) > CAMERA_PX_TOL
    ]
    if abs(file_camera.baseline - camera.baseline) > CAMERA_BASELINE_RTOL * camera.baseline:
        diffs.append(f"baseline {file_camera.baseline:.6g} vs {camera.baseline:.6g} m")
    if (file_camera.width, file_camera.height) != (camera.width, camera.height):
        diffs.append(
            f"size {file_camera.width}x{file_camera.height} vs {camera.width}x{camera.height}"
        )
    return ", ".join(diffs)


class _SkipWatch:
    """Follows the frames a sequence drops (its ``skipped`` records, or just its
    ``skipped_frames`` count) and the frames the SLAM refuses, for run.json and --strict."""

    def __init__(self, seq: Any) -> None:
        self._seq = seq
        self._n_open = len(self._all())  # dropped when the sequence opened (any frame index)
        self._taken = self._n_open  # records known to lie inside the run (or open-time ones)
        self._checked = 0  # records already looked at by first_new
        self._slam_seen = 0
        self.exhausted = False  # the sequence ran out (no max_frames cut)

    def _all(self) -> list[SkippedFrame]:
        recs = getattr(self._seq, "skipped", None)
        if isinstance(recs, list):
            return recs
        n = int(getattr(self._seq, "skipped_frames", 0) or 0)
        return [SkippedFrame(None, "dropped by the sequence reader")] * n

    def take(self) -> None:
        """Every record so far belongs to the run (they lie before the frame now tracked)."""
        self._taken = len(self._all())

    def first_new(self) -> SkippedFrame | None:
        """The first record not looked at before, if any."""
        recs = self._all()
        new = recs[self._checked :]
        self._checked = len(recs)
        return new[0] if new else None

    def slam_skip(self, slam: Slam) -> SkippedFrame | None:
        """A record for a frame the SLAM just refused (timestamp not increasing), if any."""
        if slam.skipped_frames == self._slam_seen:
            return None
        self._slam_seen = slam.skipped_frames
        idx = slam.skipped_indices[-1] if slam.skipped_indices else None
        return SkippedFrame(idx, "timestamp not after the previous frame's")

    def records(self, slam: Slam, last_index: int | None) -> list[SkippedFrame]:
        """The run's skipped frames by frame index: the reader's (open-time drops past the
        last frame run are left out when ``max_frames`` cut the run short) and the SLAM's."""
        recs = self._all()
        opened = recs[: self._n_open]
        if last_index is not None and not self.exhausted:
            opened = [r for r in opened if r.index is None or r.index <= last_index]
        slam_recs = [
            SkippedFrame(i, "timestamp not after the previous frame's")
            for i in slam.skipped_indices
        ]
        out = opened + recs[self._n_open : self._taken] + slam_recs
        return sorted(out, key=lambda r: -1 if r.index is None else r.index)


def _progress(enabled: bool) -> Any:
    """A rich progress bar with a live fps column on stderr, or a no-op context when disabled
    or when stderr is not a terminal (stdout stays for results: ``vslam run … | jq``)."""
    import sys

    if not enabled or not bool(getattr(sys.stderr, "isatty", lambda: False)()):
        return _NoBar()
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[fps]}"),
        TimeElapsedColumn(),
        transient=False,
        console=Console(stderr=True),
    )


class _NoBar:
    """Stand-in for a disabled progress bar."""

    def __bool__(self) -> bool:
        return False

    def __enter__(self) -> _NoBar:
        return self

    def __exit__(self, *exc: object) -> None:
        return None
