"""``vslam.io.synthetic.world``: world parameters, presets and the generated work site.

Truth: an L-shaped path whose point–polyline distances the test computes itself (so the
layout rules "objects within [min, max] of the path, far structures beyond, no overlaps" are
checked independently), box geometry (unit outward normals, edges of the object's size), the
backdrop ring's radius, ground levels that double and nest, the constant grays the ground
reduces to at zero contrast, and hand-computed shadows. Worlds are small (0.1 m texels,
backdrop at 50 m) so each builds in well under a second.
"""

from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict

import numpy as np
import pytest

from vslam.errors import SequenceError
from vslam.io.synthetic import texture as tx
from vslam.io.synthetic import world
from vslam.io.synthetic.world import (
    PRESETS,
    Scene,
    WorldParams,
    build_scene,
    cached_scene,
    preset,
)

#: An L-shaped path: 6 m east, then 6 m north.
PATH = np.array([[0.0, 0.0], [6.0, 0.0], [6.0, 6.0]])
SMALL = {"ground_texel": 0.1, "max_distance": 10.0, "min_distance": 1.5,
         "backdrop_radius": 50.0}


def _dist_to_l(x: float, y: float) -> float:
    """Distance from (x, y) to PATH by hand: the nearer of the segments y = 0, 0 ≤ x ≤ 6 and
    x = 6, 0 ≤ y ≤ 6."""
    d1 = math.hypot(x - min(max(x, 0.0), 6.0), y)
    d2 = math.hypot(x - 6.0, y - min(max(y, 0.0), 6.0))
    return min(d1, d2)


@pytest.fixture(scope="module")
def site() -> Scene:
    """A small cluttered world around PATH (objects of every kind, four far buildings)."""
    return build_scene(WorldParams(seed=4, density=2.0, far_structures=4, **SMALL), PATH)


# --------------------------------------------------------------------------- parameters
@pytest.mark.parametrize(("field", "value"), [
    ("density", -0.1), ("ground_contrast", 3.5), ("min_distance", 0.4),
    ("max_distance", 1.0), ("repetition", 1.5), ("soil", -1.0), ("far_structures", -1),
    ("backdrop_radius", 45.0), ("ground_texel", 0.001), ("sky_contrast", -0.5)])
def test_world_params_refuse_out_of_range_values(field: str, value: float) -> None:
    """Each parameter outside its documented range is a SequenceError naming it (max_distance
    must exceed min_distance 2, the backdrop lie ≥ 40 m beyond max_distance 40)."""
    with pytest.raises(SequenceError, match=f"world parameter {field} out of range"):
        WorldParams(**{field: value})


def test_world_params_need_some_ground_material() -> None:
    """All three material fractions zero leave no ground: refused."""
    with pytest.raises(SequenceError, match=r"soil\+gravel\+asphalt"):
        WorldParams(soil=0.0, gravel=0.0, asphalt=0.0)


def test_field_names_cover_the_dataclass_and_the_presets() -> None:
    """field_names() lists every dataclass field in order, and every preset key is one."""
    assert WorldParams.field_names() == tuple(f.name for f in dataclasses.fields(WorldParams))
    for over in PRESETS.values():
        assert set(over) <= set(WorldParams.field_names())


def test_preset_applies_overrides_over_the_named_values() -> None:
    """preset(name, **over): the preset's values with the overrides winning; unknown names
    are refused with the list of known ones."""
    p = preset("sparse", seed=7, density=0.5)
    assert (p.seed, p.density, p.asphalt) == (7, 0.5, PRESETS["sparse"]["asphalt"])
    assert preset("default") == WorldParams()
    with pytest.raises(SequenceError, match=r"unknown world preset 'nope'.*default, repetitive"):
        preset("nope")


# --------------------------------------------------------------------------- layout helpers
def test_distance_to_a_polyline_matches_hand_geometry() -> None:
    """_dist_to_path equals the hand distance to the L for points beside, beyond the ends and
    inside the corner, also for more points than one 256-point chunk."""
    pts = np.array([[3.0, 2.0], [-3.0, -4.0], [9.0, 3.0], [6.0, 10.0], [5.0, 1.0], [6.0, 0.0]])
    got = world._dist_to_path(pts, PATH)
    np.testing.assert_allclose(got, [2.0, 5.0, 3.0, 4.0, 1.0, 0.0], atol=1e-12)
    rng = np.random.default_rng(0)
    many = rng.uniform(-10, 16, (600, 2))
    want = [_dist_to_l(x, y) for x, y in many]
    np.testing.assert_allclose(world._dist_to_path(many, PATH), want, atol=1e-12)


