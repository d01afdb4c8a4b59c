"""Metrics and protocols on hand-computed cases."""

import math

import numpy as np
import pytest
import torch

from aquastereo.errors import InputError
from aquastereo.stereo import metrics
from aquastereo.stereo.metrics import (bad_error, counted_mask, d1_error, end_point_error, fill_background,
                                       image_stats, reduce_stats)
from aquastereo.stereo.protocols import PROTOCOLS, Protocol, get_protocol, stored_outlier_key

torch.set_num_threads(1)
nan, inf = float("nan"), float("inf")


def test_epe_hand_computed_ignores_nan_and_inf_ground_truth():
    gt = np.array([[1.0, 2.0], [3.0, nan]], dtype=np.float32)
    pred = np.array([[2.0, 2.0], [5.0, 100.0]], dtype=np.float32)
    assert float(end_point_error(pred, gt)) == pytest.approx(1.0)  # (1 + 0 + 2) / 3
    gt_inf = gt.copy()
    gt_inf[1, 1] = inf  # Middlebury's marker: also not counted
    assert float(end_point_error(pred, gt_inf)) == pytest.approx(1.0)


def test_d1_five_percent_term_above_60px(device):
    # gt 100: err 4 > 3 px but < 5 % (5 px) -> inlier; err 6 -> outlier.
    # gt 70: err 3.2 > 3 but < 3.5 -> inlier; gt 10: err 3.5 > 3 and > 0.5 -> outlier; gt 40: err 2.9 -> inlier.
    gt = torch.tensor([[100.0, 100.0, 70.0, 10.0, 40.0]], device=device)
    pred = torch.tensor([[104.0, 106.0, 73.2, 13.5, 42.9]], device=device)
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
    assert reduce_stats(stats, "pixel")["d1"] == pytest.approx(25.0)  # the default test is D1
    assert reduce_stats(stats, "image")["bad"]["1"] == pytest.approx(50.0)


def test_batched_equals_per_image(device):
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
    on = [torch.from_numpy(a).to(device) for a in (pred, gt)]
    assert float(d1_error(*on, reduction="pooled")) == pytest.approx(ref)
    torch.testing.assert_close(end_point_error(*on, reduction="none").cpu().double(), torch.as_tensor(batch).cpu().double())


def test_protocol_pixel_selection():
    gt = np.array([[0.0, 0.5, 191.9, 192.0, 300.0, nan]], dtype=np.float32)
    paper = get_protocol("paper-kitti")  # the authors' validate_kitti: d > 0 and |d| < 192
    assert counted_mask(gt, paper).tolist() == [[False, True, True, False, False, False]]
    # the authors' validate_UWStereo: every value with |d| < 192, zero and negative included
    uw = counted_mask(np.array([[0.0, -5.0, 191.9, -192.0, nan]], dtype=np.float32), get_protocol("paper"))
    assert uw.tolist() == [[True, True, True, False, False]]
    assert counted_mask(gt, get_protocol("kitti")).tolist() == [[False, True, True, True, True, False]]
    sf = counted_mask(np.array([[-10.0, 191.0, -192.0]], dtype=np.float32), get_protocol("sceneflow"))
    assert sf.tolist() == [[True, True, False]]
    psf = counted_mask(np.array([[-10.0, 767.0, -768.0, 0.0]], dtype=np.float32), get_protocol("paper-sceneflow"))
    assert psf.tolist() == [[True, True, False, True]]
    valid = np.array([[True, False, True, True, True, True]])
    assert counted_mask(gt, paper, valid=valid).tolist() == [[False, False, True, False, False, False]]
    noc = np.array([[True, True, False, True, True, True]])
    assert counted_mask(gt, get_protocol("middlebury"), noc=noc).tolist() == [[False, True, False, True, True, False]]


def test_protocols_are_named_data():
    assert get_protocol("uwstereo") is get_protocol("paper") is get_protocol("paper-uwstereo")
    for name in ("paper-uwstereo", "kitti", "middlebury", "eth3d", "sceneflow"):
        d = PROTOCOLS[name].to_dict()
        assert d["name"] == name and {"max_disp", "region", "averaging", "outlier_abs", "outlier_rel"} <= set(d)
    assert get_protocol("kitti").averaging == "pixel"
    assert get_protocol("middlebury").outlier_abs == 2.0 and get_protocol("middlebury").outlier_rel is None
    assert get_protocol("eth3d").outlier_abs == 1.0
    with pytest.raises(InputError, match="unknown protocol"):
        get_protocol("nope")


