"""``vslam.io.synthetic.scene``: what a built scene is (levels, quads as arrays) and the mip
storage format of its textures.

Truth: hand-computed extents, corners and normals of axis-aligned quads; numpy block means for
the area-averaged mip levels; the documented padded gray+alpha layout.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from vslam.io.synthetic.scene import GroundLevel, Scene, SceneObject, SkyPlane, pyramid
from vslam.io.synthetic.world import WorldParams


def _empty_scene() -> Scene:
    """A scene with one flat ground level, a flat sky and no quads (nothing generated)."""
    ground = [GroundLevel(0.5, -2.0, -1.0, np.full((4, 8), 90, np.uint8))]
    sky = SkyPlane(600.0, GroundLevel(10.0, -50.0, -50.0, np.full((10, 10), 200, np.uint8)))
    z3 = np.zeros((0, 3))
    return Scene(WorldParams(), ground, sky, [], [], [], z3, z3.copy(), z3.copy(), z3.copy(),
                 np.zeros(0, bool), np.zeros(0, np.int64), np.zeros(0, np.int64))


def test_ground_level_extent_from_corner_texel_size_and_shape() -> None:
    """extent = (x0, y0, x0 + cols·res, y0 + rows·res): a 4×8 image of 0.5 m texels from
    (−2, −1) spans x −2…2 and y −1…1 (columns run along x, rows along y)."""
    lv = GroundLevel(0.5, -2.0, -1.0, np.zeros((4, 8), np.uint8))
    assert lv.extent == (-2.0, -1.0, 2.0, 1.0)


def test_add_quad_stores_geometry_normal_and_a_marker_object() -> None:
    """add_quad appends origin/edges, the unit normal v × u (the side the texture is seen
    from), a one-quad object centred on the quad, and the texture; returns its index."""
    scene = _empty_scene()
    # A 2 m × 1 m board in the plane y = 3: u along +x, v down (−z); seen from −y.
    i0 = scene.add_quad(np.array([1.0, 3.0, 2.0]), np.array([2.0, 0.0, 0.0]),
                        np.array([0.0, 0.0, -1.0]), np.full((16, 32), 77, np.uint8),
                        two_sided=False, kind="board")
    i1 = scene.add_quad(np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0]),
                        np.array([0.0, 0.0, -1.0]), np.full((8, 8), 10, np.uint8))
    assert (i0, i1, scene.n_quads) == (0, 1, 2)
    # (0,0,−1) × (2,0,0) = (0, −2, 0) → unit (0, −1, 0); (0,0,−1) × (0,1,0) = (1, 0, 0).
    np.testing.assert_allclose(scene.normal, [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0]], atol=1e-15)
    np.testing.assert_allclose(scene.center[0], [2.0, 3.0, 1.5])
    assert scene.two_sided.tolist() == [False, True]
    assert scene.texture.tolist() == [0, 1] and scene.obj.tolist() == [0, 1]
    assert scene.objects[0] == SceneObject("board", 2.0, 3.0, 0.0, (0.0, 0.0, 3.0), 0, 1)
    assert scene.objects[1].kind == "marker"
    # The object's centre height is half its size: the quad centre's height.
    np.testing.assert_allclose(scene.obj_center, [[2.0, 3.0, 1.5], [0.0, 0.5, 0.5]])
    assert scene.textures[0][0].shape == (16, 32) and scene.texture_alpha == [False, False]


def test_corners_are_in_texture_order() -> None:
    """corners(): top-left (origin), top-right (+u), bottom-right (+u+v), bottom-left (+v)."""
    scene = _empty_scene()
    scene.add_quad(np.array([1.0, 3.0, 2.0]), np.array([2.0, 0.0, 0.0]),
                   np.array([0.0, 0.0, -1.0]), np.zeros((8, 8), np.uint8))
    np.testing.assert_allclose(scene.corners()[0], [[1.0, 3.0, 2.0], [3.0, 3.0, 2.0],
                                                    [3.0, 3.0, 1.0], [1.0, 3.0, 1.0]])
    assert scene.corners().shape == (1, 4, 3)


def test_opaque_pyramid_halves_by_area_averaging_down_to_a_few_texels() -> None:
    """Gray textures: level k+1 is the 2×2 block mean of level k (edges to edges, no half-texel
    shift), sizes ceil(n/2), stopping at the first level under 8 texels a side."""
    rng = np.random.default_rng(3)
    tex = rng.integers(0, 256, (64, 96), dtype=np.uint8)
    levels, alpha = pyramid(tex)
    assert alpha is False
    assert [lv.shape for lv in levels] == [(64, 96), (32, 48), (16, 24), (8, 12), (4, 6)]
    np.testing.assert_array_equal(levels[0], tex)
    for fine, coarse in itertools.pairwise(levels):
        h, w = coarse.shape
        mean = fine.astype(np.float64).reshape(h, 2, w, 2).mean(axis=(1, 3))
        assert np.abs(coarse - mean).max() <= 0.5 + 1e-9  # rounding only
    # Odd sizes round up: 9 → 5 → (stop, 5 < 8).
    assert [lv.shape for lv in pyramid(np.zeros((9, 20), np.uint8))[0]] == [(9, 20), (5, 10)]


def test_nearly_opaque_alpha_and_single_channel_are_stored_as_gray() -> None:
    """A gray+alpha texture with alpha ≥ 250 everywhere, or an (h, w, 1) one, is opaque and
    kept as its gray channel (the fast 1-channel warp)."""
    gray = np.arange(16 * 16, dtype=np.uint8).reshape(16, 16)
    ga = np.dstack([gray, np.full_like(gray, 250)])
    levels, alpha = pyramid(ga)
    assert alpha is False and levels[0].ndim == 2
    np.testing.assert_array_equal(levels[0], gray)
    levels1, alpha1 = pyramid(gray[:, :, None])
    assert alpha1 is False
    np.testing.assert_array_equal(levels1[0], gray)


def test_transparent_pyramid_layout_padding_and_colour_bleeding() -> None:
    """Transparent textures: (h+2, w+2, 4) with a fully transparent one-texel border, alpha as
    given inside, channels 2–3 zero, the opaque gray kept, and transparent texels filled with
    nearby colour (200 here), never black, so bilinear filtering does not darken edges."""
    h, w = 24, 32
    gray = np.full((h, w), 200, np.uint8)
    a = np.zeros((h, w), np.uint8)
    a[:, : w // 2] = 255  # left half opaque, right half transparent
    levels, alpha = pyramid(np.dstack([gray, a]))
    assert alpha is True
    top = levels[0]
    assert top.shape == (h + 2, w + 2, 4) and top.dtype == np.uint8
    border = np.ones((h + 2, w + 2), bool)
    border[1:-1, 1:-1] = False
    assert (top[..., 1][border] == 0).all()
    np.testing.assert_array_equal(top[1:-1, 1:-1, 1], a)
    assert (top[..., 2:] == 0).all()
    np.testing.assert_array_equal(top[1:-1, 1:-1, 0], gray)  # opaque kept, transparent bled
    # Coarser levels: alpha is the area mean (half-covered columns → 50 %), sizes ceil(n/2)+2.
    assert [lv.shape[:2] for lv in levels] == [(26, 34), (14, 18), (8, 10)]  # 24 → 12 → 6
    lv1 = levels[1][1:-1, 1:-1]
    assert (lv1[:, :8, 1] == 255).all() and (lv1[:, 8:, 1] == 0).all()
    np.testing.assert_array_equal(lv1[:, :, 0], 200)


def test_transparent_pyramid_premultiplies_before_averaging() -> None:
    """A coarse texel over one opaque white and three transparent black texels is white at
    25 % alpha (premultiplied averaging), not a 25 % gray: transparent colour does not leak."""
    gray = np.zeros((16, 16), np.uint8)
    a = np.zeros((16, 16), np.uint8)
    gray[0::2, 0::2] = 255
    a[0::2, 0::2] = 255
    levels, alpha = pyramid(np.dstack([gray, a]))
    assert alpha is True
    lv1 = levels[1][1:-1, 1:-1]
    assert np.abs(lv1[..., 1].astype(int) - 64).max() <= 1  # 255/4 = 63.75
    assert lv1[..., 0].min() >= 254


@pytest.mark.parametrize("shape", [(7, 7), (3, 40)])
def test_small_textures_have_one_level(shape: tuple[int, int]) -> None:
    """A texture already under 8 texels on a side is its own only level."""
    levels, _ = pyramid(np.zeros(shape, np.uint8))
    assert [lv.shape for lv in levels] == [shape]
