"""Tracking's hot spots against inputs and outputs recorded from the code before issue 19.

``search_by_projection`` (constant-velocity, local-map and fuse calls) and ``optimize_pose``
were recorded on a 752×480 / 2,000-feature planar-corridor run by
``.venv/bin/python tests/slam/frontend/test_matching_recorded.py --record`` at commit faa043f
(before the tracking speed-up): a faster implementation must give exactly these matches, and
the same inlier sets with poses equal to 1e-9.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from vslam.camera import StereoCamera
from vslam.slam.frontend.matching import search_by_projection
from vslam.slam.frontend.pose_opt import optimize_pose

DATA = Path(__file__).with_name("data")
SEARCH_REF = DATA / "search_by_projection_reference.npz"
POSE_REF = DATA / "optimize_pose_reference.npz"
SEARCH_ARRAYS = ("feat_xy", "feat_octave", "feat_desc", "uv", "radius", "desc", "min_level",
                 "max_level")
SEARCH_OPTIONAL = ("feat_free", "feat_u_right", "u_right")
CAMERA_FIELDS = ("fx", "fy", "cx", "cy", "baseline", "width", "height")
N_PER_KIND = {"motion": 2, "local_map": 2, "fuse": 1}
N_POSE = 6


def _cases(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """The recorded calls of one file as {case: {name: array}}."""
    ref = np.load(path)
    out: dict[str, dict[str, np.ndarray]] = {}
    for key in ref.files:
        case, name = key.split("/", 1)
        out.setdefault(case, {})[name] = ref[key]
    return out


def _search_call(c: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
    """Re-run one recorded search_by_projection call."""
    kw: dict[str, Any] = {k: c[k] for k in SEARCH_OPTIONAL if k in c}
    ratio = float(c["ratio"]) if "ratio" in c else None
    return search_by_projection(*(c[k] for k in SEARCH_ARRAYS), th=int(c["th"]), ratio=ratio,
                                ratio_any_level=bool(c["ratio_any_level"]), **kw)


def _pose_call(c: dict[str, np.ndarray]) -> Any:
    """Re-run one recorded optimize_pose call."""
    cam = StereoCamera(*(float(v) for v in c["camera"][:5]), int(c["camera"][5]),
                       int(c["camera"][6]))
    return optimize_pose(c["T_in"], c["points_w"], c["obs"], c["inv_sigma2"], cam)


@pytest.mark.parametrize("case", sorted(_cases(SEARCH_REF)) if SEARCH_REF.is_file() else [])
def test_search_by_projection_equals_recorded(case: str) -> None:
    """Same (point, feature, distance) triples, in the same order, as before the speed-up."""
    c = _cases(SEARCH_REF)[case]
    pi, fi, d = _search_call(c)
    assert c["out_pi"].size > 20  # a real case, not an empty one
    np.testing.assert_array_equal(pi, c["out_pi"])
    np.testing.assert_array_equal(fi, c["out_fi"])
    np.testing.assert_array_equal(d, c["out_d"])


@pytest.mark.parametrize("case", sorted(_cases(POSE_REF)) if POSE_REF.is_file() else [])
def test_optimize_pose_equals_recorded(case: str) -> None:
    """Same inlier set and a pose equal to 1e-9 as before the speed-up."""
    c = _cases(POSE_REF)[case]
    res = _pose_call(c)
    assert c["out_inliers"].sum() > 50
    np.testing.assert_array_equal(res.inliers, c["out_inliers"])
    np.testing.assert_allclose(res.T_cw, c["out_T"], rtol=0, atol=1e-9)


def test_recorded_references_cover_every_call_kind() -> None:
    """The recording holds the search kinds tracking and fusion use, and several poses."""
    kinds = {k.rsplit("_", 1)[0] for k in _cases(SEARCH_REF)}
    assert kinds == set(N_PER_KIND)
    assert len(_cases(POSE_REF)) == N_POSE


# --- recording -----------------------------------------------------------------------------


def _record_run() -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Run SLAM on the corridor with the hot functions wrapped; keep some calls of each kind."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
    import vslam.slam.backend.local_mapping as lm
    import vslam.slam.frontend.local_map as lmap
    import vslam.slam.frontend.motion_model as mm
    import vslam.slam.frontend.pose_opt as po
    from tests.support.slam_planar_world import PlanarCorridor
    from vslam.slam.backend.local_mapping import LocalMappingOptions
    from vslam.slam.settings import Settings, apply_overrides
    from vslam.slam.system import Slam

    calls: dict[str, list[dict[str, np.ndarray]]] = {k: [] for k in N_PER_KIND}
    poses: list[dict[str, np.ndarray]] = []
    orig_search, orig_pose = search_by_projection, po.optimize_pose

    def wrap(kind: str) -> Any:
        def rec(*args: Any, **kw: Any) -> Any:
            out = orig_search(*args, **kw)
            if out[0].size > 20:
                c = {k: np.asarray(v).copy() for k, v in zip(SEARCH_ARRAYS, args, strict=True)}
                c.update({k: np.asarray(kw[k]).copy() for k in SEARCH_OPTIONAL
                          if kw.get(k) is not None})
                c["th"] = np.asarray(kw.get("th", 100))
                if kw.get("ratio") is not None:
                    c["ratio"] = np.asarray(kw["ratio"])
                c["ratio_any_level"] = np.asarray(bool(kw.get("ratio_any_level", False)))
                c.update(out_pi=out[0], out_fi=out[1], out_d=out[2])
                calls[kind].append(c)
            return out
        return rec

    def rec_pose(T: Any, pw: Any, obs: Any, info: Any, cam: StereoCamera, **kw: Any) -> Any:
        assert not kw
        out = orig_pose(T, pw, obs, info, cam)
        cam_row = np.array([getattr(cam, k) for k in CAMERA_FIELDS], np.float64)
        poses.append({"T_in": np.array(T), "points_w": np.array(pw), "obs": np.array(obs),
                      "inv_sigma2": np.array(info), "camera": cam_row,
                      "out_T": out.T_cw, "out_inliers": out.inliers})
        return out

    mm.search_by_projection = wrap("motion")
    lmap.search_by_projection = wrap("local_map")
    lm.search_by_projection = wrap("fuse")
    po.optimize_pose = rec_pose
    seq = PlanarCorridor(n=40, step=0.15, seed=0, length=40.0)
    settings = apply_overrides(Settings(), ["ORBextractor.nFeatures=2000"])
    slam = Slam(settings, seq.camera, mapping_options=LocalMappingOptions(threaded=False))
    for f in seq.frames():
        slam.track(f)
    slam.close()
    search: dict[str, np.ndarray] = {}
    for kind, n in N_PER_KIND.items():
        got = calls[kind]
        for j, i in enumerate(np.linspace(0, len(got) - 1, n).round().astype(int)):
            search.update({f"{kind}_{j}/{k}": v for k, v in got[i].items()})
    pose: dict[str, np.ndarray] = {}
    big = [p for p in poses if p["out_inliers"].sum() > 50]
    for j, i in enumerate(np.linspace(0, len(big) - 1, N_POSE).round().astype(int)):
        pose.update({f"pose_{j}/{k}": v for k, v in big[i].items()})
    return search, pose


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        sys.exit("usage: test_matching_recorded.py --record   (rewrites the recorded references)")
    s, p = _record_run()
    DATA.mkdir(exist_ok=True)
    np.savez_compressed(SEARCH_REF, **s)
    np.savez_compressed(POSE_REF, **p)