def test_the_outlier_key_says_what_the_number_is():
    """``d1`` is KITTI's D1 only; a bad-N protocol stores its rate under its own name."""
    for name, proto in PROTOCOLS.items():
        d1 = proto.outlier_abs == 3.0 and proto.outlier_rel == 0.05
        assert (proto.outlier_key == "d1") == d1 and (proto.outlier_name == "D1") == d1, name
        assert proto.to_dict()["outlier_key"] == proto.outlier_key
    assert get_protocol("kitti").outlier_key == "d1"
    # the authors' code counts err > 3 px alone (the paper's text says max(3 px, 5 %)): bad-3.0, not D1
    assert get_protocol("paper").outlier_key == "bad3.0" and get_protocol("paper-kitti").outlier_key == "bad3.0"
    assert get_protocol("middlebury").outlier_key == "bad2.0" and get_protocol("middlebury").outlier_name == "bad-2.0"
    assert get_protocol("eth3d").outlier_key == "bad1.0"
    with pytest.raises(InputError, match="'d1' and the name 'D1' are for KITTI's D1"):
        Protocol("mine", "bad-2.0 under the D1 key", outlier_abs=2.0, outlier_rel=None, outlier_name="bad-2.0")
    with pytest.raises(InputError, match="are for KITTI's D1"):
        Protocol("mine", "D1 under another key", outlier_key="bad3.0", outlier_name="bad-3.0")
    with pytest.raises(InputError, match="not a free result key"):
        Protocol("mine", "a key that collides", outlier_abs=2.0, outlier_rel=None, outlier_name="bad-2.0",
                 outlier_key="epe")
    # results written before the key existed hold every outlier rate under d1
    assert stored_outlier_key({"name": "middlebury", "outlier_name": "bad-2.0"}) == "d1"
    assert stored_outlier_key(get_protocol("middlebury").to_dict()) == "bad2.0"
    assert stored_outlier_key(get_protocol("middlebury")) == "bad2.0"


# --- torch against NumPy -----------------------------------------------------------------------

def _numpy_stats(pred, gt, mask, abs_thresh, rel_thresh, taus):
    """The same per-image sums in plain vectorised NumPy: n, error sum, outliers, bad counts."""
    with np.errstate(invalid="ignore"):
        m = mask & np.isfinite(gt)
        err = np.abs(pred - gt)
        err[~np.isfinite(err)] = np.inf
        err = np.where(m, err, 0.0)
        thr = abs_thresh if rel_thresh is None else np.maximum(abs_thresh, rel_thresh * np.abs(gt))
        return (np.count_nonzero(m, axis=(1, 2)), err.sum(axis=(1, 2), dtype=np.float64),
                np.count_nonzero(err > thr, axis=(1, 2)), [np.count_nonzero(err > t, axis=(1, 2)) for t in taus])


def _holey(rng, shape):
    gt = rng.uniform(-5, 250, shape).astype(np.float32)
    gt[rng.random(shape) < 0.15] = nan
    gt[rng.random(shape) < 0.02] = inf
    gt[rng.random(shape) < 0.01] = -inf
    pred = (np.nan_to_num(gt, nan=50.0, posinf=50.0, neginf=50.0) + rng.normal(0, 4, shape)).astype(np.float32)
    holes = rng.random(shape) < 0.002
    holes[1:] = False  # holes where pixels count in the first image only: the others keep a finite EPE
    pred[holes] = nan
    pred[0, 0, :3] = [inf, -inf, nan]
    mask = rng.random(shape) < 0.8
    pred[~mask & (rng.random(shape) < 0.2)] = nan  # holes where nothing counts change nothing
    return pred, gt, mask


