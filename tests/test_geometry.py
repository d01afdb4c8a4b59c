"""Geometry against hand-computed cases and closed forms."""

import numpy as np
import pytest

from aquastereo.errors import InputError
from aquastereo.geometry import (
    depth_to_disparity, depth_to_range, disparity_to_depth, fill_disparity_holes, lr_consistency,
    occlusion_mask, range_to_depth, right_view_disparity, warp_right_to_left,
)
from aquastereo.sample import Calibration, StereoSample

CAL = Calibration(fx=100.0, fy=120.0, cx=10.0, cy=5.0, baseline=0.5, doffs=2.0)


def test_depth_disparity_round_trip_with_doffs():
    d = np.array([[0.0, 8.0, 48.0, np.nan]])
    z = disparity_to_depth(d, CAL)
    assert z[0, 1] == pytest.approx(100 * 0.5 / 10.0)
    assert np.allclose(depth_to_disparity(z, CAL), d, equal_nan=True)


def test_range_is_depth_times_ray_length():
    z = np.full((11, 21), 2.0, np.float32)
    r = depth_to_range(z, CAL)
    assert r[5, 10] == pytest.approx(2.0)
    # pixel (u=20, v=0): ray (0.1, -5/120, 1)
    assert r[0, 20] == pytest.approx(2.0 * np.sqrt(1 + 0.1**2 + (5 / 120) ** 2), rel=1e-6)
    assert np.allclose(range_to_depth(r, CAL), z)


def test_backward_warp_integer_shift_is_exact():
    rng = np.random.default_rng(0)
    right = rng.random((4, 12, 3)).astype(np.float32)
    d = np.full((4, 12), 3.0, np.float32)
    out = warp_right_to_left(right, d)
    assert np.allclose(out[:, 3:], right[:, :-3])
    assert np.isnan(out[:, :3]).all()  # lands outside the right image


def test_occlusion_mask_hand_case():
    # A foreground block (d=5) at x=8..11 over background d=2: background pixels
    # x=9,10,11 would land at 7,8,9 ... those hidden behind the block are x in (8-? ).
    d = np.full((1, 20), 2.0)
    d[0, 8:12] = 5.0
    occ = occlusion_mask(d)
    # Background pixel x lands at x-2; the block covers right columns 3..6 (+-0.5).
    expected = np.zeros(20, bool)
    expected[[5, 6, 7]] = True  # land at 3, 4, 5 (x=8 would land at 6 but it is the block)
    assert np.array_equal(occ[0], expected)


def test_right_view_disparity_hand_case():
    d = np.full((1, 20), 2.0)
    d[0, 8:12] = 5.0
    dr, xs = right_view_disparity(d)
    assert np.allclose(dr[0, 3:7], 5.0) and np.allclose(xs[0, 3:7], [8, 9, 10, 11])
    assert np.isnan(dr[0, 7:10]).all()  # disoccluded background behind the block
    assert np.allclose(dr[0, 10:18], 2.0) and np.allclose(xs[0, 10:18], np.arange(12, 20))


def test_right_view_disparity_cuts_on_depth_with_doffs():
    """Neighbours 2.0 and 2.4 px apart differ by 20 % in d but, with doffs 100, by 0.4 % in depth (d + doffs):
    one surface (a slanted segment spans the right pixels between them) exactly as the mesh cuts on z."""
    d = np.full((1, 12), 2.0)
    d[0, :6] = 2.4  # near on the left: the right view could see a gap behind the step
    plain, _ = right_view_disparity(d)  # doffs 0: a depth step of 20 %, cut: right pixel 3 is disoccluded
    with_doffs, _ = right_view_disparity(d, doffs=100.0)  # one slanted surface: pixel 3 lies on it
    assert np.isnan(plain[0, 3]) and np.isfinite(with_doffs[0, 3])
    assert 2.0 < with_doffs[0, 3] < 2.4


def test_fill_holes_takes_the_farther_side():
    d = np.array([[5.0, np.nan, np.nan, 2.0, np.nan]])
    assert np.array_equal(fill_disparity_holes(d), [[5.0, 2.0, 2.0, 2.0, 2.0]])


def test_lr_consistency_of_a_perfect_and_a_broken_pair():
    rng = np.random.default_rng(1)
    right = rng.random((8, 40, 3)).astype(np.float32)
    d = np.full((8, 40), 4.0, np.float32)
    left = np.zeros_like(right)
    left[:, 4:] = right[:, :-4]
    ok = lr_consistency(left, right, d)
    assert ok.warp_error == pytest.approx(0.0, abs=1e-6) and ok.break_px == 0.0 and ok.n == 8 * 36
    broken = left.copy()
    broken[:2, 4:] += 0.5  # 2 of 8 rows off by 0.5
    bad = lr_consistency(np.clip(broken, 0, 2), right, d)
    assert bad.break_px == pytest.approx(25.0)


def test_sample_rejects_bad_input():
    img = np.zeros((4, 5, 3), np.float32)
    with pytest.raises(InputError, match="differ in size"):
        StereoSample(img, np.zeros((4, 6, 3)), np.ones((4, 5)), CAL)
    with pytest.raises(InputError, match="shape"):
        StereoSample(img, img, np.ones((5, 4)), CAL)
    with pytest.raises(InputError, match="no valid pixel"):
        StereoSample(img, img, np.full((4, 5), np.nan), CAL)
    with pytest.raises(InputError, match="negative"):
        StereoSample(img, img, -np.ones((4, 5)), CAL)
    with pytest.raises(InputError, match="baseline"):
        Calibration(fx=1, fy=1, cx=0, cy=0, baseline=0)
    with pytest.raises(InputError, match="focal"):
        Calibration(fx=-1, fy=1, cx=0, cy=0, baseline=1)