def test_thin_path_keeps_the_ends_and_thins_to_the_step() -> None:
    """_thin_path subsamples a dense path to about one point per step (never farther apart
    than a step plus one original segment), keeps both ends; one point becomes two."""
    dense = np.column_stack([np.linspace(0, 10, 1001), np.zeros(1001)])  # 1 cm spacing
    thin = world._thin_path(dense, step=0.5)
    np.testing.assert_array_equal(thin[[0, -1]], dense[[0, -1]])
    gaps = np.linalg.norm(np.diff(thin, axis=0), axis=1)
    assert 19 <= len(thin) <= 22 and gaps.max() <= 0.5 + 0.01 + 1e-9
    assert world._thin_path(np.array([[1.0, 2.0]])).shape == (2, 2)


# --------------------------------------------------------------------------- built world
def _placements(scene: Scene) -> list[tuple[str, float, float, float]]:
    """(kind, x, y, footprint radius) of every placed object (a tree's trunk and crown are
    one placement: the crown's footprint)."""
    out = []
    for o in scene.objects:
        if o.kind in ("backdrop", "trunk"):
            continue
        out.append((o.kind, o.x, o.y, 0.5 * math.hypot(o.size[0], o.size[1])))
    return out


def test_objects_keep_the_corridor_and_the_band(site: Scene) -> None:
    """Every near object's footprint stays ≥ min_distance from the path and its centre within
    max_distance; every far building's footprint lies beyond max_distance (hand distances)."""
    p = site.params
    kinds = {k for k, *_ in _placements(site)}
    assert {"rock", "crate", "concrete", "pole", "bush", "tree-crown", "building"} <= kinds
    for kind, x, y, r in _placements(site):
        d = _dist_to_l(x, y)
        if kind == "building":
            assert d - r >= p.max_distance - 1e-9, (kind, x, y)
        else:
            assert d - r >= p.min_distance - 1e-9 and d <= p.max_distance + 1e-9, (kind, x, y)


def test_objects_do_not_overlap(site: Scene) -> None:
    """No two placements' footprint discs come within 0.3 m of each other."""
    pl = _placements(site)
    for i in range(len(pl)):
        for j in range(i + 1, len(pl)):
            _, xi, yi, ri = pl[i]
            _, xj, yj, rj = pl[j]
            assert math.hypot(xi - xj, yi - yj) >= ri + rj + 0.3 - 1e-9, (pl[i], pl[j])


def test_quads_belong_to_their_objects_in_contiguous_runs(site: Scene) -> None:
    """Object k owns quads first_quad … first_quad + n_quads − 1 (obj index k on each), the runs
    tile all quads, and every quad's normal is a unit vector perpendicular to both edges."""
    start = 0
    for k, o in enumerate(site.objects):
        assert o.first_quad == start and o.n_quads > 0
        assert (site.obj[start:start + o.n_quads] == k).all()
        start += o.n_quads
    assert start == site.n_quads
    np.testing.assert_allclose(np.linalg.norm(site.normal, axis=1), 1.0, atol=1e-12)
    for edge in (site.edge_u, site.edge_v):
        assert np.abs(np.einsum("ij,ij->i", site.normal, edge)).max() < 1e-9


def test_boxes_are_walls_of_their_size_facing_out_and_a_roof(site: Scene) -> None:
    """A box (crate, concrete, container, rock, building) has four one-sided vertical walls,
    each as wide as the box side it covers and as high as the box, with horizontal outward
    normals, plus a roof facing up at the box height; poles have no roof."""
    seen = 0
    for o in site.objects:
        if o.kind not in ("crate", "concrete", "container", "rock", "building", "pole"):
            continue
        q = slice(o.first_quad, o.first_quad + o.n_quads)
        n, u, v = site.normal[q], site.edge_u[q], site.edge_v[q]
        ctr = site.center[q]
        assert o.n_quads == (4 if o.kind == "pole" else 5)
        assert not site.two_sided[q].any()
        walls = slice(0, 4)
        length, width, height = o.size
        np.testing.assert_allclose(sorted(np.linalg.norm(u[walls], axis=1)),
                                   sorted([width, width, length, length]), rtol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(v[walls], axis=1), height, rtol=1e-12)
        assert np.abs(n[walls, 2]).max() < 1e-12
        out = ctr[walls, :2] - [o.x, o.y]
        assert (np.einsum("ij,ij->i", n[walls, :2], out) > 0).all()
        if o.n_quads == 5:
            np.testing.assert_allclose(n[4], [0.0, 0.0, 1.0], atol=1e-12)
            assert ctr[4, 2] == pytest.approx(height)
        seen += 1
    assert seen >= 10


