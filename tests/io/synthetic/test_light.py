"""Light and air: images stay in range under cloud shadows, glare and haze; the auto-exposure
is a first-order lag with the stated time constant; shadows darken; haze follows Koschmieder's
law along each ray; the fast renderer matches the reference frames of the rough site."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from vslam.io.synthetic.light import Lighting, LightParams, first_order_lag
from vslam.io.synthetic.render import default_camera
from vslam.io.synthetic.sequence import open_synthetic


def test_first_order_lag_step_response() -> None:
    dt, tau = 0.05, 0.6
    u = np.r_[np.ones(10), np.full(200, 2.0)]
    y = first_order_lag(u, dt, tau)
    k = np.arange(200)
    expect = 2.0 - np.exp(-(k + 1) * dt / tau)  # continuous response sampled each frame
    assert np.allclose(y[10:], expect, atol=1e-12)
    # 63 % of the step after one time constant.
    assert y[10 + round(tau / dt) - 1] == pytest.approx(1.0 + (1 - math.exp(-1)), abs=1e-9)
    assert np.array_equal(first_order_lag(u, dt, 0.0), u)


def test_scene_light_bounds_and_shadow_depth() -> None:
    p = LightParams(clouds=0.5, shade=0.4, seed=2)
    light = Lighting(p, default_camera())
    xx, yy = np.meshgrid(np.linspace(-100, 100, 300), np.linspace(-100, 100, 300))
    s = light.scene_light(xx, yy, np.zeros_like(xx), 3.0)
    assert s.max() <= 1.0 + 1e-12 and s.min() >= (1 - 0.5) * (1 - 0.4) - 1e-12
    assert s.max() > 0.95 and s.min() < 0.4  # both full sun and deep shadow occur
    # Clouds drift with the wind: the field changes with time at a fixed point.
    s2 = light.scene_light(xx, yy, np.zeros_like(xx), 13.0)
    assert np.abs(s2 - s).max() > 0.2


@pytest.mark.xdist_group("rough-site")
def test_rough_site_images_in_range_and_exposure_lags() -> None:
    seq = open_synthetic("lemniscate", {"preset": "rough-site", "laps": "0.1"})
    lighting = seq.world.lighting
    assert lighting is not None and lighting.params.ae_tau == 0.6
    meter = np.array([lighting.mean_light(m, float(t)) for m, t in
                      zip(seq.ground_truth.matrices(), seq.timestamps(), strict=True)])
    expo = np.array([lighting.exposure(i) for i in range(len(seq))])
    assert np.allclose(expo, first_order_lag(1.0 / meter, 1.0 / seq.config.rate, 0.6))
    for i in (0, len(seq) // 2, len(seq) - 1):
        f = seq.frame(i)
        for img in (f.left, f.right):
            assert img.dtype == np.uint8 and img.shape == (480, 752)
            assert 40 < img.mean() < 220
            # Sky under glare may clip while the exposure is boosted for a shadow (seen: 17 %).
            assert (img == 255).mean() < 0.25 and (img == 0).mean() < 0.01


def _haze_pair() -> tuple[object, np.ndarray, np.ndarray, np.ndarray]:
    """Frame 2 without and with haze β = 0.01/m (no noise, no exposure drift), and the
    distance along each pixel's ray from the clear world's depth image."""
    base = {"laps": "0.05", "noise": "0", "exposure": "0"}
    clear = open_synthetic("lemniscate", base)
    hazy = open_synthetic("lemniscate", {**base, "haze": "0.01"})
    _, _, depth = clear.world.render(clear.ground_truth.matrices()[2], depth=True, clean=True)
    c = clear.true_camera
    vv, uu = np.mgrid[0:c.height, 0:c.width]
    ray = np.sqrt(((uu - c.cx) / c.fx) ** 2 + ((vv - c.cy) / c.fy) ** 2 + 1.0)
    # Vignetting (SensorModel default 0.2) darkens the airlight like everything else.
    vig = 1.0 - 0.2 * ((uu - c.cx) ** 2 + (vv - c.cy) ** 2) / (c.cx ** 2 + c.cy ** 2)
    a, b = clear.frame(2).left.astype(float), hazy.frame(2).left.astype(float)
    return vig, a, b, depth * ray


def test_haze_is_exponential_toward_the_airlight() -> None:
    """Koschmieder's law per pixel: hazy = clear·e^(−βd) + A·(1 − e^(−βd)), d the distance
    along the pixel's ray (not the camera depth: at the image corners the ray is 1.55× longer),
    A = 200 the airlight; everything after it (vignetting) multiplies both terms."""
    vig, a, b, dist = _haze_pair()
    T = np.exp(-0.01 * np.minimum(dist, 250.0))  # sky: the light's SKY_DISTANCE
    expect = (a - 200.0 * vig) * T + 200.0 * vig
    ok = (a > 2) & (a < 253) & (b > 2) & (b < 253)  # away from clipping
    err = np.abs(b - expect)[ok]
    assert ok.mean() > 0.9
    assert err.max() <= 1.0 + 1e-9  # two roundings to uint8
    assert err.mean() < 0.4


def test_haze_lowers_contrast_as_exp_of_distance() -> None:
    """Contrast among pixels at one distance (2 % bins) scales by e^(−βd).

    An earlier version of this test took the std over all pixels at 40–200 m and found 0.82
    against e^(−β·median) = 0.27: that std is dominated by the haze's own brightness ramp
    A·(1 − e^(−βd)) across the band (std 38 gray levels against 20 for the attenuated
    texture), so it did not measure contrast; within one distance it follows e^(−βd) to < 1 %.
    """
    vig, a, b, dist = _haze_pair()
    seen = []
    for d0 in (4.0, 6.0, 8.0, 12.0, 20.0, 30.0, 40.0, 60.0):
        m = (dist > d0) & (dist < 1.02 * d0) & (a > 2) & (a < 253)
        if m.sum() < 200:
            continue
        ratio = (b / vig)[m].std() / (a / vig)[m].std()
        assert ratio == pytest.approx(math.exp(-0.01 * 1.01 * d0), rel=0.02), d0
        seen.append(d0)
    assert len(seen) >= 3 and max(seen) >= 4 * min(seen)  # a real span of distances


#: Left frames 0, 198, 396 of ``synthetic:lemniscate?preset=rough-site&laps=0.1&noise=0``
#: from the renderer before its speed-up (commit 7279c55, with the haze-along-the-ray fix
#: applied to ``Lighting.maps``), written with ``cv2.imwrite`` (lossless PNG).
ROUGH_REF = Path(__file__).resolve().parents[2] / "data" / "synthetic_rough_site"


@pytest.mark.xdist_group("rough-site")
@pytest.mark.parametrize("index", [0, 198, 396])
def test_rough_site_frames_match_reference_renderer(index: int) -> None:
    """The fast renderer (plane-id depth, float32 light fields, cv2 light ops) draws the
    rough site as the reference renderer did: mean |diff| ≤ 1 gray level, 99th percentile
    ≤ 8, mean and std within 1 (measured: 0.000, 0, ≤ 0.01; max 1 from float rounding)."""
    ref = cv2.imread(str(ROUGH_REF / f"left_{index:03d}.png"), cv2.IMREAD_UNCHANGED)
    assert ref is not None and ref.shape == (480, 752)
    seq = open_synthetic("lemniscate", {"preset": "rough-site", "laps": "0.1", "noise": "0"})
    img = seq.frame(index).left.astype(float)
    ref = ref.astype(float)
    diff = np.abs(img - ref)
    assert diff.mean() <= 1.0
    assert np.percentile(diff, 99) <= 8.0
    assert abs(img.mean() - ref.mean()) <= 1.0 and abs(img.std() - ref.std()) <= 1.0
