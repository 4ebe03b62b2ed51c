"""Real-time replay of a recorded sequence: frames at the camera's rate, late frames dropped.

A recorded sequence is normally tracked as fast as the computer allows, every frame. On the
robot the camera does not wait: :class:`RealtimeReplay` releases frame ``i`` at wall time
``t0 + (stamp_i - stamp_0) / speed`` and, each time the tracker asks for a frame, hands it the
NEWEST released one and drops every older released one (a ROS-style queue of one, the
closed loop's ``"latest"`` queue). A tracker slower than the camera therefore sees fewer
frames and publishes late poses, as it would on the robot.

Frames are read ahead by :class:`ReadAhead` in a thread (prefilled before the clock starts),
so decoding or rendering does not count as camera time; a frame the reader delivers after its
release time is counted in ``late_frames`` and warned about. Time comes from a :class:`Clock`
(``now``/``sleep``) so the scheduling can be tested with a fake one.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from itertools import islice
from typing import Any, Generic, Protocol, TypeVar

import numpy as np

from vslam.errors import SettingsError

__all__ = [
    "Clock",
    "Feed",
    "IterFeed",
    "ReadAhead",
    "RealtimeReplay",
    "Released",
    "WallClock",
    "check_speed",
]

log = logging.getLogger(__name__)

#: Memory the read-ahead buffer may hold by default (MiB): the whole of a short sequence,
#: so frames are read before the clock starts and the reader never paces the camera.
READ_AHEAD_MIB = 256.0


class Stamped(Protocol):
    """What the replay needs of a frame: its capture time (s) and index."""

    @property
    def timestamp(self) -> float: ...

    @property
    def index(self) -> int: ...


F = TypeVar("F", bound=Stamped)
F_co = TypeVar("F_co", bound=Stamped, covariant=True)


class Clock(Protocol):
    """Monotonic seconds and a sleep; the wall clock in runs, a fake one in tests."""

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...


class WallClock:
    """``time.perf_counter`` and ``time.sleep``."""

    def now(self) -> float:
        """Monotonic wall time (s)."""
        return time.perf_counter()

    def sleep(self, seconds: float) -> None:
        """Sleep (no busy wait)."""
        if seconds > 0:
            time.sleep(seconds)


class Feed(Protocol[F_co]):
    """A source of frames in sequence order, each with the clock time it became available."""

    def get(self, block: bool) -> tuple[F_co, float] | None:
        """Next ``(frame, ready_time)``; ``None`` when ``block`` is false and the next frame
        is not read yet; raises ``StopIteration`` after the last frame."""
        ...


class IterFeed(Generic[F]):
    """Frames from an iterable, each available from the start (in-memory frames, tests)."""

    def __init__(self, frames: Iterable[F]) -> None:
        self._it = iter(frames)

    def get(self, block: bool) -> tuple[F, float] | None:
        """The next frame, ready since before the replay started."""
        return next(self._it), -math.inf


_END = object()


class ReadAhead(Generic[F]):
    """Reads (decodes, renders) up to ``limit`` frames of an iterable in a daemon thread into a
    bounded buffer, so the replay's clock is not paced by the reader.

    ``start()`` blocks until the buffer is full (or the iterable ran out); ``exhausted``
    tells whether the iterable ended before ``limit`` (``limit=None``: read to the end). An
    exception in the reader is raised in the consumer at the frame where it happened. Use as
    a context manager: leaving it stops and joins the thread (before the sequence it reads is
    closed)."""

    def __init__(self, frames: Iterable[F], limit: int | None = None, *, buffer: int = 64,
                 clock: Clock | None = None) -> None:
        if buffer < 1:
            raise SettingsError(f"read-ahead buffer: expected >= 1 frame, got {buffer}")
        self._frames = frames
        self._limit = limit
        self._clock = clock or WallClock()
        self._q: queue.Queue[Any] = queue.Queue(maxsize=buffer)
        self._stop = threading.Event()
        self._full = threading.Event()
        self._thread = threading.Thread(target=self._run, name="read-ahead", daemon=True)
        self._started = False
        self._done = False
        self.exhausted = False

    def _put(self, item: Any) -> bool:
        """Put into the buffer, waiting for room; False when asked to stop."""
        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return True
            except queue.Full:
                self._full.set()
        return False

    def _run(self) -> None:
        try:
            n = 0
            it = iter(self._frames)
            for frame in it if self._limit is None else islice(it, self._limit):
                n += 1
                if not self._put((frame, self._clock.now())):
                    return
            # cut at the limit: not known to have run out (the frame after it is not read)
            self.exhausted = self._limit is None or n < self._limit
            self._put(_END)
        except BaseException as err:  # forwarded to the consumer, raised there
            self._put(err)
        finally:
            self._full.set()

    def start(self) -> None:
        """Start the reader and wait until the buffer is full or the frames ran out."""
        if not self._started:
            self._started = True
            self._thread.start()
            while not self._full.wait(0.1):
                if not self._thread.is_alive():
                    break

    def get(self, block: bool) -> tuple[F, float] | None:
        """The next ``(frame, ready_time)``; see :class:`Feed`."""
        if self._done:
            raise StopIteration
        self.start()
        try:
            item = self._q.get(block=block)
        except queue.Empty:
            return None
        if item is _END:
            self._done = True
            raise StopIteration
        if isinstance(item, BaseException):
            self._done = True
            raise item
        return item  # type: ignore[no-any-return]

    def close(self) -> None:
        """Stop the reader and wait for it."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=30.0)
            if self._thread.is_alive():
                log.warning("the read-ahead thread did not stop within 30 s")

    def __enter__(self) -> ReadAhead[F]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class Released(Generic[F]):
    """A frame handed to the tracker: its scheduled release time and when it was read."""

    frame: F
    release: float
    ready: float


