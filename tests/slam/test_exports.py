"""vslam.slam.exports (kept for older imports) is :mod:`vslam.exports`' hook, and the SLAM rooms'
package tops export the defining modules' objects through it."""

from __future__ import annotations

import pytest

import vslam.exports
from vslam.slam.exports import lazy_getattr


def test_old_import_path_is_the_same_hook() -> None:
    """Code written against ``vslam.slam.exports`` gets the very function now in vslam.exports."""
    assert lazy_getattr is vslam.exports.lazy_getattr


def test_names_resolve_from_their_submodule() -> None:
    """A hook over ``vslam.slam`` resolves a name from the submodule its table names."""
    import vslam.slam.geometry as geometry

    hook = lazy_getattr("vslam.slam", {"invert": "geometry"})
    assert hook("invert") is geometry.invert
    with pytest.raises(AttributeError, match=r"module 'vslam\.slam' has no attribute 'nope'"):
        hook("nope")


def test_sub_package_tops_export_the_defining_objects() -> None:
    """``vslam.slam`` and its three rooms give the defining modules' objects."""
    import vslam.slam
    from vslam.slam import backend, frontend, places
    from vslam.slam.backend.local_ba import bundle_adjust
    from vslam.slam.frontend.tracking import Tracker
    from vslam.slam.places.vocabulary import Vocabulary
    from vslam.slam.run import run_slam

    assert backend.bundle_adjust is bundle_adjust
    assert frontend.Tracker is Tracker
    assert places.Vocabulary is Vocabulary
    assert vslam.slam.run_slam is run_slam
    with pytest.raises(AttributeError):
        _ = frontend.not_a_name