def test_vegetation_is_four_two_sided_fins(site: Scene) -> None:
    """Bushes and tree crowns are crossed billboards: four two-sided vertical quads whose
    inner edges meet on the object's vertical axis."""
    for o in site.objects:
        if o.kind not in ("bush", "tree-crown"):
            continue
        q = slice(o.first_quad, o.first_quad + o.n_quads)
        assert o.n_quads == 4 and site.two_sided[q].all()
        corners = site.corners()[q]
        axis_xy = np.array([o.x, o.y])
        # Each fin has one vertical edge on the axis (left fin: its right edge; right: left).
        on_axis = [min(np.linalg.norm(c[[0, 3], :2] - axis_xy, axis=1).max(),
                       np.linalg.norm(c[[1, 2], :2] - axis_xy, axis=1).max()) for c in corners]
        assert max(on_axis) < 1e-9


def test_backdrop_ring_faces_inwards_at_its_radius(site: Scene) -> None:
    """The backdrop is 24 one-sided quads on a circle of backdrop_radius about the path box
    centre, 45 m high at the top, normals pointing at the centre."""
    (bd,) = [o for o in site.objects if o.kind == "backdrop"]
    q = slice(bd.first_quad, bd.first_quad + bd.n_quads)
    assert bd.n_quads == 24 and not site.two_sided[q].any()
    centre = np.array([3.0, 3.0])  # middle of the path's bounding box (0…6, 0…6)
    top = site.corners()[q][:, :2]  # top-left and top-right corners
    np.testing.assert_allclose(np.linalg.norm(top[..., :2] - centre, axis=2),
                               site.params.backdrop_radius, rtol=1e-12)
    np.testing.assert_allclose(top[..., 2], 45.0)
    inward = centre - site.center[q, :2]
    cos = np.einsum("ij,ij->i", site.normal[q, :2], inward) / np.linalg.norm(inward, axis=1)
    np.testing.assert_allclose(cos, 1.0, atol=1e-9)


def test_ground_levels_double_nest_and_reach_the_horizon(site: Scene) -> None:
    """Ground level k has texel ground_texel·2^k, a corner on its own texel grid, covers the
    path box plus 4·2^k m, lies inside level k+1, and the last reaches beyond the backdrop;
    the sky is a plane at 600 m over the path box centre."""
    p = site.params
    for k, lv in enumerate(site.ground):
        assert lv.res == pytest.approx(p.ground_texel * 2**k, rel=1e-12)
        assert lv.x0 / lv.res == pytest.approx(round(lv.x0 / lv.res), abs=1e-6)
        xmin, ymin, xmax, ymax = lv.extent
        m = 4.0 * 2**k
        assert xmin <= -m and ymin <= -m and xmax >= 6.0 + m and ymax >= 6.0 + m
        if k + 1 < len(site.ground):
            nxt = site.ground[k + 1].extent
            assert nxt[0] <= xmin and nxt[1] <= ymin and nxt[2] >= xmax and nxt[3] >= ymax
    last = site.ground[-1].extent
    assert last[2] - 3.0 >= p.backdrop_radius and 3.0 - last[0] >= p.backdrop_radius
    assert site.sky.height == 600.0
    sx0, sy0, sx1, sy1 = site.sky.level.extent
    assert (sx0 + sx1) / 2 == pytest.approx(3.0) and (sy0 + sy1) / 2 == pytest.approx(3.0)


def test_build_is_deterministic_and_seeded(site: Scene) -> None:
    """The same parameters and path give the same scene (layout, quads, textures, ground);
    another seed another layout."""
    again = build_scene(site.params, PATH)
    assert again.objects == site.objects
    for name in ("origin", "edge_u", "edge_v", "normal", "texture"):
        np.testing.assert_array_equal(getattr(again, name), getattr(site, name))
    assert len(again.textures) == len(site.textures)
    assert all(np.array_equal(a[0], b[0]) for a, b in zip(again.textures, site.textures,
                                                          strict=True))
    np.testing.assert_array_equal(again.ground[0].image, site.ground[0].image)
    other = build_scene(dataclasses.replace(site.params, seed=5, density=0.5,
                                            far_structures=1), PATH)
    assert [(o.x, o.y) for o in other.objects[:3]] != [(o.x, o.y) for o in site.objects[:3]]


