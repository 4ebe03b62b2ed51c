"""ORB-SLAM's numeric thresholds, named once: χ² gates, descriptor distances, tracking rules.

Every value is the one the SLAM code used before it was named here (behaviour unchanged);
the comment says what ORB-SLAM3 uses it for, or says "ours" where the number is this
project's choice. The χ² gates are ``scipy.stats.chi2.ppf(p, dof)`` at the rounding ORB-SLAM
writes them with (tests/slam/test_constants.py checks them against scipy).
"""

from __future__ import annotations

# ---------------------------------------------------------------- χ² gates (pixels² / σ²)
#: χ²(0.95, 1 dof): epipolar-line distance test of two-view triangulation (ORB-SLAM: 3.84).
CHI2_1DOF_95 = 3.84
#: χ²(0.95, 2 dof): a monocular (u, v) observation is an inlier (pose and bundle adjustment).
CHI2_MONO_95 = 5.991
#: χ²(0.95, 3 dof): a stereo (u_l, v, u_r) observation is an inlier (pose and bundle adjustment).
CHI2_STEREO_95 = 7.815
#: χ²(0.99, 2 dof): Sim(3)/SE(3) RANSAC inlier test of loop verification (ORB-SLAM: 9.210).
CHI2_MONO_99 = 9.21
#: χ²(0.95, 2 dof) as ORB-SLAM's map-point fusion writes it (5.99, monocular).
CHI2_MONO_95_FUSE = 5.99
#: χ²(0.95, 3 dof) as ORB-SLAM's triangulation and fusion write it (7.8, stereo).
CHI2_STEREO_95_FUSE = 7.8

# ---------------------------------------------------------------- descriptor distances
#: Hamming distance a projection-search match must be under (ORB-SLAM's ``TH_HIGH``).
TH_HIGH = 100
#: Hamming distance a descriptor (BoW-like) match must be under (ORB-SLAM's ``TH_LOW``).
TH_LOW = 50
#: Bins of the rotation-consistency histogram; the three strongest are kept (ORB-SLAM).
HISTO_LENGTH = 30

# ---------------------------------------------------------------- tracking: frames
#: Keypoints a stereo frame needs to initialise a map (ORB-SLAM: ``N > 500``).
MIN_INIT_FEATURES = 500
#: Stereo points (with depth) a frame needs to initialise a map (ours).
MIN_INIT_DEPTH_POINTS = 50
#: Frames with fewer features are treated as blank, no tracking attempted (ours).
MIN_TRACK_FEATURES = 30
#: Keyframe/relocalisation window in frames when the settings give no frame rate
#: (``Camera.fps: 0``), whatever the sequence's rate (ours; ORB-SLAM3 uses fps frames).
DEFAULT_MAX_FRAMES = 10

# ---------------------------------------------------------------- tracking: motion model
#: Projection-search radius (px at octave 0) of the constant-velocity model (ORB-SLAM stereo: 7).
MOTION_MODEL_RADIUS = 7.0
#: The radius of the second search when the first found too few (ORB-SLAM: 2·th).
MOTION_MODEL_RADIUS_WIDE = 14.0
#: Matches the motion-model search needs before the pose is optimised (ORB-SLAM: 20).
MOTION_MODEL_MIN_MATCHES = 20
#: Pose inliers that accept a frame-to-frame or reference-keyframe pose (ORB-SLAM: 10).
MIN_POSE_INLIERS = 10
#: Octaves above/below the last frame's searched when the camera neither moves forward nor back.
OCTAVE_WINDOW = 1
#: Upper octave bound that means "any coarser level" in a forward-motion search.
ANY_OCTAVE = 99

# ---------------------------------------------------------------- tracking: descriptor fallback
#: Descriptor matches the reference-keyframe/last-frame fallback needs (ORB-SLAM: 15).
MIN_DESCRIPTOR_MATCHES = 15
#: Nearest/second-nearest ratio of the reference-keyframe match (ORB-SLAM's SearchByBoW: 0.7).
REFERENCE_RATIO = 0.7

