"""vslam.slam.exports.lazy_getattr: a name resolves from its submodule on first use, an
unknown name is an AttributeError naming the package, and the sub-packages' public names
resolve to the defining modules' objects."""

from __future__ import annotations

import pytest

from vslam.slam.exports import lazy_getattr


def test_names_resolve_from_their_submodule() -> None:
    import vslam.slam.geometry as geometry

    hook = lazy_getattr("vslam.slam", {"invert": "geometry"})
    assert hook("invert") is geometry.invert
    with pytest.raises(AttributeError, match=r"module 'vslam\.slam' has no attribute 'nope'"):
        hook("nope")


def test_sub_package_tops_export_the_defining_objects() -> None:
    from vslam.slam import backend, frontend, places
    from vslam.slam.backend.local_ba import bundle_adjust
    from vslam.slam.frontend.tracking import Tracker
    from vslam.slam.places.vocabulary import Vocabulary

    assert backend.bundle_adjust is bundle_adjust
    assert frontend.Tracker is Tracker
    assert places.Vocabulary is Vocabulary
    with pytest.raises(AttributeError):
        _ = frontend.not_a_name
