"""``vslam.io.synthetic.texture``: the world-anchored lattice noise of the ground, the ground
materials, and the seeded object textures.

Truth: an independent pure-Python splitmix64 for the lattice's node values (interpolation must
reproduce them exactly at the nodes), hand values of the small helpers, the constant levels the
material recipes reduce to at zero contrast, determinism under a seed, and statistical
properties the docstrings promise (uniform nodes, world anchoring, mip levels that look like
filtered fine levels, corrugation pitch, opaque/transparent regions).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from scipy import stats

from vslam.io.synthetic import texture as tx

_MASK64 = (1 << 64) - 1


def _splitmix_node(ix: int, iy: int, key: int) -> float:
    """Value of lattice node (ix, iy) as the module documents it (splitmix64 finaliser of a
    mixed node key, top 24 bits scaled to [-1, 1)), in Python's exact integers."""
    c1, c2, c3 = 0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9
    m1, m2 = 0xBF58476D1CE4E5B9, 0x94D049BB133111EB
    h = ((ix & _MASK64) * c1 & _MASK64) ^ ((iy & _MASK64) * c2 & _MASK64)
    h ^= (key & 0xFFFFFFFFFFFF) * c3 & _MASK64
    h ^= h >> 30
    h = h * m1 & _MASK64
    h ^= h >> 27
    h = h * m2 & _MASK64
    h ^= h >> 31
    return (h >> 40) * 2.0 / (1 << 24) - 1.0


