"""``vslam.io.synthetic.view``: one pinhole view of a hand-made scene (flat ground and sky,
boards placed by the test).

Truth is analytic: pinhole projection of known 3-D points, ray–plane depths of the ground and
of boards, which board is nearer, the documented culling and alpha rules, and 2×2 averages of
textures (what mip mapping must show). Renders are 80×60 px.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslam.camera import StereoCamera
from vslam.errors import SequenceError
from vslam.io.synthetic.scene import GroundLevel, Scene, SkyPlane
from vslam.io.synthetic.view import GROUND_FAR, NEAR, ViewRenderer, _clip_near
from vslam.io.synthetic.world import WorldParams

CAM = StereoCamera(fx=40.0, fy=40.0, cx=39.5, cy=29.5, baseline=0.3, width=80, height=60)
GROUND, SKY = 60, 220  # flat gray levels of the hand-made ground and sky
#: Camera axes (x right, y down, z forward) in the world when looking along world +x.
R_LOOK_X = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _scene(ground: list[GroundLevel] | None = None) -> Scene:
    """Flat ground (one level, uniform gray) under a uniform sky; no quads yet."""
    if ground is None:
        ground = [GroundLevel(0.1, -100.0, -100.0, np.full((2000, 2000), GROUND, np.uint8))]
    sky = SkyPlane(600.0, GroundLevel(20.0, -4000.0, -4000.0, np.full((400, 400), SKY, np.uint8)))
    z3 = np.zeros((0, 3))
    return Scene(WorldParams(), ground, sky, [], [], [], z3, z3.copy(), z3.copy(), z3.copy(),
                 np.zeros(0, bool), np.zeros(0, np.int64), np.zeros(0, np.int64))


def _pose(R_wc: np.ndarray, p: tuple[float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_wc, p
    return T


def _board(scene: Scene, centre: tuple[float, float, float], size: float, tex: np.ndarray,
           two_sided: bool = True, facing_minus_x: bool = True) -> int:
    """Vertical square board in a plane x = const, its textured side facing −x (towards a
    camera looking along +x) unless ``facing_minus_x`` is False."""
    c = np.asarray(centre, dtype=np.float64)
    right = np.array([0.0, -1.0, 0.0]) if facing_minus_x else np.array([0.0, 1.0, 0.0])
    down = np.array([0.0, 0.0, -1.0])
    origin = c - 0.5 * size * (right + down)
    return scene.add_quad(origin, right * size, down * size, tex, two_sided=two_sided)


def _disk(n: int = 200, radius: float = 30.0) -> np.ndarray:
    yy, xx = np.mgrid[0:n, 0:n]
    c = (n - 1) / 2.0
    return np.where(np.hypot(xx - c, yy - c) <= radius, 240, 10).astype(np.uint8)


def test_a_board_centre_lands_at_its_pinhole_projection() -> None:
    """A disk board seen from a rolled, pitched and yawed camera: the bright centroid is at
    K·(R·X + t) of the disk's 3-D centre (to 0.15 px), and the depth there is the board
    plane's ray depth."""
    scene = _scene()
    centre = (6.0, 0.7, 1.8)
    _board(scene, centre, 2.0, _disk())
    R_wc = R_LOOK_X @ Rotation.from_euler("zxy", [3.0, -4.0, 5.0], degrees=True).as_matrix()
    T = _pose(R_wc, (0.0, 0.2, 1.5))
    img, depth = ViewRenderer(scene, CAM).render(T, depth=True)
    assert depth is not None
    pc = R_wc.T @ (np.array(centre) - T[:3, 3])
    u, v = CAM.K[0, 0] * pc[0] / pc[2] + CAM.cx, CAM.K[1, 1] * pc[1] / pc[2] + CAM.cy
    r = 0.3 * CAM.fx / pc[2] + 3  # disk radius 0.3 m on the 2 m board, in px, plus margin
    y0, y1, x0, x1 = int(v - r), int(v + r) + 2, int(u - r), int(u + r) + 2
    roi = img[y0:y1, x0:x1].astype(np.float64)
    wgt = np.clip(roi - 10.0, 0, None)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    assert abs((wgt * xx).sum() / wgt.sum() - u) < 0.15
    assert abs((wgt * yy).sum() / wgt.sum() - v) < 0.15
    # Depth at the nearest pixel: the board plane x = 6 met by that pixel's ray.
    iu, iv = round(u), round(v)
    ray_w = R_wc @ np.array([(iu - CAM.cx) / CAM.fx, (iv - CAM.cy) / CAM.fy, 1.0])
    lam = (centre[0] - T[0, 3]) / ray_w[0]  # camera depth: the ray has unit camera z
    assert depth[iv, iu] == pytest.approx(lam, rel=1e-4)


