"""Source pairs: the embedded Motorcycle, procedural scenes with exact disparity, folders, resizing."""

import numpy as np
import pytest

from aquastereo.errors import InputError
from aquastereo.geometry import disparity_to_depth, lr_consistency
from aquastereo.io import write_calib, write_kitti_disparity, write_pfm, write_png
from aquastereo.sample import Calibration
from aquastereo.sources import open_source, resize_sample
from aquastereo.sources.procedural import ProceduralScene


def test_motorcycle_calibration_puts_the_scene_a_few_metres_away():
    s = open_source("middlebury-motorcycle").get(0)
    assert s.left.shape == (500, 741, 3) and s.calibration.doffs == pytest.approx(31.086)
    z = disparity_to_depth(s.disparity, s.calibration)
    # Middlebury 2014's Motorcycle was shot at roughly 2-6 m
    assert 1.5 < np.nanpercentile(z, 5) < np.nanpercentile(z, 95) < 7.0
    # the real pair agrees with its ground truth: most pixels warp to within 0.1
    assert lr_consistency(s.left, s.right, s.disparity).break_px < 5.0


def test_procedural_disparity_is_exact_on_the_back_wall():
    src = open_source("procedural:120x160", seed=3)
    s = src.get(5)
    scene = ProceduralScene(np.random.default_rng([3, 5, 0x5EED]))
    cal = s.calibration
    # every left pixel's ray, intersected by hand with the wall plane, where the wall is what it sees
    v, u = np.mgrid[0:120, 0:160].astype(float)
    dirs = np.stack([(u - cal.cx) / cal.fx, (v - cal.cy) / cal.fy, np.ones_like(u)], -1)
    t = (scene.wall.point @ scene.wall.normal) / (dirs @ scene.wall.normal)
    d_wall = cal.fx * cal.baseline / t  # dirs have unit z, so t is z
    on_wall = np.isclose(s.disparity, d_wall, rtol=1e-6)
    assert on_wall.mean() > 0.1  # the wall is visible somewhere
    assert np.all(s.disparity[~on_wall] > d_wall[~on_wall] - 1e-4)  # everything else is in front of it
    # the right view, cast from its own camera, agrees with the left through the disparity
    # (up to texture aliasing: nothing is anti-aliased)
    assert lr_consistency(s.left, s.right, s.disparity).break_px < 1.0


def test_procedural_is_seeded_and_unbounded():
    a, b = open_source("procedural:32x48", seed=1), open_source("procedural:32x48", seed=1)
    assert np.array_equal(a.get(7).left, b.get(7).left)
    assert not np.array_equal(a.get(7).left, a.get(8).left)
    assert not np.array_equal(a.get(7).left, open_source("procedural:32x48", seed=2).get(7).left)
    assert a.size is None


def test_folder_split_layout_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    cal = Calibration(fx=80.0, fy=80.0, cx=20.0, cy=15.0, baseline=0.1, doffs=1.5)
    for sub in ("left", "right", "disparity"):
        (tmp_path / sub).mkdir()
    imgs = {}
    for stem, enc in (("a", "pfm"), ("b", "png")):
        left = np.round(rng.random((30, 40, 3)) * 255) / 255
        d = np.round(rng.uniform(1, 20, (30, 40)) * 256) / 256
        write_png(tmp_path / "left" / f"{stem}.png", left)
        write_png(tmp_path / "right" / f"{stem}.png", left)
        if enc == "pfm":
            write_pfm(tmp_path / "disparity" / f"{stem}.pfm", d)
        else:
            write_kitti_disparity(tmp_path / "disparity" / f"{stem}.png", d)
        imgs[stem] = (left, d)
    write_calib(tmp_path / "calib.txt", cal, ndisp=32)
    src = open_source(f"folder:{tmp_path}")
    assert src.size == 2
    for i, stem in enumerate(("a", "b")):
        s = src.get(i)
        assert s.id == stem and np.allclose(s.left, imgs[stem][0]) and np.allclose(s.disparity, imgs[stem][1])
        assert s.calibration.to_dict() == pytest.approx(cal.to_dict()) and s.meta["ndisp"] == 32


def test_folder_missing_partner_file(tmp_path):
    for sub in ("left", "right", "disparity"):
        (tmp_path / sub).mkdir()
    write_png(tmp_path / "left" / "x.png", np.zeros((4, 4, 3)))
    with pytest.raises(InputError, match="'x' has no right, disparity, calibration"):
        open_source(f"folder:{tmp_path}")


def test_resize_scales_disparity_and_calibration():
    s = open_source("procedural:64x96", seed=0).get(0)
    h = resize_sample(s, 0.5)
    assert h.left.shape == (32, 48, 3)
    assert h.calibration.fx == pytest.approx(s.calibration.fx / 2)
    assert np.allclose(h.disparity, s.disparity[1::2, 1::2] / 2)  # nearest pixel centre, halved
    # depth is unchanged by resizing
    assert np.allclose(disparity_to_depth(h.disparity, h.calibration), disparity_to_depth(s.disparity[1::2, 1::2], s.calibration), rtol=1e-5)


# --- pseudo ground truth -----------------------------------------------------------------------

def test_lr_check_on_a_hand_made_case():
    from aquastereo.sources.pseudo import lr_check

    d_left = np.array([[0.0, 1.0, 2.0, 2.0, 5.0]])
    d_right = np.array([[0.0, 1.0, 2.0, 0.5, 9.0]])
    # x=0: lands on 0 (0 vs 0 ok); x=1: lands on 0 (1 vs 0 ok at 1 px); x=2: on 0 (2 vs 0 no);
    # x=3: on 1 (2 vs 1 ok); x=4: lands at -1, outside the right image
    assert lr_check(d_left, d_right, 1.0).tolist() == [[True, True, False, True, False]]
    assert lr_check(d_left, d_right, 0.5).tolist() == [[True, False, False, False, False]]


def _motorcycle_folder(root, with_disparity=False):
    from aquastereo.sources.motorcycle import load_motorcycle

    s = load_motorcycle()
    for sub in ("left", "right") + (("disparity",) if with_disparity else ()):
        (root / sub).mkdir(parents=True)
    write_png(root / "left" / "moto.png", s.left)
    write_png(root / "right" / "moto.png", s.right)
    write_calib(root / "calib.txt", s.calibration, ndisp=int(s.meta["ndisp"]) + 1, width=s.width, height=s.height)
    return s


def test_pseudo_ground_truth_on_the_real_motorcycle_pair(tmp_path):
    """SGBM labels the real pair; the labels kept by the left-right check agree with Middlebury's truth."""
    from aquastereo.generate import make_labeler

    truth = _motorcycle_folder(tmp_path / "pairs")
    with pytest.raises(InputError, match="no disparity.*--pseudo-gt"):
        open_source(f"folder:{tmp_path / 'pairs'}")
    src = open_source(f"folder:{tmp_path / 'pairs'}", labeler=make_labeler("sgbm"))
    s = src.get(0)
    info = s.meta["pseudo_gt"]
    assert info["method"] == "sgbm" and 0.05 < info["masked_share"] < 0.6
    kept = np.isfinite(s.disparity) & np.isfinite(truth.disparity)
    err = np.abs(s.disparity[kept] - truth.disparity[kept])
    assert kept.mean() > 0.3 and np.median(err) < 1.0 and (err > 3).mean() < 0.1
