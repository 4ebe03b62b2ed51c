"""Real-time replay (``vslam run --realtime``): which frames a tracker of known cost gets under
a fake clock, against hand-computed schedules; latency; no busy wait; the read-ahead thread."""

from __future__ import annotations

import itertools
import math
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import pytest

from vslam.errors import SettingsError, VslamError
from vslam.io.realtime import IterFeed, ReadAhead, RealtimeReplay, check_speed


@dataclass(frozen=True)
class Frame:
    """A stand-in frame: only the stamp and index matter to the replay."""

    timestamp: float
    index: int


class FakeClock:
    """Time moves only when slept or advanced (by the fake tracker); counts the calls."""

    def __init__(self) -> None:
        self.t = 0.0
        self.sleeps: list[float] = []
        self.now_calls = 0

    def now(self) -> float:
        self.now_calls += 1
        return self.t

    def sleep(self, seconds: float) -> None:
        assert seconds > 0
        self.sleeps.append(seconds)
        self.t += seconds


def replay_with_cost(stamps: Sequence[float], cost: Sequence[float] | float, speed: float = 1.0
                     ) -> tuple[RealtimeReplay[Frame], FakeClock, list[float]]:
    """Run a fake tracker (cost seconds per frame, or per call in order) over the stamps."""
    clock = FakeClock()
    frames = [Frame(t, i) for i, t in enumerate(stamps)]
    replay = RealtimeReplay(IterFeed(frames), speed, clock)
    costs: Iterator[float] = (itertools.repeat(cost) if isinstance(cost, float)
                              else iter(cost))
    latencies = []
    for _frame in replay.frames():
        clock.t += next(costs)  # tracking
        latencies.append(replay.pose_ready())
    return replay, clock, latencies


# Tracking takes 2.5 release periods. By hand: the tracker starts frame 0 at 0 and is free
# at 2.5 (frames 1, 2 out: 1 dropped, 2 tracked), free at 5.0 (3, 4, 5 out: 5 tracked), at
# 7.5 (6, 7: 7), at 10 (8, 9, 10: 10) ... two of every five frames, 60 % dropped.
TRACKED_2_5 = [0, 2, 5, 7, 10, 12, 15, 17, 20]
LATENCY_2_5 = [2.5, 3.0] * 4 + [2.5]  # released on a free tracker, or 0.5 before it frees


@pytest.mark.parametrize(("stamp_period", "speed"), [(1.0, 1.0), (0.5, 0.5), (4.0, 4.0)])
def test_slow_tracker_gets_the_newest_frame_and_drops_the_rest(stamp_period: float,
                                                               speed: float) -> None:
    stamps = [k * stamp_period for k in range(21)]  # released every 1 s at these speeds
    replay, _clock, lat = replay_with_cost(stamps, 2.5, speed)
    assert replay.tracked == TRACKED_2_5
    assert replay.dropped == sorted(set(range(21)) - set(TRACKED_2_5))
    assert lat == pytest.approx(LATENCY_2_5, abs=1e-12)
    s = replay.summary()
    assert s["frames_total"] == 21 and s["dropped_frames"] == 12
    assert s["dropped_fraction"] == pytest.approx(12 / 21, abs=1e-4)
    assert s["latency_ms_p50"] == pytest.approx(2500.0)
    assert s["latency_ms_max"] == pytest.approx(3000.0) and s["late_frames"] == 0


def test_steady_state_drop_fraction_is_three_fifths() -> None:
    replay, _, _ = replay_with_cost([float(k) for k in range(1001)], 2.5)
    assert replay.summary()["dropped_fraction"] == pytest.approx(0.6, abs=1e-3)


def test_speed_scales_the_release_times() -> None:
    # 20 Hz camera, tracking 30 ms: keeps up at 1x (nothing dropped, a 20 ms sleep before
    # each next frame); at 4x frames are out every 12.5 ms and the tracker frees every 30 ms
    stamps = [k * 0.05 for k in range(9)]
    at1, clock1, lat1 = replay_with_cost(stamps, 0.03, 1.0)
    assert at1.dropped == [] and lat1 == pytest.approx([0.03] * 9)
    assert clock1.sleeps == pytest.approx([0.02] * 8)
    at4, _, _ = replay_with_cost(stamps, 0.03, 4.0)  # period 12.5 ms: frees at 30, 60, 90 ms
    # released by 30 ms: 0..2 -> 2; by 60: 3, 4 -> 4; by 90: 5..7 -> 7; by 120: 8
    assert at4.tracked == [0, 2, 4, 7, 8]


def test_fast_tracker_drops_nothing_and_sleeps_instead_of_spinning() -> None:
    replay, clock, lat = replay_with_cost([float(k) for k in range(50)], 0.25)
    assert replay.tracked == list(range(50)) and replay.dropped == []
    assert lat == pytest.approx([0.25] * 50)
    assert clock.sleeps == pytest.approx([0.75] * 49)  # one sleep to each next release
    assert clock.now_calls < 6 * 50  # a handful of clock reads per frame, no polling loop


