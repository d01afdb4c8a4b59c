"""Metrics and protocols on hand-computed cases."""

import math

import numpy as np
import pytest
import torch

from aquastereo.errors import InputError
from aquastereo.stereo.metrics import (bad_error, counted_mask, d1_error, end_point_error, fill_background,
                                       image_stats, reduce_stats)
from aquastereo.stereo.protocols import PROTOCOLS, get_protocol

torch.set_num_threads(1)
nan, inf = float("nan"), float("inf")


def test_epe_hand_computed_ignores_nan_and_inf_ground_truth():
    gt = np.array([[1.0, 2.0], [3.0, nan]], dtype=np.float32)
    pred = np.array([[2.0, 2.0], [5.0, 100.0]], dtype=np.float32)
    assert float(end_point_error(pred, gt)) == pytest.approx(1.0)  # (1 + 0 + 2) / 3
    gt_inf = gt.copy()
    gt_inf[1, 1] = inf  # Middlebury's marker: also not counted
    assert float(end_point_error(pred, gt_inf)) == pytest.approx(1.0)


def test_d1_five_percent_term_above_60px():
    # gt 100: err 4 > 3 px but < 5 % (5 px) -> inlier; err 6 -> outlier.
    # gt 70: err 3.2 > 3 but < 3.5 -> inlier; gt 10: err 3.5 > 3 and > 0.5 -> outlier; gt 40: err 2.9 -> inlier.
    gt = np.array([[100.0, 100.0, 70.0, 10.0, 40.0]], dtype=np.float32)
    pred = np.array([[104.0, 106.0, 73.2, 13.5, 42.9]], dtype=np.float32)
    assert float(d1_error(pred, gt)) == pytest.approx(2 / 5)
    # Without the relative term (plain bad-3) all but the last are outliers.
    assert float(bad_error(pred, gt, 3.0)) == pytest.approx(4 / 5)


def test_non_finite_prediction_counts_as_infinite_error():
    gt = np.array([[10.0, 20.0]], dtype=np.float32)
    pred = np.array([[10.0, nan]], dtype=np.float32)
    assert math.isinf(float(end_point_error(pred, gt)))
    assert float(d1_error(pred, gt)) == pytest.approx(0.5)
    pred_inf = np.array([[inf, 20.0]], dtype=np.float32)
    assert float(d1_error(pred_inf, gt)) == pytest.approx(0.5)


def test_image_versus_pooled_averaging():
    # image 1: 1 pixel, error 4 (outlier); image 2: 3 pixels, error 0.
    gt = np.full((2, 1, 4), nan, dtype=np.float32)
    gt[0, 0, 0] = 10.0
    gt[1, 0, :3] = 10.0
    pred = np.full((2, 1, 4), 10.0, dtype=np.float32)
    pred[0, 0, 0] = 14.0
    assert float(end_point_error(pred, gt, reduction="image")) == pytest.approx(2.0)   # (4 + 0) / 2
    assert float(end_point_error(pred, gt, reduction="pooled")) == pytest.approx(1.0)  # 4 / 4
    assert float(d1_error(pred, gt, reduction="image")) == pytest.approx(0.5)
    assert float(d1_error(pred, gt, reduction="pooled")) == pytest.approx(0.25)
    per = end_point_error(pred, gt, reduction="none")
    assert per.tolist() == pytest.approx([4.0, 0.0])
    stats = image_stats(pred, gt, taus=(1.0,))
    assert reduce_stats(stats, "pixel")["d1"] == pytest.approx(25.0)
    assert reduce_stats(stats, "image")["bad"]["1"] == pytest.approx(50.0)


def test_batched_equals_per_image():
    rng = np.random.default_rng(0)
    gt = rng.uniform(1, 150, (3, 8, 9)).astype(np.float32)
    gt[rng.random(gt.shape) < 0.2] = nan
    pred = gt + rng.normal(0, 4, gt.shape).astype(np.float32)
    batch = end_point_error(pred, gt, reduction="none")
    for i in range(3):
        assert float(batch[i]) == pytest.approx(float(end_point_error(pred[i], gt[i])))
    m = np.isfinite(gt)
    err = np.abs(pred - gt)[m]
    ref = np.mean((err > 3) & (err > 0.05 * gt[m]))
    assert float(d1_error(torch.from_numpy(pred), torch.from_numpy(gt), reduction="pooled")) == pytest.approx(ref)


def test_protocol_pixel_selection():
    gt = np.array([[0.0, 0.5, 191.9, 192.0, 300.0, nan]], dtype=np.float32)
    paper = get_protocol("paper")
    assert counted_mask(gt, paper).tolist() == [[False, True, True, False, False, False]]
    assert counted_mask(gt, get_protocol("kitti")).tolist() == [[False, True, True, True, True, False]]
    sf = counted_mask(np.array([[-10.0, 191.0, -192.0]], dtype=np.float32), get_protocol("sceneflow"))
    assert sf.tolist() == [[True, True, False]]
    valid = np.array([[True, False, True, True, True, True]])
    assert counted_mask(gt, paper, valid=valid).tolist() == [[False, False, True, False, False, False]]
    noc = np.array([[True, True, False, True, True, True]])
    assert counted_mask(gt, get_protocol("middlebury"), noc=noc).tolist() == [[False, True, False, True, True, False]]


def test_protocols_are_named_data():
    assert get_protocol("uwstereo") is get_protocol("paper")
    for name in ("paper", "kitti", "middlebury", "eth3d", "sceneflow"):
        d = PROTOCOLS[name].to_dict()
        assert d["name"] == name and {"max_disp", "region", "averaging", "outlier_abs", "outlier_rel"} <= set(d)
    assert get_protocol("kitti").averaging == "pixel"
    assert get_protocol("middlebury").outlier_abs == 2.0 and get_protocol("middlebury").outlier_rel is None
    assert get_protocol("eth3d").outlier_abs == 1.0
    with pytest.raises(InputError, match="unknown protocol"):
        get_protocol("nope")


def test_fill_background_like_the_kitti_devkit():
    d = np.array([[nan, 5.0, nan, nan, 3.0, nan],
                  [nan, nan, nan, nan, nan, nan],
                  [1.0, -1.0, 8.0, nan, 9.0, 2.0]], dtype=np.float32)
    out, n = fill_background(d)
    assert n == 12
    assert out[0].tolist() == [5.0, 5.0, 3.0, 3.0, 3.0, 3.0]
    assert out[2].tolist() == [1.0, 1.0, 8.0, 8.0, 9.0, 2.0]
    assert out[1].tolist() == out[0].tolist()  # an empty row takes the nearest filled row
