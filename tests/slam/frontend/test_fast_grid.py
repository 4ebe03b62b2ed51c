"""The empty cells' minThFAST search finds exactly the corners of each cell's window searched
on its own (ORB-SLAM's per-cell FAST: 35 px cells + 3 px margins, clipped at the search
rectangle, iniThFAST corners only when the window has any), on real and synthetic levels."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from vslam.slam.frontend.fast_grid import LevelGrid, fast_corners
from vslam.slam.frontend.features import build_pyramid

BORDER = 16  # the extractor's search border (EDGE_THRESHOLD - 3)


def per_window(roi: np.ndarray, grid: LevelGrid, weak: np.ndarray, ini: int, min_th: int
               ) -> list[tuple[int, int, float]]:
    """The definition: FAST at minTh on each empty cell's window alone (35 px + 3 px margins),
    keeping only its iniTh corners when it has any; cell order, raster order inside."""
    out: list[tuple[int, int, float]] = []
    for c in weak.tolist():
        i, j = divmod(c, grid.n_cell_cols)
        y0, x0 = i * grid.cell_h, j * grid.cell_w
        if y0 >= roi.shape[0] - 3 or x0 >= roi.shape[1] - 6:
            continue
        y1 = min(y0 + grid.cell_h + 6, roi.shape[0])
        x1 = min(x0 + grid.cell_w + 6, roi.shape[1])
        kps = cv2.FastFeatureDetector_create(min_th, True).detect(
            np.ascontiguousarray(roi[y0:y1, x0:x1]))
        found = [(round(k.pt[0]) + x0, round(k.pt[1]) + y0, k.response) for k in kps]
        if found and max(f[2] for f in found) >= ini:
            found = [f for f in found if f[2] >= ini]
        out.extend(found)
    return out


def check_level(level: np.ndarray, ini: int, min_th: int, rng: np.random.Generator) -> int:
    """Compare on every cell and on random subsets of cells; returns the corners compared."""
    grid = LevelGrid.for_level(level.shape[0], level.shape[1], BORDER)
    roi = level[BORDER : grid.rows - BORDER, BORDER : grid.cols - BORDER]
    n = 0
    subsets = [np.arange(grid.n_cells)] + [
        np.flatnonzero(rng.random(grid.n_cells) < 0.4) for _ in range(3)
    ]
    for weak in subsets:
        x, y, resp = grid._per_cell(roi, weak.astype(np.int64), ini, min_th)
        got = list(zip(x.tolist(), y.tolist(), resp.tolist(), strict=True))
        assert got == per_window(roi, grid, weak, ini, min_th)
        n += len(got)
    return n


@pytest.mark.shared
@pytest.mark.parametrize(
    "image",
    ["kitti_clip/sequences/90/image_0/000000.png",
     "euroc_v101_start/mav0/cam0/data/1403715273262142976.png"],
)
def test_empty_cell_search_equals_each_window_alone_on_real_levels(
    shared_data: Path, image: str
) -> None:
    path = shared_data / image
    if not path.exists():  # the EuRoC span's first frame name
        path = sorted((shared_data / "euroc_v101_start/mav0/cam0/data").glob("*.png"))[0]
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    rng = np.random.default_rng(3)
    n = sum(check_level(lv, 20, 7, rng) for lv in build_pyramid(img, 1.2, 8)[:6])
    assert n > 1000  # real work was compared


def test_empty_cell_search_equals_each_window_alone_on_noise() -> None:
    """Dense corners everywhere (noise at several contrasts), where a search across window
    borders would suppress corners on the windows' outermost rows and columns."""
    rng = np.random.default_rng(11)
    for contrast in (8, 30, 90):
        img = np.clip(128 + contrast * rng.standard_normal((260, 340)), 0, 255).astype(np.uint8)
        img = cv2.GaussianBlur(img, (3, 3), 0.8)
        assert check_level(img, 20, 7, rng) > 200


def test_fast_corners_reads_opencvs_corners() -> None:
    img = np.zeros((40, 40), dtype=np.uint8)
    img[18:22, 18:22] = 255
    x, y, resp = fast_corners(img, 20)
    ref = cv2.FastFeatureDetector_create(20, True).detect(img)
    assert sorted(zip(x.tolist(), y.tolist(), strict=True)) == sorted(
        (round(k.pt[0]), round(k.pt[1])) for k in ref)
    assert np.all(resp > 0)