def test_ground_below_the_horizon_and_sky_above_with_exact_depth() -> None:
    """Level camera 2 m up: row v shows ground at depth h·fy/(v − cy) (flat-ground geometry),
    gray GROUND; rows above the horizon show the sky, gray SKY, at infinite depth."""
    T = _pose(R_LOOK_X, (0.0, 0.0, 2.0))
    img, depth = ViewRenderer(_scene(), CAM).render(T, depth=True)
    assert depth is not None
    rows = np.arange(CAM.height)
    below = rows >= math.ceil(CAM.cy) + 1
    want = 2.0 * CAM.fy / (rows[below] - CAM.cy)
    np.testing.assert_allclose(depth[below], np.repeat(want[:, None], CAM.width, axis=1),
                               rtol=1e-4)
    assert (img[below] == GROUND).all()
    above = rows <= math.floor(CAM.cy) - 1
    assert np.isinf(depth[above]).all()
    # (The 4 rows just above the horizon: see the test below.)
    assert (img[rows <= math.floor(CAM.cy) - 4] == SKY).all()


def test_a_uniform_sky_is_uniform_down_to_the_horizon() -> None:
    """A cloud plane of one gray renders as that gray on every row above the horizon: with a
    level camera 2 m up (horizon at v = cy = 29.5) rows 0–29 are all SKY."""
    img, _ = ViewRenderer(_scene(), CAM).render(_pose(R_LOOK_X, (0.0, 0.0, 2.0)))
    sky_rows = img[: math.floor(CAM.cy) + 1]
    assert (sky_rows == SKY).all(), np.unique(sky_rows)


def test_ground_beyond_ground_far_is_left_out() -> None:
    """Ground farther than GROUND_FAR camera depth is not drawn (the horizon ring's job): from
    0.5 m up, the rows within 0.5·fy/GROUND_FAR px of the horizon are not ground."""
    cam = StereoCamera(fx=4000.0, fy=4000.0, cx=39.5, cy=29.5, baseline=0.3, width=80,
                       height=60)  # 10 px between 200 m and 400 m of ground
    T = _pose(R_LOOK_X, (0.0, 0.0, 0.5))
    _img, depth = ViewRenderer(_scene(), cam).render(T, depth=True)
    assert depth is not None
    col = depth[:, 40]
    d_rows = 0.5 * cam.fy / (np.arange(60) - cam.cy)  # analytic ground depth of each row
    near = (d_rows > 0) & (d_rows < 0.9 * GROUND_FAR)
    far = (d_rows > 1.1 * GROUND_FAR) | (d_rows <= 0)
    assert near.sum() > 10 and far.sum() > 30
    np.testing.assert_allclose(col[near], d_rows[near], rtol=1e-4)
    assert np.isinf(col[far]).all()


def test_the_nearer_board_hides_the_farther_whatever_the_order_added() -> None:
    """Two overlapping boards: the pixels they share show the nearer one's gray and depth,
    whichever was added first (painter's order far to near)."""
    for near_first in (True, False):
        scene = _scene()
        boards = [((4.0, 0.0, 1.5), 2.0, 250), ((8.0, 0.0, 1.5), 6.0, 30)]
        for centre, size, gray in (boards if near_first else boards[::-1]):
            _board(scene, centre, size, np.full((16, 16), gray, np.uint8))
        img, depth = ViewRenderer(scene, CAM).render(_pose(R_LOOK_X, (0.0, 0.0, 1.5)),
                                                     depth=True)
        assert depth is not None
        # Rays through the image centre block meet x = 4 at |y|, |z − 1.5| < 0.5: the near one.
        box = (slice(25, 35), slice(35, 45))
        assert (img[box] == 250).all()
        np.testing.assert_allclose(depth[box], 4.0, rtol=1e-4)
        # The near board spans u = 39.5 ± 10 px (1 m at 4 m), the far one ± 15 px (3 m at
        # 8 m): columns 52–53 (12.5–13.5 px out) see only the far one.
        side = (slice(27, 33), slice(52, 54))
        assert (img[side] == 30).all()
        np.testing.assert_allclose(depth[side], 8.0, rtol=1e-4)


