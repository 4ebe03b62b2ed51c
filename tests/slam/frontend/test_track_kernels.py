"""The compiled tracking kernels, each called directly and compared with a plain numpy/Python
statement of its definition: projection residuals, Huber cost, robust normal equations (with
Jacobians by central differences through scipy's matrix exponential), the SE(3) exponential,
the LM loop's inlier re-classification, the radius search with its rank tie-break, the stereo
best-Hamming scan and the SAD curves with different left/right row strides.

(``test_pose_opt.py``, ``test_matching.py`` and ``test_stereo.py`` reach these kernels through
their wrappers; here the kernels' own contracts are checked: behind-camera handling, Huber
weights, arbitrary ranks, empty slots, per-side strides.)"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from vslam.slam.frontend import track_kernels as tk

#: (fx, fy, cx, cy, bf): a 752×480 camera with a 0.32 m baseline.
CAM = np.array([450.0, 455.0, 376.0, 240.0, 450.0 * 0.32])


def _hat(xi: NDArray[np.float64]) -> NDArray[np.float64]:
    """4×4 se(3) matrix of (ρ, φ)."""
    rho, phi = xi[:3], xi[3:]
    M = np.zeros((4, 4))
    M[:3, :3] = [[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]]
    M[:3, 3] = rho
    return M


def _exp(xi: NDArray[np.float64]) -> NDArray[np.float64]:
    """SE(3) exponential by scipy's general matrix exponential (independent of the kernel)."""
    return expm(_hat(xi))


def _pose(rng: np.random.Generator, deg: float = 5.0, m: float = 0.3) -> NDArray[np.float64]:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * np.radians(deg)).as_matrix()
    T[:3, 3] = rng.uniform(-m, m, 3)
    return T


def _project(T: NDArray[np.float64], pw: NDArray[np.float64],
             stereo: NDArray[np.bool_]) -> NDArray[np.float64]:
    """(u, v, u_r) of world points under T_cw (third 0 for mono), numpy."""
    fx, fy, cx, cy, bf = CAM
    pc = pw @ T[:3, :3].T + T[:3, 3]
    u = fx * pc[:, 0] / pc[:, 2] + cx
    v = fy * pc[:, 1] / pc[:, 2] + cy
    return np.column_stack([u, v, np.where(stereo, u - bf / pc[:, 2], 0.0)])


def _scene(seed: int, m: int = 80) -> tuple[NDArray[np.float64], ...]:
    """Points 3–20 m ahead, noisy stereo/mono observations of pose T, per-point info."""
    rng = np.random.default_rng(seed)
    pw = np.column_stack([rng.uniform(-6, 6, m), rng.uniform(-2, 2, m), rng.uniform(3, 20, m)])
    T = _pose(rng)
    stereo = rng.random(m) < 0.6
    obs = _project(T, pw, stereo) + rng.normal(0.0, 2.0, (m, 3))
    obs[~stereo, 2] = -1.0
    info = rng.choice([1.0, 1 / 1.44, 1 / 2.07], m)
    return T, pw, obs, stereo, info


def _residuals(T: NDArray[np.float64], pw: NDArray[np.float64], obs: NDArray[np.float64],
               stereo: NDArray[np.bool_]) -> tuple[NDArray[np.float64], ...]:
    m = len(pw)
    e, pc, front = np.empty((m, 3)), np.empty((m, 3)), np.empty(m, dtype=np.bool_)
    tk.pose_residuals(T, pw, obs, stereo, CAM, e, pc, front)
    return e, pc, front


def test_pose_residuals_equal_obs_minus_projection_and_flag_points_behind() -> None:
    """e = obs − proj (third 0 for mono), pc = T·p, front = z > 0; a point behind the camera
    is projected with 1/z replaced by 1 (its residual stays finite)."""
    T, pw, obs, stereo, _ = _scene(0)
    pw = pw.copy()
    pw[:3, 2] = -pw[:3, 2] - 5.0  # behind the camera in the camera frame (T is ~identity)
    e, pc, front = _residuals(T, pw, obs, stereo)
    pc_ref = pw @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(pc, pc_ref, rtol=1e-13, atol=1e-12)
    np.testing.assert_array_equal(front, pc_ref[:, 2] > 1e-6)
    assert not front[:3].any() and front[3:].all()
    ok = front
    e_ref = obs[ok] - _project(T, pw[ok], stereo[ok])
    e_ref[~stereo[ok], 2] = 0.0
    np.testing.assert_allclose(e[ok], e_ref, rtol=1e-12, atol=1e-9)
    fx, fy, cx, cy, bf = CAM  # behind: the kernel's inv_z = 1 projection
    u = fx * pc_ref[:3, 0] + cx
    np.testing.assert_allclose(e[:3, 0], obs[:3, 0] - u, atol=1e-9)
    np.testing.assert_allclose(e[:3, 1], obs[:3, 1] - (fy * pc_ref[:3, 1] + cy), atol=1e-9)
    np.testing.assert_allclose(e[:3, 2], np.where(stereo[:3], obs[:3, 2] - (u - bf), 0.0),
                               atol=1e-9)