@pytest.mark.parametrize("protocol", ["paper", "middlebury"])
def test_torch_and_numpy_agree_on_every_metric(protocol, monkeypatch):
    proto = get_protocol(protocol)
    rng = np.random.default_rng(3)
    pred, gt, mask = _holey(rng, (5, 61, 203))
    monkeypatch.setattr(metrics, "_STEP", 2000)  # many steps, blocks of rows on the threads
    torch.set_num_threads(2)
    try:
        s = image_stats(pred, gt, torch.from_numpy(mask), proto.outlier_abs, proto.outlier_rel, proto.bad_taus)
    finally:
        torch.set_num_threads(1)
    n, err_sum, outliers, bad = _numpy_stats(pred, gt, mask, proto.outlier_abs, proto.outlier_rel, proto.bad_taus)
    assert s.n.tolist() == n.tolist() and s.outliers.tolist() == outliers.tolist()
    assert [s.bad[t].tolist() for t in proto.bad_taus] == [b.tolist() for b in bad]
    assert math.isinf(float(s.err_sum[0])) and math.isinf(err_sum[0])
    assert s.err_sum[1:].numpy() == pytest.approx(err_sum[1:], rel=1e-12)
    # every rate the evaluation reports, per image and averaged both ways
    for averaging in ("image", "pixel"):
        got = reduce_stats(s, averaging, proto.outlier_key)
        per = (lambda c: c / n) if averaging == "image" else (lambda c: c.sum() / n.sum())
        mean = np.mean if averaging == "image" else (lambda x: x)
        assert set(got) == {"epe", proto.outlier_key, "bad"}
        assert math.isinf(got["epe"])
        assert got[proto.outlier_key] == pytest.approx(100 * mean(per(outliers)), rel=1e-12)
        for t, c in zip(proto.bad_taus, bad):
            assert got["bad"][f"{t:g}"] == pytest.approx(100 * mean(per(c)), rel=1e-12)
    # without the image with holes the EPE is finite and equal
    finite = image_stats(pred[1:], gt[1:], mask[1:], proto.outlier_abs, proto.outlier_rel)
    assert float(finite.err_sum.sum() / finite.n.sum()) == pytest.approx(err_sum[1:].sum() / n[1:].sum(), rel=1e-12)


def test_hand_computed_small_case_every_metric():
    # one image, 2 x 4; the mask drops (1, 3), gt drops (1, 2) (NaN); the prediction has a hole at (1, 1)
    gt = np.array([[[10.0, 100.0, 40.0, 2.0], [20.0, 30.0, nan, 5.0]]], dtype=np.float32)
    pred = np.array([[[10.5, 104.0, 43.5, 0.0], [22.5, nan, 1.0, 50.0]]], dtype=np.float32)
    mask = np.array([[[True, True, True, True], [True, True, True, False]]])
    # counted: (0,0) err .5, (0,1) err 4, (0,2) err 3.5, (0,3) err 2, (1,0) err 2.5, (1,1) a hole: 6 pixels
    s = image_stats(pred, gt, mask, 3.0, 0.05, (1.0, 2.0, 3.0))
    assert float(s.n[0]) == 6 and math.isinf(float(s.err_sum[0]))
    assert float(s.outliers[0]) == 2  # D1: (0,2) 3.5 > 3 and > 2; the hole. (0,1): 4 < 5 % of 100
    assert [float(s.bad[t][0]) for t in (1.0, 2.0, 3.0)] == [5, 4, 3]  # 2.0 is not > 2.0
    filled = pred.copy()
    filled[0, 1, 1] = 30.0
    s = image_stats(filled, gt, mask, 2.0, None, (0.5, 4.0))  # the middlebury test, bad-2.0
    assert float(s.err_sum[0]) == pytest.approx(0.5 + 4 + 3.5 + 2 + 2.5)
    assert float(s.epe()[0]) == pytest.approx(12.5 / 6)
    assert float(s.outliers[0]) == 3 and [float(s.bad[t][0]) for t in (0.5, 4.0)] == [4, 0]
    out = reduce_stats(s, "image", "bad2.0")
    assert out == {"epe": pytest.approx(12.5 / 6), "bad2.0": pytest.approx(50.0),
                   "bad": {"0.5": pytest.approx(400 / 6), "4": 0.0}}


def test_the_numbers_do_not_depend_on_batch_steps_or_threads(monkeypatch):
    rng = np.random.default_rng(5)
    pred, gt, mask = _holey(rng, (3, 37, 150))
    def table(*a):
        s = image_stats(*a, taus=(1.0, 2.0, 3.0))
        return torch.stack([s.n, s.err_sum, s.outliers, *s.bad.values()], 1)
    ref = table(pred, gt, torch.from_numpy(mask))
    for step, threads in ((32767, 1), (151, 2), (1000, 3), (10 ** 6, 2)):
        monkeypatch.setattr(metrics, "_STEP", step)
        torch.set_num_threads(threads)
        try:
            assert torch.equal(table(pred, gt, torch.from_numpy(mask)), ref)
            assert torch.equal(torch.cat([table(pred[i], gt[i], mask[i]) for i in range(3)]), ref)
        finally:
            torch.set_num_threads(1)