def test_one_sided_boards_are_culled_from_behind() -> None:
    """A one-sided board seen from its back is not drawn (the sky and ground show through);
    the same board two-sided, or facing the camera, is."""
    T = _pose(R_LOOK_X, (0.0, 0.0, 1.5))
    tex = np.full((16, 16), 250, np.uint8)
    centre = (5.0, 0.0, 1.5)
    seen = {}
    for two_sided, facing in ((False, False), (True, False), (False, True)):
        scene = _scene()
        _board(scene, centre, 2.0, tex, two_sided=two_sided, facing_minus_x=facing)
        img, _ = ViewRenderer(scene, CAM).render(T)
        seen[two_sided, facing] = int(img[29, 40]), int(img[31, 40])
    assert seen[False, False] == (SKY, GROUND)
    assert seen[True, False] == (250, 250) and seen[False, True] == (250, 250)


def test_transparent_texels_show_what_is_behind() -> None:
    """A board whose right half is transparent in front of an opaque wall: the left half shows
    the board (gray and depth), the right half the wall behind."""
    scene = _scene()
    _board(scene, (10.0, 0.0, 1.5), 8.0, np.full((16, 16), 30, np.uint8))  # the wall
    tex = np.zeros((32, 32, 2), np.uint8)
    tex[..., 0] = 250
    tex[:, :16, 1] = 255  # texture left half (image left: world +y) opaque
    _board(scene, (5.0, 0.0, 1.5), 2.0, tex)
    img, depth = ViewRenderer(scene, CAM).render(_pose(R_LOOK_X, (0.0, 0.0, 1.5)), depth=True)
    assert depth is not None
    # At 5 m the 2 m board spans u = 39.5 ± 8 px; keep 1.5 px from its edges and middle.
    left, right = (slice(26, 34), slice(33, 38)), (slice(26, 34), slice(42, 46))
    assert (img[left] == 250).all() and (img[right] == 30).all()
    np.testing.assert_allclose(depth[left], 5.0, rtol=1e-4)
    np.testing.assert_allclose(depth[right], 10.0, rtol=1e-4)


def test_far_quads_are_mip_mapped_not_aliased() -> None:
    """A 1-texel checkerboard (0/255) board seen at about 16 texels per pixel renders as its
    average gray (~128), as area-averaged mip levels must; sampling the full-resolution
    texture would give 0/255 speckle."""
    yy, xx = np.mgrid[0:256, 0:256]
    checker = np.where((yy + xx) % 2 == 0, 255, 0).astype(np.uint8)
    scene = _scene()
    _board(scene, (10.0, 0.0, 1.5), 4.0, checker)  # 16 px on screen for 256 texels
    img, _ = ViewRenderer(scene, CAM).render(_pose(R_LOOK_X, (0.0, 0.0, 1.5)))
    inner = img[24:35, 34:45].astype(int)
    assert np.abs(inner - 127.5).max() <= 3


def test_ground_texture_level_follows_the_footprint() -> None:
    """Three ground levels of distinct grays (fine 40, 80, coarse 120): near rows, whose pixel
    footprint (≈ depth/f m) is below the fine texel, show the fine level; rows near the
    horizon, with footprints of metres, the coarsest; the level only coarsens upwards, and
    no row whose footprint is twice the fine texel or more uses it (that would alias)."""
    levels = [GroundLevel(0.1 * 2**k, -200.0, -200.0,
                          np.full((int(400 / (0.1 * 2**k)),) * 2, g, np.uint8))
              for k, g in enumerate((40, 80, 120))]
    T = _pose(R_LOOK_X, (0.0, 0.0, 2.0))
    img, _ = ViewRenderer(_scene(levels), CAM).render(T)
    col = img[31:, 40].astype(int)  # rows below the horizon, top to bottom
    # Bottom row: depth 2·40/29.5 = 2.7 m, footprint 0.07 m < 0.1 m → fine level.
    assert col[-1] == 40
    # Row cy + 1.5: depth 53 m, footprint 1.3 m lateral → far beyond the 0.4 m coarsest texel.
    assert col[0] == 120
    assert (np.diff(col) <= 0).all()  # gray never rises towards the bottom: finer downwards
    assert set(col.tolist()) <= {40, 80, 120}
    footprint = 2.0 / (np.arange(31, CAM.height) - CAM.cy)  # depth / fx = h / (v − cy)
    assert (col[footprint >= 0.2] != 40).all()