def test_repetition_shares_textures_between_objects_of_a_kind(site: Scene) -> None:
    """repetition = 0: every quad has its own texture; repetition = 1: every later object of a
    kind reuses the textures of the first of that kind."""
    assert len(set(site.texture.tolist())) == site.n_quads
    rep = build_scene(dataclasses.replace(site.params, repetition=1.0, far_structures=0), PATH)
    first: dict[str, set[int]] = {}
    shared = 0
    for o in rep.objects:
        tex = set(rep.texture[o.first_quad:o.first_quad + o.n_quads].tolist())
        if o.kind in first and o.kind != "backdrop":
            assert tex <= first[o.kind], o
            shared += 1
        first.setdefault(o.kind, tex)
    assert shared >= 10
    assert len(rep.textures) < rep.n_quads


def test_an_empty_world_is_ground_sky_and_horizon() -> None:
    """density 0 and no far structures: only the backdrop ring; at zero ground contrast and
    all asphalt the whole ground is asphalt's base gray 84 (no shadows without objects)."""
    p = WorldParams(seed=1, density=0.0, far_structures=0, ground_contrast=0.0, soil=0.0,
                    gravel=0.0, asphalt=1.0, **SMALL)
    s = build_scene(p, PATH)
    assert [o.kind for o in s.objects] == ["backdrop"] and s.n_quads == 24
    for lv in s.ground:
        assert (lv.image == 84).all()


def test_ground_thresholds_give_the_asked_material_fractions() -> None:
    """The soil threshold leaves the asked soil share of the selector field above it, and the
    gravel one splits the rest gravel : asphalt as asked (soil and gravel selectors are
    independent fields), measured on a grid other than the one the thresholds came from."""
    p = WorldParams(seed=2, soil=0.5, gravel=0.3, asphalt=0.2, **SMALL)
    style = world._ground_style(p, (0.0, 0.0, 6.0, 6.0))
    assert style.t_paver is None  # no repetition, no pavers
    s1, s2, _ = style.selectors(-19.9, -19.9, 0.2, 230, 230)
    soil = s1 > style.t_soil
    gravel = ~soil & (s2 > style.t_gravel)
    assert soil.mean() == pytest.approx(0.5, abs=0.03)
    assert gravel.mean() == pytest.approx(0.3, abs=0.05)
    assert (~soil & ~gravel).mean() == pytest.approx(0.2, abs=0.05)
    no_soil = world._ground_style(dataclasses.replace(p, soil=0.0, gravel=0.0), (0, 0, 6, 6))
    assert no_soil.t_soil == 9.0 and no_soil.t_gravel == 9.0  # far above any selector value
    assert world._ground_style(dataclasses.replace(p, repetition=0.5),
                               (0, 0, 6, 6)).t_paver is not None


def test_invalid_paths_are_refused() -> None:
    """An empty or non-finite path is a SequenceError, not a crash or an empty world."""
    for bad in (np.zeros((0, 2)), np.array([[0.0, 0.0], [np.nan, 1.0]])):
        with pytest.raises(SequenceError, match="non-empty"):
            build_scene(WorldParams(density=0.0, far_structures=0, **SMALL), bad)


# --------------------------------------------------------------------------- shadows
def test_shadow_is_cast_away_from_the_sun() -> None:
    """Sun in the east at 45°: a 2 m crate's shadow (length h·cot 45° = 2 m) is centred 1 m
    west of it, its half-length the footprint half plus 1 m, pointing west (angle π)."""
    sun = np.array([math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4)])
    cx, cy, a, b, ang = world._shadow(sun, 10.0, 5.0, (1.2, 0.8, 2.0), 0.0, "crate")
    assert (cx, cy) == pytest.approx((9.0, 5.0))
    assert a == pytest.approx(0.6 + 1.0) and b == pytest.approx(0.4)
    assert abs(abs(ang) - math.pi) < 1e-12
    # Vegetation and rocks cast 60 % of their height.
    assert world._shadow(sun, 0.0, 0.0, (1.0, 1.0, 2.0), 0.0, "bush")[0] == pytest.approx(-0.6)