def test_masks_broadcast_and_bad_shapes_are_refused():
    gt = np.full((2, 3, 4), 10.0, dtype=np.float32)
    pred = gt + 5
    one = np.ones((3, 4), dtype=np.uint8) * 255  # any non-zero counts
    assert image_stats(pred, gt, one).n.tolist() == [12, 12]
    with pytest.raises(ValueError, match="does not fit"):
        image_stats(pred, gt, np.ones((3, 3, 4), bool))
    with pytest.raises(ValueError, match="differ"):
        image_stats(pred[:, :2], gt)
    with pytest.raises(ValueError, match="positive"):
        image_stats(pred, gt, taus=(0.0,))
    with pytest.raises(ValueError, match="H x W or B x H x W"):
        image_stats(pred[None], gt[None])
    empty = image_stats(np.zeros((2, 0, 4), np.float32), np.zeros((2, 0, 4), np.float32))
    assert empty.n.tolist() == [0, 0] and empty.err_sum.tolist() == [0, 0]


def test_fill_background_like_the_kitti_devkit():
    d = np.array([[nan, 5.0, nan, nan, 3.0, nan],
                  [nan, nan, nan, nan, nan, nan],
                  [1.0, -1.0, 8.0, nan, 9.0, 2.0]], dtype=np.float32)
    out, n = fill_background(d)
    assert n == 12
    assert out[0].tolist() == [5.0, 5.0, 3.0, 3.0, 3.0, 3.0]
    assert out[2].tolist() == [1.0, 1.0, 8.0, 8.0, 9.0, 2.0]
    assert out[1].tolist() == out[0].tolist()  # an empty row takes the nearest filled row


def test_paper_resolves_to_the_authors_rule_per_dataset():
    """``paper`` is what the authors' evaluate_stereo.py does for each dataset."""
    from aquastereo.stereo.protocols import resolve_protocol

    want = {"uwstereo": "paper-uwstereo", "kitti15": "paper-kitti", "kitti12": "paper-kitti",
            "sceneflow": "paper-sceneflow", "middlebury": "paper-middlebury", "eth3d": "paper-eth3d"}
    for dataset, name in want.items():
        assert resolve_protocol("paper", dataset).name == name
    flsea = resolve_protocol("paper", "flsea")
    assert flsea.name == "paper-uwstereo" and "evaluates no flsea" in flsea.source
    assert resolve_protocol("kitti", "uwstereo").name == "kitti"  # a named rule is used as it is
    mb, eth = resolve_protocol("paper", "middlebury"), resolve_protocol("paper", "eth3d")
    assert (mb.outlier_abs, mb.region, eth.outlier_abs, eth.region) == (2.0, "noc", 1.0, "noc")
    d = get_protocol("paper").to_dict()
    assert d["outlier_averaging"] == "pixel" and d["averaging"] == "image" and d["negative_gt"] == "count"
    assert "|d_gt| < 192" in d["mask"] and "err > 3 px" in d["outlier"] and "pooled" in d["outlier"]


def test_paper_averages_epe_per_image_and_pools_outliers():
    """Two images, hand-counted: EPE is the mean of the per-image means, bad-3.0 the pooled pixel share."""
    from aquastereo.stereo.evaluate import evaluate
    from aquastereo.stereo.datasets.base import Dataset, Entry
    from aquastereo.sample import Calibration, StereoSample

    calib = Calibration(fx=10.0, fy=10.0, cx=1.5, cy=0.0, baseline=1.0)
    gts = [np.full((1, 4), 10.0, np.float32), np.full((2, 4), 10.0, np.float32)]
    errs = [np.array([[4.0, 0, 0, 0]]), np.zeros((2, 4))]  # image 1: one outlier of 4, image 2: none

    def loader(i):
        img = np.zeros(gts[i].shape + (3,), np.float32)
        return lambda: StereoSample(left=img, right=img, disparity=gts[i], calibration=calib, source="t")

    class Off:
        name = "off"

        def predict(self, sample):
            from aquastereo.stereo.interface import Prediction

            i = 0 if sample.disparity.shape[0] == 1 else 1
            return Prediction((sample.disparity + errs[i]).astype(np.float32), {})

        def to_dict(self):
            return {"name": "off"}

    ds = Dataset("uwstereo", "uwstereo:test", [Entry("a", "Coral", loader(0)), Entry("b", "Coral", loader(1))])
    result, _ = evaluate(Off(), ds, get_protocol("paper"), progress=False)
    assert result["total"]["epe"] == pytest.approx((1.0 + 0.0) / 2)  # per image: 4/4 and 0/8
    assert result["total"]["bad3.0"] == pytest.approx(100.0 / 12)  # pooled: 1 of 12 pixels
    per_image = evaluate(Off(), ds, get_protocol("all-pixels"), progress=False)[0]
    assert per_image["total"]["d1"] == pytest.approx((25.0 + 0.0) / 2)
