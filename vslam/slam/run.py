"""Run the SLAM over a sequence and write its results: trajectories, run.json, optional .rrd.

``run_slam(uri_or_sequence, settings, out_dir)`` writes ``frames.tum`` (poses as published
online), ``keyframes.tum`` (keyframes after the last optimisation), ``frames_final.tum``
(every frame re-derived from its reference keyframe) and ``run.json`` (counts, timing, CPU and
memory use, and APE/RPE when the sequence has ground truth). A background thread samples the
process RSS so the peak is measured, not guessed.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vslam.camera import StereoCamera
from vslam.errors import SettingsError, VslamError
from vslam.fileio import write_json_atomic
from vslam.sequence import StereoSequence
from vslam.slam.settings import Settings, settings_hash
from vslam.slam.system import Pose, Slam
from vslam.trajectory import Trajectory

__all__ = ["ResourceMonitor", "RunResult", "run_slam"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class RunResult:
    """What a run produced: the output folder, the run.json record and the trajectories."""

    out_dir: Path
    summary: dict[str, Any] = field(repr=False)
    online: Trajectory = field(repr=False)
    keyframes: Trajectory = field(repr=False)
    final: Trajectory = field(repr=False)


class ResourceMonitor:
    """Samples the RSS of this process and its children (local mapping's bundle-adjustment
    worker) in a background thread; CPU from process times, children included, at the end:
    the sweep's CPU % and Mem % are the whole run's."""

    def __init__(self, interval: float = 0.05) -> None:
        import psutil

        self._proc = psutil.Process()
        self._interval = interval
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rss-sampler", daemon=True)
        self.peak_rss = self._proc.memory_info().rss
        self._t0 = 0.0
        self._cpu0 = 0.0
        self.wall = 0.0
        self.cpu = 0.0

    def _children(self) -> list[Any]:
        import psutil

        try:
            return list(self._proc.children(recursive=True))
        except psutil.Error:
            return []

    def _cpu_time(self) -> float:
        """User + system seconds of this process, its reaped children and its live ones."""
        import psutil

        t = self._proc.cpu_times()
        total = t.user + t.system + t.children_user + t.children_system
        for child in self._children():
            try:
                ct = child.cpu_times()
            except psutil.Error:
                continue
            total += ct.user + ct.system
        return float(total)

    def _rss(self, children: list[Any] | None = None) -> int:
        """RSS of this process plus its live children (bytes); ``children`` reuses a list
        (finding children scans every process on the machine, ~1.6 ms at 70 processes)."""
        import psutil

        rss = int(self._proc.memory_info().rss)
        for child in self._children() if children is None else children:
            try:
                rss += int(child.memory_info().rss)
            except psutil.Error:
                continue
        return rss

    def _run(self) -> None:
        # children are re-listed about once a second, their RSS read on every sample
        relist = max(1, round(1.0 / self._interval))
        children: list[Any] = []
        k = 0
        while not self._stop.wait(self._interval):
            if k % relist == 0:
                children = self._children()
            k += 1
            self.peak_rss = max(self.peak_rss, self._rss(children))

    def __enter__(self) -> ResourceMonitor:
        self._t0 = time.perf_counter()
        self._cpu0 = self._cpu_time()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.peak_rss = max(self.peak_rss, self._rss())
        self.wall = time.perf_counter() - self._t0
        self.cpu = self._cpu_time() - self._cpu0

    @property
    def rss_now(self) -> int:
        """Current RSS of this process and its children (bytes)."""
        return self._rss()

    def figures(self) -> dict[str, float]:
        """cpu_percent (of all logical cores), mem_percent (peak RSS of total RAM), MiB."""
        import psutil

        cores = psutil.cpu_count(logical=True) or 1
        total = psutil.virtual_memory().total
        return {
            "cpu_percent": round(100.0 * self.cpu / max(self.wall * cores, 1e-9), 2),
            "mem_percent": round(100.0 * self.peak_rss / total, 3),
            "peak_rss_mib": round(self.peak_rss / 2**20, 1),
        }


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
            rec.log("world/camera", rr.Pinhole(
                focal_length=[self.camera.fx, self.camera.fy],
                principal_point=[self.camera.cx, self.camera.cy],
                resolution=[self.camera.width, self.camera.height]))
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
) -> RunResult:
    """Track a whole sequence (or its first ``max_frames``) and write the run's outputs.

    ``reference`` picks what the APE/RPE figures are scored against: ``"ins"`` (the sequence's
    INS channel, as the paper scored ORB-SLAM3 against its INS-RTK), ``"truth"`` (exact ground
    truth) or ``"auto"`` (INS when the sequence has one, else ground truth). With an INS the
    exact-truth figures are also reported under ``*_truth`` keys.
    """
    from vslam.io import write_trajectory

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if seed is not None:
        import cv2

        cv2.setRNGSeed(int(seed))
        np.random.seed(int(seed) % 2**32)
    if isinstance(uri_or_sequence, str):
        from vslam.io import open_sequence

        seq_cm: AbstractContextManager[Any] = open_sequence(uri_or_sequence)
    else:
        seq_cm = nullcontext(uri_or_sequence)
    with seq_cm as seq:
        camera = seq.camera
        if settings.camera is not None and settings.camera != camera:
            log.warning("settings camera %s differs from the sequence's %s; using the sequence's",
                        settings.camera, camera)
        n_total = len(seq)
        n_run = n_total if max_frames is None else min(n_total, int(max_frames))
        slam = Slam(settings, camera, local_ba=local_ba)
        rr_log = _RerunLog(Path(rerun_path), camera) if rerun_path else None
        bar = _progress(progress)
        with ResourceMonitor() as mon, bar:
            task = bar.add_task("tracking", total=n_run, fps="") if bar else None
            t_start = time.perf_counter()
            for i, frame in enumerate(seq):
                if i >= n_run:
                    break
                pose = slam.track(frame)
                if rr_log is not None:
                    rr_log.log(i, slam, frame.left, pose)
                if bar is not None and task is not None:
                    fps = (i + 1) / max(time.perf_counter() - t_start, 1e-9)
                    bar.update(task, advance=1, fps=f"{fps:5.1f} fps")
        slam.close(global_ba_wait=300.0)  # as ORB-SLAM3, let a running global BA finish
        if rr_log is not None:
            rr_log.close()
        gt = seq.ground_truth
        ins = getattr(seq, "ins", None)
        uri = getattr(seq, "uri", str(uri_or_sequence))
    online = slam.online_trajectory("frames")
    kfs = slam.keyframe_trajectory("keyframes")
    final = slam.final_trajectory("frames_final")
    write_trajectory(online, out / "frames.tum", "tum")
    write_trajectory(kfs, out / "keyframes.tum", "tum")
    write_trajectory(final, out / "frames_final.tum", "tum")
    if reference not in ("auto", "ins", "truth"):
        raise SettingsError(f"reference: expected auto, ins or truth, got {reference!r}")
    if reference == "ins" and ins is None:
        raise SettingsError(f"{uri}: --reference ins but the sequence has no INS channel")
    use_ins = ins is not None and reference != "truth"
    scored = ins if use_ins else gt
    figures = _metrics(scored, online, kfs)
    if use_ins and gt is not None:
        figures.update({f"{k}_truth": v for k, v in _metrics(gt, online, kfs).items()})
    if gt is not None:
        write_trajectory(gt, out / "ground_truth.tum", "tum")
    if ins is not None:
        write_trajectory(ins, out / "ins.tum", "tum")
    tm = slam.timings
    lc = slam.loop_closer
    n_frames = slam.frames_seen
    summary: dict[str, Any] = {
        "sequence": uri,
        "frames": n_frames,
        "tracked_frames": len(online),
        "lost_frames": slam.lost_frames,
        "relocalizations": slam.relocalizations,
        "maps": slam.n_maps,
        "new_map_frames": list(slam.tracker.new_map_frames),
        "skipped_frames": slam.skipped_frames,
        "frozen_frames": slam.tracker.frozen_frames,  # held: repeated stereo pairs, not tracked
        "keyframes": slam.n_keyframes,
        "keyframes_created": slam.n_keyframes_created,
        "map_points": slam.n_map_points,
        "loops_closed": slam.loops_closed,
        "loop_ms_p50": _percentile(lc.loop_ms, 50) if lc is not None else None,
        "place_query_ms_p50": _percentile(lc.place_query_ms, 50) if lc is not None else None,
        "global_ba_merges": len(lc.global_ba_merges) if lc is not None else None,
        "reassociation_global_ba": len(lc.reassociations) if lc is not None else None,
        "fps": round(n_frames / max(mon.wall, 1e-9), 2),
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
        "reference": ("ins" if use_ins else "truth") if scored is not None else None,
        **figures,
        "frontend": slam.front.backend,
        "local_ba": local_ba,
        "loop_closure": lc is not None,
        "settings": settings.to_dict(),
        "settings_hash": settings_hash(settings),
        "wall_s": round(mon.wall, 3),
    }
    write_json_atomic(out / "run.json", summary)
    return RunResult(out, summary, online, kfs, final)


def _progress(enabled: bool) -> Any:
    """A rich progress bar with a live fps column, or a no-op context when disabled."""
    if not enabled:
        return _NoBar()
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
        TextColumn("{task.fields[fps]}"), TimeElapsedColumn(), transient=False,
    )


class _NoBar:
    """Stand-in for a disabled progress bar."""

    def __bool__(self) -> bool:
        return False

    def __enter__(self) -> _NoBar:
        return self

    def __exit__(self, *exc: object) -> None:
        return None