def test_quads_added_after_construction_are_drawn() -> None:
    """The renderer re-reads the scene when quads were added since it was built."""
    scene = _scene()
    view = ViewRenderer(scene, CAM)
    T = _pose(R_LOOK_X, (0.0, 0.0, 1.5))
    before, _ = view.render(T)
    assert int(before[29, 40]) == SKY
    _board(scene, (5.0, 0.0, 1.5), 2.0, np.full((16, 16), 250, np.uint8))
    after, d = view.render(T, depth=True)
    assert int(after[29, 40]) == 250 and d is not None and d[29, 40] == pytest.approx(5.0,
                                                                                      rel=1e-4)


@pytest.mark.parametrize("pose", [np.eye(3), np.full((4, 4), np.nan),
                                  np.vstack([np.eye(4)[:3], [np.inf, 0, 0, 1]])])
def test_bad_poses_are_refused(pose: np.ndarray) -> None:
    """A pose that is not a finite 4×4 matrix is a SequenceError, not a garbage image."""
    with pytest.raises(SequenceError, match="finite 4x4"):
        ViewRenderer(_scene(), CAM).render(pose)


def test_depth_only_when_asked() -> None:
    """Without depth=True the second result is None."""
    _img, depth = ViewRenderer(_scene(), CAM).render(_pose(R_LOOK_X, (0.0, 0.0, 2.0)))
    assert depth is None


def test_clip_near_cuts_a_polygon_at_the_near_plane() -> None:
    """Sutherland–Hodgman against z ≥ NEAR, hand-computed: a square from z = −1 to 3 keeps its
    far edge and gains the two edge crossings at z = NEAR (y = −1 + 2·(NEAR+1)/4)."""
    poly = np.array([[-1.0, -1.0, -1.0], [1.0, -1.0, -1.0], [1.0, 1.0, 3.0], [-1.0, 1.0, 3.0]])
    y = -1.0 + 2.0 * (NEAR + 1.0) / 4.0
    np.testing.assert_allclose(_clip_near(poly, NEAR), [[1.0, y, NEAR], [1.0, 1.0, 3.0],
                                                       [-1.0, 1.0, 3.0], [-1.0, y, NEAR]],
                               atol=1e-12)
    ahead = poly + np.array([0.0, 0.0, 2.0])  # all in front: unchanged
    np.testing.assert_array_equal(_clip_near(ahead, NEAR), ahead)
    assert _clip_near(poly - np.array([0.0, 0.0, 4.0]), NEAR).shape == (0, 3)  # all behind


def test_a_board_through_the_camera_plane_is_drawn_where_in_front() -> None:
    """A wall running past the camera (most of it behind the image plane) is clipped at the
    near plane and drawn with its analytic depth: the wall y = 1 seen looking along +x, at
    depth 1/|ray_y| where rays head for +y."""
    scene = _scene()
    o = np.array([-20.0, 1.0, 4.0])
    scene.add_quad(o, np.array([40.0, 0.0, 0.0]), np.array([0.0, 0.0, -4.0]),
                   np.full((16, 64), 250, np.uint8), two_sided=True)
    T = _pose(R_LOOK_X, (0.0, 0.0, 1.5))
    img, depth = ViewRenderer(scene, CAM).render(T, depth=True)
    assert depth is not None
    vv, uu = np.mgrid[0:60, 0:80]
    ray_y = -(uu - CAM.cx) / CAM.fx  # world y of the ray at unit depth (camera x = −world y)
    ray_z = -(vv - CAM.cy) / CAM.fy
    with np.errstate(divide="ignore"):
        lam = np.where(ray_y > 0, 1.0 / ray_y, np.inf)
    hit_z = 1.5 + lam * ray_z
    on = np.isfinite(lam) & (lam < 19.0) & (hit_z > 0.2) & (hit_z < 3.8) & (uu < 36)
    assert on.sum() > 300
    assert (img[on] == 250).all()
    np.testing.assert_allclose(depth[on], lam[on], rtol=1e-4)