# ---------------------------------------------------------------- tracking: local map
#: Local keyframes (observers of the frame's points plus neighbours) kept at most (ORB-SLAM: 80).
MAX_LOCAL_KEYFRAMES = 80
#: Best covisible keyframes looked at per keyframe (local map and relocalisation; ORB-SLAM: 10).
COVISIBLE_NEIGHBOURS = 10
#: Local-map search radius factor in normal tracking (ORB-SLAM stereo: th = 1).
LOCAL_MAP_RADIUS = 1.0
#: Local-map search radius factor just after a relocalisation (ORB-SLAM: th = 5).
LOCAL_MAP_RADIUS_RELOC = 5.0
#: Frames after a relocalisation searched with the wide radius, no motion model (ORB-SLAM: 2).
RELOC_WIDE_SEARCH_FRAMES = 2
#: Viewing cosine above which the narrow radius is used (ORB-SLAM's RadiusByViewingCos: 0.998).
VIEW_COS_NARROW = 0.998
#: Radius multipliers for a head-on and an oblique view (ORB-SLAM: 2.5 and 4.0).
RADIUS_NARROW, RADIUS_WIDE = 2.5, 4.0
#: Smallest viewing cosine to the point's mean normal (ORB-SLAM's isInFrustum: 0.5, 60°).
MIN_VIEW_COS = 0.5
#: Scale-invariance distance band of a map point (ORB-SLAM: 0.8·dmin … 1.2·dmax).
MIN_DIST_FACTOR, MAX_DIST_FACTOR = 0.8, 1.2
#: Ratio test of the local-map projection search (ORB-SLAM's SearchByProjection: 0.8).
LOCAL_MAP_RATIO = 0.8
#: Inliers (all matches) to keep tracking after the local map (ORB-SLAM: 30).
TRACK_LOCAL_MIN_INLIERS = 30
#: Inliers needed within ``max_frames`` of a relocalisation, and to accept one (ORB-SLAM: 50).
RELOC_MIN_INLIERS = 50

# ---------------------------------------------------------------- tracking: relocalisation
#: Ratio test of the relocalisation descriptor match (ORB-SLAM: 0.75).
RELOC_RATIO = 0.75
#: Ratio test of the brute-force candidate votes without a vocabulary (ours).
RELOC_CANDIDATE_RATIO = 0.9
#: Candidate keyframes tried from brute-force votes (ours).
RELOC_MAX_CANDIDATES = 5
#: EPnP RANSAC iterations of relocalisation (ORB-SLAM's PnPsolver: 300).
PNP_ITERATIONS = 300
#: EPnP RANSAC reprojection error (px; ORB-SLAM: √5.991 σ, ours a fixed 4 px).
PNP_REPROJECTION_PX = 4.0
#: EPnP RANSAC confidence (ORB-SLAM: 0.99).
PNP_CONFIDENCE = 0.99

# ---------------------------------------------------------------- keyframe decision (stereo)
#: Close points tracked below which a keyframe may be needed (ORB-SLAM's bNeedToInsertClose: 100).
KF_CLOSE_TRACKED_MAX = 100
#: Close points untracked above which a keyframe may be needed (ORB-SLAM: 70).
KF_CLOSE_UNTRACKED_MIN = 70
#: Inlier ratio to the reference keyframe's points that asks for a keyframe (ORB-SLAM stereo: 0.75).
KF_REF_RATIO = 0.75
#: The same ratio while the map has fewer than two keyframes (ORB-SLAM: 0.4).
KF_REF_RATIO_FIRST = 0.4
#: Inlier ratio below which a keyframe is inserted whatever the mapper does (ORB-SLAM: 0.25).
KF_REF_RATIO_LOW = 0.25
#: Inliers a new keyframe needs, at least (ORB-SLAM: 15).
KF_MIN_INLIERS = 15
#: Observations a reference point needs to count, with ≤ 2 / more keyframes (ORB-SLAM: 2 / 3).
KF_MIN_OBS_FEW, KF_MIN_OBS = 2, 3