@pytest.mark.parametrize("robust", [False, True])
def test_pose_cost_is_huber_over_active_points_plus_1e6_per_point_behind(robust: bool) -> None:
    """cost = Σ_active,front ρ(χ²) + 10⁶·#(active, behind), ρ(s) = s if √s ≤ δ else 2δ√s − δ²
    (Huber on the whitened error) or the plain χ²."""
    T, pw, obs, stereo, info = _scene(1)
    pw = pw.copy()
    pw[:4, 2] = -10.0
    e, _, front = _residuals(T, pw, obs, stereo)
    rng = np.random.default_rng(11)
    active = rng.random(len(pw)) < 0.8
    active[:3] = True  # three active points behind, one inactive
    active[3] = False
    delta = np.sqrt(np.where(stereo, 7.815, 5.991))
    got = tk.pose_cost(e, front, info, active, delta, robust)
    want = 0.0
    for i in range(len(pw)):
        if not active[i]:
            continue
        if not front[i]:
            want += 1e6
            continue
        chi2 = info[i] * float(e[i] @ e[i])
        r = np.sqrt(chi2)
        if robust and r > delta[i]:
            want += 2 * delta[i] * r - delta[i] ** 2
        else:
            want += chi2
    assert got == pytest.approx(want, rel=1e-12)
    assert got >= 3e6  # the three active points behind are counted, the inactive one not
    assert robust == (got < tk.pose_cost(e, front, info, active, delta, False))


