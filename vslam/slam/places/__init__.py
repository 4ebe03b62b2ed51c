"""vslam.slam.places: recognising a place seen before — the ORB vocabulary, the
bag-of-words place index, loop detection and geometric verification, and loop closing
(pose-graph correction, then a global bundle adjustment).

Names are exported lazily (see :mod:`vslam.exports`): importing the package is cheap.
"""

from __future__ import annotations

from vslam.exports import lazy_getattr

_LAZY = {
    "EssentialGraph": "loop_correction",
    "LoopClosedEvent": "loop_closing",
    "LoopCloser": "loop_closing",
    "LoopClosingParams": "loop_closing",
    "LoopConsistency": "loop_verify",
    "LoopKeyframe": "loop_verify",
    "LoopVerification": "loop_verify",
    "LoopVerifyError": "se3_ransac",
    "LoopVerifyParams": "loop_verify",
    "estimate_se3_ransac": "se3_ransac",
    "verify_loop": "loop_verify",
    "PlaceIndex": "place_index",
    "PlaceIndexError": "vocabulary",
    "BowVector": "vocabulary",
    "Vocabulary": "vocabulary",
    "bow_score": "vocabulary",
    "descriptors_from_sequences": "vocabulary",
}

__all__ = [
    "BowVector",
    "EssentialGraph",
    "LoopClosedEvent",
    "LoopCloser",
    "LoopClosingParams",
    "LoopConsistency",
    "LoopKeyframe",
    "LoopVerification",
    "LoopVerifyError",
    "LoopVerifyParams",
    "PlaceIndex",
    "PlaceIndexError",
    "Vocabulary",
    "bow_score",
    "descriptors_from_sequences",
    "estimate_se3_ransac",
    "verify_loop",
]

__getattr__ = lazy_getattr(__name__, _LAZY)
