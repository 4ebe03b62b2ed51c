"""The tracker's value types: the documented defaults of its options, immutability (one
options object and one result are shared by the tracker, the system and the mapper), state
identity across the modules that compare states with ``is``, and a result's defaults."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vslam.slam.frontend import track_types
from vslam.slam.frontend.track_types import TrackerOptions, TrackResult, TrackState


def test_options_defaults_are_the_documented_ones() -> None:
    """Defaults as the class docstring states them: 100 new points a keyframe (ORB-SLAM's
    100), no ratio test in the motion-model search (ORB-SLAM: none), matching the last frame
    by map descriptors (ORB-SLAM), triangulation and far-as-mono on, localisation mode off."""
    o = TrackerOptions()
    assert o.min_new_points == 100
    assert o.motion_model_ratio is None
    assert o.map_descriptors_for_last_frame is True
    assert o.triangulate is True and o.far_as_mono is True
    assert o.localization_only is False


def test_options_and_results_are_immutable_values() -> None:
    """Assigning a field raises; ``dataclasses.replace`` gives a changed copy and leaves the
    original alone; equal fields compare equal and hash equal (options are values)."""
    o = TrackerOptions()
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.localization_only = True  # type: ignore[misc]
    loc = dataclasses.replace(o, localization_only=True)
    assert loc.localization_only and not o.localization_only
    assert dataclasses.replace(loc, localization_only=False) == o
    assert hash(TrackerOptions(min_new_points=50)) == hash(TrackerOptions(min_new_points=50))
    r = TrackResult(np.eye(4), TrackState.OK)
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.keyframe = True  # type: ignore[misc]
    assert not hasattr(r, "__dict__") and not hasattr(o, "__dict__")  # slots: no stray fields


def test_a_result_defaults_to_a_plain_tracked_frame() -> None:
    """Only pose and state given: not a keyframe, no relocalisation, no new map, no inliers,
    no reference keyframe or relative pose, not held; a lost frame has no pose."""
    r = TrackResult(None, TrackState.LOST)
    assert r.T_cw is None and r.state is TrackState.LOST
    assert (r.keyframe, r.relocalized, r.new_map, r.held) == (False, False, False, False)
    assert (r.n_inliers, r.map_ms, r.ref_kf, r.T_c_ref) == (0, 0.0, None, None)


def test_states_round_trip_by_value_and_are_shared_by_the_tracker_module() -> None:
    """The three ORB-SLAM states map to and from their names; the tracker module and the
    front-end package re-export the same classes (``state is TrackState.OK`` holds across
    modules)."""
    assert [s.value for s in TrackState] == ["not_initialized", "ok", "lost"]
    for s in TrackState:
        assert TrackState(s.value) is s
    from vslam.slam import frontend
    from vslam.slam.frontend import tracking

    for name in track_types.__all__:
        assert getattr(tracking, name) is getattr(track_types, name)
        assert getattr(frontend, name) is getattr(track_types, name)