def test_robust_normal_equations_equal_weighted_jacobians_by_finite_differences() -> None:
    """H = Σ w·info·JᵀJ, b = Σ w·info·Jᵀe with J = ∂proj(exp(ξ)·T)/∂ξ at 0 (central
    differences, scipy expm) and the Huber weight w = min(1, δ/√χ²); inactive points and
    points behind the camera contribute nothing."""
    T, pw, obs, stereo, info = _scene(2, m=60)
    pw = pw.copy()
    pw[0, 2] = -8.0  # behind
    e, pc, front = _residuals(T, pw, obs, stereo)
    active = np.ones(len(pw), bool)
    active[1:4] = False
    delta = np.full(len(pw), 2.0)  # small: many observations are down-weighted
    H, b = tk.pose_normal_equations(e, pc, front, stereo, info, active, delta, True, CAM)
    h = 1e-6
    J = np.zeros((len(pw), 3, 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        J[:, :, k] = (_project(_exp(d) @ T, pw, stereo) - _project(_exp(-d) @ T, pw, stereo)) / (
            2 * h)
    chi2 = info * np.einsum("ij,ij->i", e, e)
    w = np.minimum(1.0, delta / np.sqrt(chi2))
    assert (w < 1).sum() > 10 and (w == 1).sum() > 3  # both Huber branches are exercised
    use = active & front
    wi = (w * info)[use]
    H_ref = np.einsum("m,mik,mil->kl", wi, J[use], J[use])
    b_ref = np.einsum("m,mik,mi->k", wi, J[use], e[use])
    np.testing.assert_allclose(H, H_ref, rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(b, b_ref, rtol=1e-5, atol=1e-3)
    np.testing.assert_array_equal(H, H.T)


@pytest.mark.parametrize("scale", [0.0, 1e-10, 1e-5, 0.3, 2.5])
def test_se3_exp_equals_the_matrix_exponential(scale: float) -> None:
    """The kernel's closed-form SE(3) exponential (Rodrigues, left Jacobian, small-angle
    series below 1e-8 rad) equals expm of the se(3) matrix, at zero, tiny and large angles."""
    rng = np.random.default_rng(3)
    xi = np.concatenate([rng.normal(size=3), rng.normal(size=3) * scale])
    np.testing.assert_allclose(tk._se3_exp(xi), _exp(xi), rtol=1e-10, atol=1e-12)


def test_levenberg_marquardt_finds_the_pose_and_reclassifies_inliers_by_chi2() -> None:
    """From a pose 0.3 m and ~6° off, noise-free stereo and mono observations of the true
    pose plus 15 gross outliers: the returned pose is the truth, its rotation orthonormal,
    and the returned inliers are exactly {front and info·|e|² ≤ thr} recomputed at it."""
    rng = np.random.default_rng(4)
    m = 120
    pw = np.column_stack([rng.uniform(-6, 6, m), rng.uniform(-2, 2, m), rng.uniform(4, 25, m)])
    T_true = _pose(rng, deg=3.0, m=0.2)
    stereo = rng.random(m) < 0.5
    obs = _project(T_true, pw, stereo)
    obs[~stereo, 2] = -1.0
    bad = np.zeros(m, bool)
    bad[rng.choice(m, 15, replace=False)] = True
    obs[bad, :2] += rng.uniform(15, 40, (15, 2)) * rng.choice([-1, 1], (15, 2))
    info = np.ones(m)
    thr = np.where(stereo, 7.815, 5.991)
    T0 = _exp(np.array([0.2, -0.1, 0.15, 0.05, -0.06, 0.04])) @ T_true
    T, inl = tk.pose_levenberg_marquardt(T0, pw, obs, info, stereo, thr, CAM, 4, 10)
    np.testing.assert_allclose(T, T_true, atol=1e-7)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    np.testing.assert_array_equal(inl, ~bad)
    e, _, front = _residuals(T, pw, obs, stereo)
    np.testing.assert_array_equal(inl, front & (info * np.einsum("ij,ij->i", e, e) <= thr))


def _popcount(a: NDArray[np.uint8], b: NDArray[np.uint8]) -> int:
    return int(np.unpackbits(a ^ b).sum())


def _projection_reference(
    xy: NDArray[np.float64], oc: NDArray[np.int32], fdesc: NDArray[np.uint8],
    ok: NDArray[np.bool_], fur: NDArray[np.float64], rank: NDArray[np.int64],
    uv: NDArray[np.float64], radius: NDArray[np.float64], desc: NDArray[np.uint8],
    lo: NDArray[np.int64], hi: NDArray[np.int64], ur: NDArray[np.float64], use_right: bool,
    th: int, ratio: float, any_level: bool,
) -> tuple[list[int], list[int], list[int]]:
    """The docstring's rule, every feature checked: best/second by (distance, rank), th and
    ratio (< 0: none) tests, then per feature the smallest distance, then the lowest point."""
    best: dict[int, tuple[int, int]] = {}
    for p in range(len(uv)):
        keep = (((xy - uv[p]) ** 2).sum(1) <= radius[p] ** 2) & ok & (lo[p] <= oc) & (oc <= hi[p])
        if use_right:
            keep &= (fur < 0) | (np.abs(ur[p] - fur) <= radius[p])
        cands = [(_popcount(desc[p], fdesc[f]), int(rank[f]), int(f)) for f in np.flatnonzero(keep)]
        if not cands:
            continue
        cands.sort()
        d1, _, f1 = cands[0]
        if d1 > th:
            continue
        if ratio >= 0 and len(cands) > 1:
            d2, _, f2 = cands[1]
            if (any_level or oc[f2] == oc[f1]) and d1 > ratio * d2:
                continue
        if f1 not in best or d1 < best[f1][0]:
            best[f1] = (d1, p)
    fs = sorted(best)
    return [best[f][1] for f in fs], fs, [best[f][0] for f in fs]


@pytest.mark.parametrize(("th", "ratio", "any_level", "use_right"),
                         [(100, -1.0, False, True), (60, 0.8, False, True),
                          (100, 0.9, True, False)])
def test_projection_best_matches_follow_the_rule_with_arbitrary_ranks(
    th: int, ratio: float, any_level: bool, use_right: bool
) -> None:
    """With a random rank permutation (not the k-d tree's order) and few distinct descriptors
    (many equal distances), the grid scan equals the brute-force statement of its rule."""
    rng = np.random.default_rng(5)
    n, m = 400, 150
    xy = rng.uniform([0, 0], [300, 200], (n, 2))
    oc = rng.integers(0, 6, n).astype(np.int32)
    base = rng.integers(0, 256, (5, 32), dtype=np.uint8)
    fdesc = base[rng.integers(0, 5, n)] ^ (rng.random((n, 32)) < 0.03).astype(np.uint8)
    ok = rng.random(n) < 0.9
    fur = np.where(rng.random(n) < 0.7, xy[:, 0] - rng.uniform(1, 25, n), -1.0)
    rank = rng.permutation(n).astype(np.int64)
    uv = np.concatenate([xy[rng.integers(0, n, m - 10)] + rng.normal(0, 3, (m - 10, 2)),
                         rng.uniform(-80, 380, (10, 2))])
    radius = rng.uniform(2, 30, m)
    desc = base[rng.integers(0, 5, m)]
    lvl = rng.integers(0, 6, m).astype(np.int64)
    ur = uv[:, 0] - rng.uniform(1, 25, m)
    got = tk.projection_best_matches(
        xy, oc, fdesc.view(np.uint64), ok, fur, rank, uv, radius, desc.view(np.uint64),
        lvl - 1, lvl + 1, ur, use_right, th, ratio, any_level)
    want = _projection_reference(xy, oc, fdesc, ok, fur, rank, uv, radius, desc, lvl - 1,
                                 lvl + 1, ur, use_right, th, ratio, any_level)
    assert len(want[0]) > 20
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, np.asarray(w, np.int64))


def test_stereo_best_hamming_scans_the_three_slots_and_reports_none_as_minus_one() -> None:
    """Per left keypoint i, the smallest Hamming distance over entry_right[first[s]:last[s]]
    for s = 3i..3i+2, ties to the smallest right index; no candidates: (1<<30, -1)."""
    rng = np.random.default_rng(6)
    n_l, n_r = 40, 60
    patterns = rng.integers(0, 256, (4, 32), dtype=np.uint8)
    dl = patterns[rng.integers(0, 4, n_l)] ^ (rng.random((n_l, 32)) < 0.03).astype(np.uint8)
    dr = patterns[rng.integers(0, 4, n_r)] ^ (rng.random((n_r, 32)) < 0.03).astype(np.uint8)
    entry = rng.integers(0, n_r, 400).astype(np.int64)
    first = rng.integers(0, 390, 3 * n_l).astype(np.int64)
    last = first + rng.integers(0, 8, 3 * n_l)
    last[:3] = first[:3]  # keypoint 0: three empty slots
    dist, best = tk.stereo_best_hamming(first, last, entry, dl.view(np.uint64),
                                        dr.view(np.uint64))
    for i in range(n_l):
        cands = [(_popcount(dl[i], dr[r]), int(r))
                 for s in range(3 * i, 3 * i + 3) for r in entry[first[s]:last[s]]]
        d_ref, r_ref = min(cands) if cands else (1 << 30, -1)
        assert (dist[i], best[i]) == (d_ref, r_ref), i
    assert best[0] == -1


def test_sad_curves_with_different_left_and_right_strides() -> None:
    """Σ |(L − L_c) − (R_s − R_s,c)| over the (2w+1)² window at each shift −L..L, with the left
    and right windows read from flat images of different widths (per-side row strides)."""
    rng = np.random.default_rng(7)
    left = rng.integers(0, 256, (40, 50), dtype=np.uint8)
    right = rng.integers(0, 256, (40, 63), dtype=np.uint8)
    w, big_l, k = 3, 4, 30
    vl = rng.integers(w, 40 - w, k)
    ul = rng.integers(w, 50 - w, k)
    ur = rng.integers(w + big_l, 63 - w - big_l, k)
    at_l = (vl * 50 + ul).astype(np.int64)
    at_r = (vl * 63 + ur).astype(np.int64)
    got = tk.sad_curves(left.ravel(), right.ravel(), at_l, at_r, np.full(k, 50, np.int64),
                        np.full(k, 63, np.int64), w, big_l)
    li, ri = left.astype(np.int64), right.astype(np.int64)
    for i in range(k):
        v, u = vl[i], ul[i]
        wl = li[v - w:v + w + 1, u - w:u + w + 1] - li[v, u]
        for s in range(-big_l, big_l + 1):
            c = ur[i] + s
            wr = ri[v - w:v + w + 1, c - w:c + w + 1] - ri[v, c]
            assert got[i, s + big_l] == np.abs(wl - wr).sum(), (i, s)
