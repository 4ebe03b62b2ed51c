"""The start-up warm-up loads the very kernel signatures tracking calls (issue 19): a frame
after it compiles or loads nothing new, so the warm-up's cost is not paid twice."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

_CHILD = textwrap.dedent('''
    import json, sys
    import numba
    from vslam.slam.frontend import features, orb_kernels, track_kernels
    KERNELS = {
        "centroid_moments": orb_kernels.centroid_moments,
        "rbrief_bits": orb_kernels.rbrief_bits,
        "quadtree_levels": orb_kernels.quadtree_levels,
        "pose_levenberg_marquardt": track_kernels.pose_levenberg_marquardt,
        "projection_best_matches": track_kernels.projection_best_matches,
        "sad_curves": track_kernels.sad_curves,
        "stereo_best_hamming": track_kernels.stereo_best_hamming,
    }
    def sigs():
        return {k: sorted(map(str, f.signatures)) for k, f in KERNELS.items()}
    if __name__ == "__main__":
        features.start_kernel_warmup().join()
        warm = sigs()
        from vslam.io import open_sequence
        from vslam.slam.settings import Settings
        from vslam.slam.system import Slam
        with open_sequence(sys.argv[1]) as seq:
            slam = Slam(Settings(), seq.camera)
            tracked = 0
            for i, frame in enumerate(seq):
                tracked += slam.track(frame) is not None
                if i == 5:
                    break
            slam.close()
        print(json.dumps({"warm": warm, "after": sigs(), "tracked": tracked}))
''')


@pytest.mark.shared
def test_tracking_after_the_warm_up_needs_no_other_kernel_signature(
    tmp_path: Path, shared_data: Path
) -> None:
    script = tmp_path / "child.py"
    script.write_text(_CHILD)
    proc = subprocess.run(
        [sys.executable, str(script), f"kitti:{shared_data / 'kitti_clip'}#90"],
        capture_output=True, text=True, check=True,
    )
    out = json.loads(proc.stdout.splitlines()[-1])
    assert out["tracked"] == 6  # the frames really went through extraction and tracking
    for name, warm in out["warm"].items():
        assert len(warm) == 1, name  # the warm-up loaded each kernel
        assert out["after"][name] == warm, name  # and tracking called no other signature