def test_one_slow_frame_drops_everything_released_meanwhile() -> None:
    # frame 0 costs 10 periods (map initialisation), then 0.1: at 10 frames 1..10 are out
    replay, _, lat = replay_with_cost([float(k) for k in range(15)], [10.0] + [0.1] * 14)
    assert replay.tracked == [0, 10, 11, 12, 13, 14]
    assert replay.dropped == list(range(1, 10))
    assert lat == pytest.approx([10.0, 0.1, 0.1, 0.1, 0.1, 0.1])


def test_repeated_and_nan_stamps_are_released_with_the_frame_before() -> None:
    # releases 0, 1, 1, 1, 3: frames 1 and 2 are superseded at 1 by frame 3
    replay, _, _ = replay_with_cost([0.0, 1.0, 1.0, math.nan, 3.0], 0.25)
    assert replay.tracked == [0, 3, 4] and replay.dropped == [1, 2]


class LateFeed:
    """Frame k is read at ``read_at[k]`` on the fake clock (a reader slower than the camera)."""

    def __init__(self, frames: list[Frame], read_at: list[float], clock: FakeClock) -> None:
        self.frames, self.read_at, self.clock, self.k = frames, read_at, clock, 0

    def get(self, block: bool) -> tuple[Frame, float] | None:
        if self.k == len(self.frames):
            raise StopIteration
        ready = self.read_at[self.k]
        if ready > self.clock.t:
            if not block:
                return None
            self.clock.t = ready  # blocked on the reader
        self.k += 1
        return self.frames[self.k - 1], ready


def test_a_late_reader_is_counted_and_its_delay_is_latency() -> None:
    clock = FakeClock()
    frames = [Frame(float(k), k) for k in range(6)]
    replay = RealtimeReplay(LateFeed(frames, [2.0 * k for k in range(6)], clock), 1.0, clock)
    lat = []
    for _f in replay.frames():
        clock.t += 0.1
        lat.append(replay.pose_ready())
    # frame k is released at k but only read at 2k: tracked then, nothing dropped
    assert replay.tracked == list(range(6)) and replay.late == [1, 2, 3, 4, 5]
    assert lat == pytest.approx([k + 0.1 for k in range(6)])
    assert replay.summary()["late_frames"] == 5


def test_a_frame_not_read_yet_does_not_hold_back_a_released_one() -> None:
    clock = FakeClock()
    frames = [Frame(float(k), k) for k in range(3)]
    # frame 1 is read at 0.5 (on time), frame 2 only at 9: at 1.2 the tracker takes frame 1
    # without waiting for the reader, then blocks on it for frame 2
    replay = RealtimeReplay(LateFeed(frames, [0.0, 0.5, 9.0], clock), 1.0, clock)
    got = []
    for f in replay.frames():
        got.append((f.index, clock.t))
        clock.t += 1.2
    assert got == [(0, 0.0), (1, 1.2), (2, 9.0)]


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, "fast"])
def test_speed_must_be_finite_and_positive(bad: object) -> None:
    with pytest.raises(SettingsError, match="--realtime-speed: expected a finite number > 0"):
        check_speed(bad)  # type: ignore[arg-type]
    assert issubclass(SettingsError, VslamError) and issubclass(SettingsError, ValueError)


def test_read_ahead_limit_exhausted_and_errors() -> None:
    frames = [Frame(float(k), k) for k in range(10)]
    with ReadAhead(frames, 4, buffer=3) as feed:  # cut by the limit: not known to run out
        got = []
        while True:
            try:
                item = feed.get(block=True)
            except StopIteration:
                break
            assert item is not None
            got.append(item[0].index)
    assert got == [0, 1, 2, 3] and not feed.exhausted
    with ReadAhead(frames[:3], 5) as short:
        replay = RealtimeReplay(short, 1000.0)  # wall clock: which frames drop may vary
        handed = [f.index for f in replay.frames()]
    assert short.exhausted and handed[-1] == 2  # the last frame is always the newest
    assert sorted(handed + replay.dropped) == [0, 1, 2]

    def broken() -> Iterator[Frame]:
        yield Frame(0.0, 0)
        yield Frame(0.05, 1)
        raise OSError("cam1/000002.png: disk gone")

    with ReadAhead(broken()) as feed2:
        replay2 = RealtimeReplay(feed2, 1000.0)
        seen = []
        with pytest.raises(OSError, match="disk gone"):
            for f in replay2.frames():
                seen.append(f.index)
    assert seen == [0, 1] or seen == [1]  # frame 0 may be superseded by 1 at 1000x


def test_read_ahead_prefills_before_the_clock_and_stops_when_closed() -> None:
    produced = []

    def endless() -> Iterator[Frame]:
        for k in itertools.count():
            produced.append(k)
            yield Frame(k * 0.05, k)

    feed = ReadAhead(endless(), buffer=5)
    feed.start()  # returns once the buffer is full
    assert len(produced) >= 5
    item = feed.get(block=False)
    assert item is not None and item[0].index == 0
    feed.close()
    assert not any(t.name == "read-ahead" and t.is_alive() for t in threading.enumerate())