def check_speed(speed: float) -> float:
    """The replay speed as a float, refusing what is not a finite number > 0."""
    try:
        value = float(speed)
    except (TypeError, ValueError):
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise SettingsError(f"--realtime-speed: expected a finite number > 0 (1 = the "
                            f"camera's rate, 2 = twice as fast), got {speed!r}")
    return value


class RealtimeReplay(Generic[F]):
    """Releases frames at the camera's rate × ``speed`` and hands the tracker the newest.

    Iterate :meth:`frames`; after tracking a frame that gave a pose call :meth:`pose_ready`
    (latency = now − the frame's release time). Between frames the replay sleeps until the
    next release when none is waiting. ``tracked`` and ``dropped`` list frame indices; a
    dropped frame is never handed out. Non-finite or non-increasing stamps are released with
    the frame before them (the tracker refuses them itself)."""

    def __init__(self, feed: Feed[F], speed: float = 1.0, clock: Clock | None = None) -> None:
        self.speed = check_speed(speed)
        self._feed = feed
        self._clock = clock or WallClock()
        self._t0: float | None = None
        self._stamp0 = 0.0
        self._last_release = -math.inf
        self._pending: Released[F] | None = None
        self._current: Released[F] | None = None
        self._ended = False
        self._error: Exception | None = None  # from the reader, raised after the frame held
        self.tracked: list[int] = []
        self.dropped: list[int] = []
        self.late: list[int] = []
        self.latencies_s: list[float] = []

    def _pull(self, block: bool) -> Released[F] | None:
        """The next frame from the feed with its release time (None: not read yet)."""
        got = self._feed.get(block)
        if got is None:
            return None
        frame, ready = got
        stamp = float(frame.timestamp)
        if self._t0 is None:  # the camera starts when the first frame is there
            self._t0 = self._clock.now()
            self._stamp0 = stamp if math.isfinite(stamp) else 0.0
            release = self._t0
        else:
            release = self._t0 + (stamp - self._stamp0) / self.speed
            if not math.isfinite(release) or release < self._last_release:
                release = self._last_release
        self._last_release = release
        if ready > release:
            self.late.append(int(frame.index))
        return Released(frame, release, ready)

    def next_frame(self) -> Released[F] | None:
        """Wait for a released frame and return the newest one (older released ones are
        dropped); None after the last frame."""
        best: Released[F] | None = None
        while True:
            if self._pending is None and not self._ended:
                if self._error is not None:
                    err, self._error = self._error, None
                    raise err
                try:
                    self._pending = self._pull(block=best is None)
                except StopIteration:
                    self._ended = True
                except Exception as err:
                    if best is None:
                        raise
                    self._error = err  # the frame already released is tracked first
                    break
            cand = self._pending
            if cand is None:  # the sequence ended, or the next frame is not read yet
                break
            now = self._clock.now()
            if cand.release > now:
                if best is not None:
                    break
                self._clock.sleep(cand.release - now)
                continue
            if best is not None:
                self.dropped.append(int(best.frame.index))
            best, self._pending = cand, None
        if best is not None:
            self.tracked.append(int(best.frame.index))
        self._current = best
        return best

    def frames(self) -> Iterator[F]:
        """The frames to track, one per call, as :meth:`next_frame` picks them."""
        while (item := self.next_frame()) is not None:
            yield item.frame

    def pose_ready(self) -> float:
        """Record that the frame last handed out has its pose now; its latency (s)."""
        if self._current is None:
            raise RuntimeError("pose_ready() before a frame was handed out")
        lat = self._clock.now() - self._current.release
        self.latencies_s.append(lat)
        return lat

    def summary(self) -> dict[str, Any]:
        """The run.json ``realtime`` record: counts, dropped fraction, pose latency p50/p99
        (ms, over the frames that gave a pose) and the dropped frames' indices."""
        total = len(self.tracked) + len(self.dropped)
        if self.late:
            log.warning("real-time replay: %d frame(s) were read after their release time "
                        "(the reader is slower than %.3g× the camera rate); their latency "
                        "counts from the release time", len(self.late), self.speed)
        lat_ms = np.asarray(self.latencies_s, dtype=np.float64) * 1e3

        def pct(q: float) -> float | None:
            return round(float(np.percentile(lat_ms, q)), 2) if lat_ms.size else None

        return {
            "speed": self.speed,
            "frames_total": total,
            "frames_processed": len(self.tracked),
            "dropped_frames": len(self.dropped),
            "dropped_fraction": round(len(self.dropped) / total, 4) if total else 0.0,
            "late_frames": len(self.late),
            "poses": int(lat_ms.size),
            "latency_ms_p50": pct(50),
            "latency_ms_p99": pct(99),
            "latency_ms_max": round(float(lat_ms.max()), 2) if lat_ms.size else None,
            "dropped": list(self.dropped),  # frame indices: no pose in frames.tum
        }