def test_baked_shadow_darkens_inside_the_ellipse_only() -> None:
    """An east–west shadow ellipse (semi-axes 1 m × 0.5 m) at the origin darkens a flat 100
    ground by 30 % at its centre and along its long axis, not beyond its short axis or far."""
    res = 0.01
    img = np.full((400, 400), 100, np.uint8)  # texels centred at −2 + (j+½)·0.01
    world._bake_shadows(img, -2.0, -2.0, res, [(0.0, 0.0, 1.0, 0.5, 0.0)])

    def at(x: float, y: float) -> int:
        return int(img[int((y + 2.0) / res), int((x + 2.0) / res)])

    # Blur σ = 0.12 m: 0.3 m (2.5 σ) inside the rim the mask is still > 0.99.
    assert at(0.0, 0.0) == 70 and 70 <= at(0.7, 0.0) <= 71
    assert at(0.0, 0.8) == 100 and at(1.6, 0.0) == 100
    img2 = np.full((50, 50), 100, np.uint8)
    world._bake_shadows(img2, 50.0, 50.0, res, [(0.0, 0.0, 1.0, 0.5, 0.0)])  # off this level
    assert (img2 == 100).all()


def test_sun_and_object_sizes_stay_in_their_ranges() -> None:
    """The sun is a unit vector 30–55° up; object sizes keep their kinds' ranges (the ISO
    container exactly 6.06 × 2.44 × 2.59 m)."""
    rng = np.random.default_rng(0)
    for _ in range(50):
        s = world._sun_direction(rng)
        assert np.linalg.norm(s) == pytest.approx(1.0)
        assert 30.0 <= math.degrees(math.asin(s[2])) <= 55.0
        assert world._object_size(rng, "container") == (6.06, 2.44, 2.59)
        w = world._object_size(rng, "pole")
        assert 0.1 <= w[0] == w[1] <= 0.25 and 2.5 <= w[2] <= 7.0
        rock = world._object_size(rng, "rock")
        assert 0.5 <= rock[0] <= 1.8 and rock[1] <= rock[0] and rock[2] <= 0.75 * rock[0]


# --------------------------------------------------------------------------- cache
def test_cached_scene_memoises_the_last_two_worlds(monkeypatch: pytest.MonkeyPatch) -> None:
    """Same (params, path) → the same scene without rebuilding; a third distinct world evicts
    the least recently used; another path is another key; no path means the default lap.
    (build_scene is replaced by a recorder: this is about the cache, not the worlds.)"""
    built: list[tuple[WorldParams, np.ndarray]] = []

    def fake_build(params: WorldParams, path_xy: np.ndarray) -> object:
        built.append((params, np.array(path_xy)))
        return object()

    monkeypatch.setattr(world, "_CACHE", OrderedDict())
    monkeypatch.setattr(world, "build_scene", fake_build)
    base, one, two = WorldParams(), WorldParams(seed=1), WorldParams(seed=2)
    a = cached_scene(base, PATH)
    assert cached_scene(base, PATH.copy()) is a and len(built) == 1
    np.testing.assert_array_equal(built[0][1], PATH)
    b = cached_scene(one, PATH)
    assert cached_scene(base, PATH) is a  # a is now the most recent
    cached_scene(two, PATH)  # evicts b
    assert len(built) == 3 and cached_scene(base, PATH) is a
    assert cached_scene(one, PATH) is not b and len(built) == 4
    assert cached_scene(base, PATH[:2]) is not a
    assert len(world._CACHE) == 2
    cached_scene(base)
    np.testing.assert_array_equal(built[-1][1], world._default_path())


def test_ground_style_of_a_world_uses_its_seed_and_contrast() -> None:
    """The world's ground recipe carries its seed and ground contrast, so two worlds differ
    in ground exactly when their seeds do."""
    p = WorldParams(seed=9, ground_contrast=0.7, **SMALL)
    style = world._ground_style(p, (0.0, 0.0, 6.0, 6.0))
    assert (style.seed, style.contrast) == (9, 0.7)
    ref = tx.GroundStyle(9, 0.7, style.t_soil, style.t_gravel, style.t_paver)
    np.testing.assert_array_equal(tx.ground_texture(style, 0, 0, 0.05, 20, 20),
                                  tx.ground_texture(ref, 0, 0, 0.05, 20, 20))