@pytest.mark.parametrize(("res", "wavelength"), [(1.0, 1.0), (1.0, 8.0), (0.125, 1.0)])
def test_lattice_field_passes_through_the_hashed_nodes(res: float, wavelength: float) -> None:
    """Where a texel centre sits on a lattice node the field is that node's hashed value, for
    bilinear (1 texel per cell) and bicubic (8 texels per cell) interpolation, at negative
    node indices too: the same field at every resolution and region."""
    key = 123457
    step = round(wavelength / res)  # texels between nodes
    x0, y0 = -20.0 * wavelength - 0.5 * res, -3.0 * wavelength - 0.5 * res  # centres on nodes
    field = tx.lattice_field(x0, y0, res, 40 * step, 10 * step, wavelength, key)
    assert field.dtype == np.float32
    for i in range(0, 10 * step, step):
        for j in range(0, 40 * step, step):
            want = _splitmix_node(j // step - 20, i // step - 3, key)
            assert field[i, j] == pytest.approx(want, abs=1e-6), (i, j)


def test_lattice_field_interpolates_linearly_between_nodes_at_one_texel_per_cell() -> None:
    """At ≤ 4 texels per cell the field is bilinear: half-way between two nodes it is their
    mean (within OpenCV's 1/32-texel coordinate steps, which 0.5 is one of)."""
    key = 99
    f = tx.lattice_field(-0.25, -0.25, 0.5, 20, 1, 1.0, key)  # centres at 0, 0.5, 1, … on y = 0
    for j in range(1, 19, 2):
        want = 0.5 * (_splitmix_node(j // 2, 0, key) + _splitmix_node(j // 2 + 1, 0, key))
        assert f[0, j] == pytest.approx(want, abs=1e-6)


def test_lattice_nodes_are_uniform_on_minus_one_to_one() -> None:
    """Node values (sampled at 1 texel per cell) pass a Kolmogorov–Smirnov test for U(-1, 1)
    and vary by key; deterministic, so the test cannot flake."""
    f = tx.lattice_field(-0.5, -0.5, 1.0, 150, 150, 1.0, 2024).ravel().astype(np.float64)
    assert f.min() >= -1.0 and f.max() < 1.0
    assert stats.kstest(f, stats.uniform(loc=-1.0, scale=2.0).cdf).pvalue > 0.01
    g = tx.lattice_field(-0.5, -0.5, 1.0, 150, 150, 1.0, 2025).ravel()
    assert abs(np.corrcoef(f, g)[0, 1]) < 0.05  # another key: an unrelated field


@pytest.mark.parametrize("wavelength", [0.3, 3.0])
def test_lattice_field_is_world_anchored(wavelength: float) -> None:
    """A sub-window generated on its own equals the same texels of a larger window: the
    field belongs to the world, not to the image (exact to OpenCV's 1/32 coordinate steps on
    the direct path, to the coarse grid's resampling for long wavelengths)."""
    res = 0.05
    big = tx.lattice_field(0.3, 0.7, res, 200, 100, wavelength, 17)
    small = tx.lattice_field(0.3 + 37 * res, 0.7 + 11 * res, res, 50, 40, wavelength, 17)
    tol = 0.06 if wavelength / res <= 8 else 0.2
    assert np.abs(big[11:51, 37:87] - small).max() < tol
    assert big.std() > 0.3  # the field does vary over the window


def test_smoothstep_is_a_clipped_linear_ramp() -> None:
    """smoothstep(x, w) = clip(x/(2w) + ½, 0, 1): 0 at −w, ½ at 0, 1 at +w; float32; the input
    is not modified."""
    x = np.array([-1.0, -0.2, -0.1, 0.0, 0.05, 0.2, 3.0], np.float32)
    before = x.copy()
    out = tx.smoothstep(x, 0.2)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, [0.0, 0.0, 0.25, 0.5, 0.625, 1.0, 1.0], atol=1e-7)
    np.testing.assert_array_equal(x, before)


def test_to_u8_rounds_half_up_and_saturates() -> None:
    """to_u8 rounds to nearest (halves up) and clips to 0…255."""
    x = np.array([-3.0, 0.49, 0.5, 1.5, 254.4, 254.6, 300.0], np.float32)
    assert tx.to_u8(x).tolist() == [0, 0, 1, 2, 254, 255, 255]
    assert tx.to_u8(x).dtype == np.uint8


def test_ground_style_keys_are_per_seed_and_layer() -> None:
    """key(k) = (seed·1009 + k) mod 2^48: distinct per layer and per seed, 48-bit."""
    assert tx.GroundStyle(5, 1.0, 0, 0, None).key(3) == 5 * 1009 + 3
    big = tx.GroundStyle(2**47, 1.0, 0, 0, None)
    assert big.key(1) == (2**47 * 1009 + 1) % 2**48
    keys = {tx.GroundStyle(s, 1.0, 0, 0, None).key(k) for s in range(4) for k in range(50)}
    assert len(keys) == 200


@pytest.mark.parametrize(("t_soil", "t_gravel", "t_paver", "gray"),
                         [(-9.0, 0.0, None, 96), (9.0, -9.0, None, 112), (9.0, 9.0, None, 84),
                          (9.0, 9.0, -9.0, 120)])
def test_zero_contrast_ground_is_each_materials_base_gray(
        t_soil: float, t_gravel: float, t_paver: float | None, gray: int) -> None:
    """With contrast 0 every noise, blob, stain and grain layer vanishes, so a threshold far
    below (above) the selectors' [-1, 1] range makes a material cover all (none) of the ground
    at its base gray: soil 96, gravel 112, asphalt 84, pavers 120."""
    style = tx.GroundStyle(3, 0.0, t_soil, t_gravel, t_paver)
    img = tx.ground_texture(style, 1.0, 2.0, 0.01, 50, 40)
    assert img.dtype == np.uint8 and img.shape == (40, 50)
    assert (img == gray).all()


def test_ground_contrast_scales_the_texture_amplitude() -> None:
    """Doubling ``contrast`` roughly doubles the ground's gray-level spread (every layer's
    amplitude is proportional to it; the base grays and clipping make it not quite ×2)."""
    spread = [tx.ground_texture(tx.GroundStyle(3, c, 0.0, 0.0, None), 1.0, 2.0, 0.01, 200,
                                160).std() for c in (0.5, 1.0, 2.0)]
    assert 1.7 < spread[1] / spread[0] < 2.1 and 1.7 < spread[2] / spread[1] < 2.1


def test_ground_texture_is_deterministic_and_world_anchored() -> None:
    """Same style and region → identical texels; another seed → another ground; a sub-region
    generated alone matches the big one's texels (mean difference under one gray level)."""
    style = tx.GroundStyle(3, 1.0, 0.0, 0.0, None)
    a = tx.ground_texture(style, 1.0, 2.0, 0.01, 200, 160)
    np.testing.assert_array_equal(a, tx.ground_texture(style, 1.0, 2.0, 0.01, 200, 160))
    other = tx.ground_texture(tx.GroundStyle(4, 1.0, 0.0, 0.0, None), 1.0, 2.0, 0.01, 200, 160)
    assert np.abs(other.astype(int) - a).mean() > 10
    sub = tx.ground_texture(style, 1.5, 2.3, 0.01, 100, 80)
    diff = np.abs(a[30:110, 50:150].astype(int) - sub)
    assert diff.mean() < 1.0 and np.percentile(diff, 99) <= 6


def test_a_coarse_ground_level_looks_like_the_filtered_fine_level() -> None:
    """The level at twice the texel size matches the 2×2 block mean of the fine level: same
    mean gray (±3), strongly correlated (a texture from unrelated noise would give ~0); at 8×
    the texel size still clearly correlated."""
    style = tx.GroundStyle(3, 1.0, 0.0, 0.0, None)
    fine = tx.ground_texture(style, 1.0, 2.0, 0.01, 200, 160).astype(np.float64)
    for k, corr_min in ((2, 0.85), (8, 0.4)):
        coarse = tx.ground_texture(style, 1.0, 2.0, 0.01 * k, 200 // k, 160 // k)
        filt = fine.reshape(160 // k, k, 200 // k, k).mean(axis=(1, 3))
        assert abs(coarse.mean() - filt.mean()) < 3.0
        assert np.corrcoef(filt.ravel(), coarse.ravel().astype(np.float64))[0, 1] > corr_min


def test_pavers_repeat_every_four_bricks_with_dark_joints() -> None:
    """Running-bond 0.4 × 0.2 m pavers with a 4 × 4 shade pattern repeat every 1.6 m in x and
    0.8 m in y (exactly, world-anchored); grout rows at the joints y = k·0.2 m are darker than
    rows through the middle of a course."""
    res = 0.01
    p = tx._pavers(0.0, 0.0, res, 400, 200, 1.0)
    np.testing.assert_array_equal(p[:, 160:], p[:, :-160])  # 1.6 m = 160 texels
    np.testing.assert_array_equal(p[80:], p[:-80])  # 0.8 m
    rows = p.mean(axis=1)
    joints = rows[[19, 20, 39, 40, 59, 60]]  # texel rows either side of y = 0.2, 0.4, 0.6 m
    middles = rows[[10, 30, 50]]
    assert joints.max() < middles.min() - 10


def test_fbm_is_linear_in_its_amplitudes_and_a_sum_of_octaves() -> None:
    """fbm with amplitudes ×2 is 2×fbm (same draws); two octaves equal one octave plus the
    next drawn from the same generator; zero amplitudes give zeros."""
    a = tx.fbm(np.random.default_rng(5), 30, 40, [8.0], [1.0])
    b = tx.fbm(np.random.default_rng(5), 30, 40, [8.0], [2.0])
    np.testing.assert_allclose(b, 2.0 * a, rtol=1e-6, atol=1e-6)
    both = tx.fbm(np.random.default_rng(5), 30, 40, [8.0, 3.0], [1.0, 0.5])
    rng = np.random.default_rng(5)
    parts = tx.fbm(rng, 30, 40, [8.0], [1.0]) + tx.fbm(rng, 30, 40, [3.0], [0.5])
    np.testing.assert_allclose(both, parts, rtol=1e-6, atol=1e-6)
    assert not tx.fbm(np.random.default_rng(5), 30, 40, [8.0], [0.0]).any()
    assert a.shape == (30, 40) and 0.2 < a.std() < 1.0


_MAKERS: dict[str, Callable[[np.random.Generator], np.ndarray]] = {
    "rock": lambda r: tx.rock_texture(r, 60, 40, 1.0),
    "crate": lambda r: tx.crate_texture(r, 60, 40, 1.0),
    "container": lambda r: tx.container_texture(r, 150, 60, 1.0, 0.02),
    "concrete": lambda r: tx.concrete_texture(r, 60, 40, 1.0),
    "pole": lambda r: tx.pole_texture(r, 10, 80, 1.0, 0.02),
    "bark": lambda r: tx.pole_texture(r, 10, 80, 1.0, 0.02, bark=True),
    "bush": lambda r: tx.bush_texture(r, 80, 60, 1.0, tree=False),
    "crown": lambda r: tx.bush_texture(r, 80, 60, 1.0, tree=True),
    "building": lambda r: tx.building_texture(r, 120, 100, 1.0, 0.1),
    "backdrop": lambda r: tx.backdrop_panorama(r, 300, 100, 0.2),
}
_OPAQUE = {"crate", "container", "concrete", "pole", "bark", "building"}


@pytest.mark.parametrize("kind", sorted(_MAKERS))
def test_object_textures_are_seeded_gray_alpha_images(kind: str) -> None:
    """Every object texture is (h, w, 2) uint8 gray+alpha, identical for the same seed and
    different for another; box-face materials are fully opaque, vegetation, rocks and the
    horizon have transparent texels."""
    make = _MAKERS[kind]
    a = make(np.random.default_rng(11))
    assert a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 2
    np.testing.assert_array_equal(a, make(np.random.default_rng(11)))
    assert not np.array_equal(a, make(np.random.default_rng(12)))
    alpha = a[..., 1]
    if kind in _OPAQUE:
        assert (alpha == 255).all()
    else:
        assert (alpha == 0).any() and (alpha == 255).any()
    assert a[..., 0].std() > 5  # textured, not flat


def test_rock_silhouette_sits_on_its_base_and_is_lit_from_above() -> None:
    """A rock's top corners are transparent and its bottom centre opaque (a flat-based
    blob). Its shading falls linearly from ×1.15 at the top row to ×0.80 at the bottom, so over
    many rocks the opaque texels of the top third (rows 0–26 of 80, mean factor
    1.15 − 0.35·13/79 = 1.092) are brighter than those of the bottom third (rows 54–79, mean
    factor 1.15 − 0.35·66.5/79 = 0.855) by the ratio 1.277 (the noise does not depend on the
    row)."""
    tops, bottoms = [], []
    for seed in range(16):
        r = tx.rock_texture(np.random.default_rng(seed), 120, 80, 1.0)
        a, g = r[..., 1], r[..., 0].astype(np.float64)
        assert a[0, 0] == 0 and a[0, -1] == 0 and a[-1, 60] == 255
        opaque = a == 255
        tops.append(g[:27][opaque[:27]])
        bottoms.append(g[54:][opaque[54:]])
    ratio = np.concatenate(tops).mean() / np.concatenate(bottoms).mean()
    assert ratio == pytest.approx(1.092 / 0.855, abs=0.1)


def test_vegetation_envelopes() -> None:
    """A tree crown is a centred blob (all four corners transparent); a bush stands on the
    ground (top corners transparent, the bottom-centre band mostly covered), with leaf holes
    inside."""
    crown = tx.bush_texture(np.random.default_rng(2), 80, 60, 1.0, tree=True)[..., 1]
    assert crown[[0, 0, -1, -1], [0, -1, 0, -1]].tolist() == [0, 0, 0, 0]
    bush = tx.bush_texture(np.random.default_rng(2), 80, 60, 1.0, tree=False)[..., 1]
    assert bush[0, 0] == 0 and bush[0, -1] == 0
    core = bush[45:, 30:50]
    assert (core > 127).mean() > 0.5 and (core < 128).any()


def test_container_ribs_have_the_corrugation_pitch() -> None:
    """The strongest column frequency of a container wall is its 0.28 m rib pitch: w·px/0.28
    cycles across the texture (±1 FFT bin), at two texel sizes."""
    for px, w in ((0.02, 300), (0.01, 300)):
        g = tx.container_texture(np.random.default_rng(1), w, 120, 1.0, px)[..., 0]
        prof = g.astype(np.float64).mean(axis=0)
        spec = np.abs(np.fft.rfft(prof - prof.mean()))
        assert abs(int(np.argmax(spec[1:])) + 1 - w * px / 0.28) <= 1.0


def test_concrete_edges_are_chipped_dark() -> None:
    """Concrete blocks darken towards their edges (up to 35 gray levels at the rim)."""
    g = tx.concrete_texture(np.random.default_rng(2), 80, 60, 1.0)[..., 0].astype(np.float64)
    rim = np.concatenate([g[0], g[-1], g[:, 0], g[:, -1]])
    assert rim.mean() < g[8:-8, 8:-8].mean() - 15


def test_backdrop_has_a_sky_cut_out_and_an_opaque_foot() -> None:
    """The horizon panorama's lowest fifth is opaque everywhere (it hides the ground beyond),
    its top row is sky (transparent: the tree line never reaches the top), alpha is binary."""
    p = tx.backdrop_panorama(np.random.default_rng(2), 300, 100, 0.2)
    alpha = p[..., 1]
    assert (alpha[80:] == 255).all()
    assert (alpha[0] == 0).all()
    assert set(np.unique(alpha).tolist()) == {0, 255}
