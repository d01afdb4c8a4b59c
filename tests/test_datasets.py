"""Loaders recover known disparities from tiny fake datasets in each on-disk layout."""

import json

import cv2
import numpy as np
import pytest
import scipy.io
import torch
from PIL import Image

from aquastereo.errors import InputError
from aquastereo.io import write_calib, write_kitti_disparity, write_mask, write_pfm, write_png
from aquastereo.sample import Calibration
from aquastereo.stereo.datasets import open_dataset

torch.set_num_threads(1)
H, W = 12, 20


def _pair(path_left, path_right, seed=0):
    rng = np.random.default_rng(seed)
    for p in (path_left, path_right):
        p.parent.mkdir(parents=True, exist_ok=True)
        write_png(p, rng.random((H, W, 3)))


def _disp(lo=2.0, hi=30.0):
    """Varies along rows, so a flipped row order is caught."""
    return np.repeat(np.linspace(lo, hi, H, dtype=np.float32)[:, None], W, axis=1)


# --- SceneFlow ---------------------------------------------------------------------------------

def test_sceneflow_both_passes_big_endian_pfm(tmp_path):
    root = tmp_path / "sf"
    rel = "TEST/A/0000"
    d = _disp()
    for p in ("frames_cleanpass", "frames_finalpass"):
        _pair(root / "FlyingThings3D" / p / rel / "left/0006.png", root / "FlyingThings3D" / p / rel / "right/0006.png")
    (root / "FlyingThings3D/disparity" / rel / "left").mkdir(parents=True)
    write_pfm(root / "FlyingThings3D/disparity" / rel / "left/0006.pfm", d, little_endian=False)
    ds = open_dataset(f"sceneflow:{root}", passes="both")
    assert [e.id for e in ds.entries] == ["clean/FlyingThings3D/TEST/A/0000/0006", "final/FlyingThings3D/TEST/A/0000/0006"]
    assert ds.splits == ["clean", "final"]
    s = ds[1]
    np.testing.assert_array_equal(s.disparity, d)
    assert s.calibration.fx == 1050.0 and s.meta["split"] == "final"
    assert len(open_dataset(f"sceneflow:{root}")) == 1  # final pass by default


def test_sceneflow_missing_disparity_folder(tmp_path):
    _pair(tmp_path / "frames_cleanpass/A/left/0.png", tmp_path / "frames_cleanpass/A/right/0.png")
    with pytest.raises(InputError, match="expected layout"):
        open_dataset(f"sceneflow:{tmp_path}", passes="clean")


# --- KITTI -------------------------------------------------------------------------------------

def _kitti15(root, d):
    t = root / "training"
    _pair(t / "image_2/000000_10.png", t / "image_3/000000_10.png")
    for sub in ("disp_occ_0", "disp_noc_0", "calib_cam_to_cam"):
        (t / sub).mkdir(parents=True)
    occ = d.copy()
    occ[0, :] = np.nan  # written as 0 = no ground truth
    noc = occ.copy()
    noc[:, :3] = np.nan
    write_kitti_disparity(t / "disp_occ_0/000000_10.png", occ)
    write_kitti_disparity(t / "disp_noc_0/000000_10.png", noc)
    fx = 721.5377
    (t / "calib_cam_to_cam/000000.txt").write_text(
        f"P_rect_02: {fx} 0 609.5 44.85 0 {fx} 172.8 0.2163 0 0 1 0.002746\n"
        f"P_rect_03: {fx} 0 609.5 -339.5 0 {fx} 172.8 2.199 0 0 1 0.002730\n")
    return occ


def test_kitti15_uint16_scale_zero_invalid_and_noc(tmp_path):
    d = np.round(_disp() * 256) / 256
    occ = _kitti15(tmp_path, d)
    ds = open_dataset(f"kitti15:{tmp_path}")
    s = ds[0]
    assert s.id == "000000_10"
    np.testing.assert_array_equal(np.isnan(s.disparity), np.isnan(occ))
    np.testing.assert_allclose(s.disparity[1:], d[1:], atol=1 / 512)
    assert s.meta["noc"][:, :3].sum() == 0 and s.meta["noc"][1:, 3:].all()
    assert s.calibration.baseline == pytest.approx((44.85 + 339.5) / 721.5377)
    assert ds.default_protocol == "kitti"


def test_kitti12_layout(tmp_path):
    t = tmp_path / "training"
    _pair(t / "colored_0/000003_10.png", t / "colored_1/000003_10.png")
    (t / "disp_occ").mkdir()
    (t / "calib").mkdir()
    d = np.round(_disp() * 256) / 256
    write_kitti_disparity(t / "disp_occ/000003_10.png", d)
    lines = [f"P{i}: 707.0912 0 601.8873 {-379.8145 * i if i == 1 else 0} 0 707.0912 183.1104 0 0 0 1 0" for i in range(4)]
    (t / "calib/000003.txt").write_text("\n".join(lines) + "\n")
    s = open_dataset(f"kitti12:{tmp_path}")[0]
    np.testing.assert_allclose(s.disparity, d, atol=1 / 512)
    assert s.calibration.baseline == pytest.approx(379.8145 / 707.0912)
    assert "noc" not in s.meta


# --- Middlebury / ETH3D ------------------------------------------------------------------------

CAL = Calibration(fx=1000.0, fy=1000.0, cx=9.5, cy=5.5, baseline=0.2, doffs=12.5)


def _mb_scene(folder, gt_name, d, mask=True):
    _pair(folder / "im0.png", folder / "im1.png")
    gt = d.copy()
    gt[0, 0] = np.inf  # Middlebury's unknown marker
    write_pfm(folder / gt_name, gt)
    write_calib(folder / "calib.txt", CAL, ndisp=64, width=W, height=H)
    if mask:
        m = np.full((H, W), 255, np.uint8)
        m[:, :2] = 128  # occluded
        m[0, 0] = 0
        Image.fromarray(m).save(folder / "mask0nocc.png")


def test_middlebury_middeval3_and_2014_layouts(tmp_path):
    d = _disp()
    _mb_scene(tmp_path / "mid3" / "Adirondack", "disp0GT.pfm", d)
    ds = open_dataset(f"middlebury:{tmp_path / 'mid3'}")
    s = ds[0]
    assert s.id == "Adirondack" and np.isnan(s.disparity[0, 0])
    np.testing.assert_array_equal(s.disparity[1:], d[1:])
    assert s.calibration.doffs == 12.5 and s.calibration.baseline == pytest.approx(0.2)
    assert s.meta["noc"][:, :2].sum() == 0 and s.meta["noc"][1:, 2:].all() and s.meta["ndisp"] == 64

    _mb_scene(tmp_path / "mb14" / "Motorcycle-perfect", "disp0.pfm", d, mask=False)
    s14 = open_dataset(f"middlebury:{tmp_path / 'mb14'}")[0]
    assert s14.id == "Motorcycle"
    np.testing.assert_array_equal(s14.disparity[1:], d[1:])

    _mb_scene(tmp_path / "mid3s" / "trainingQ" / "Jadeplant", "disp0GT.pfm", d)
    assert open_dataset(f"middlebury:{tmp_path / 'mid3s'}").entries[0].split == "trainingQ"


def test_middlebury_wrong_layout_says_what_was_expected(tmp_path):
    (tmp_path / "Scene").mkdir()
    (tmp_path / "Scene" / "left.png").write_bytes(b"")
    with pytest.raises(InputError, match=r"expected ROOT/<scene>/im0\.png.*found Scene/"):
        open_dataset(f"middlebury:{tmp_path}")


def test_eth3d_ground_truth_in_sibling_folder(tmp_path):
    d = _disp(0.5, 10)
    img = tmp_path / "two_view_training" / "delivery_area_1l"
    gt = tmp_path / "two_view_training_gt" / "delivery_area_1l"
    _pair(img / "im0.png", img / "im1.png")
    write_calib(img / "calib.txt", CAL)
    gt.mkdir(parents=True)
    write_pfm(gt / "disp0GT.pfm", d)
    write_mask(gt / "mask0nocc.png", np.ones((H, W), bool))
    ds = open_dataset(f"eth3d:{tmp_path / 'two_view_training'}")
    np.testing.assert_array_equal(ds[0].disparity, d)
    assert ds.default_protocol == "eth3d"


# --- UWStereo ----------------------------------------------------------------------------------

def test_uwstereo_lists_and_folder_layout(tmp_path):
    d = _disp()
    lists = tmp_path / "lists"
    lists.mkdir()
    for split in ("Coral", "Ship"):
        _pair(tmp_path / split / "left/0001.png", tmp_path / split / "right/0001.png")
        write_pfm(tmp_path / split / "0001.pfm", d + (split == "Ship"))
        (lists / f"{split}.txt").write_text(f"{split}/left/0001.png {split}/right/0001.png {split}/0001.pfm\n")
    ds = open_dataset(f"uwstereo:{tmp_path}")
    assert [e.id for e in ds.entries] == ["Coral/0001", "Ship/0001"]
    np.testing.assert_array_equal(ds[1].disparity, d + 1)
    assert ds[0].meta["calibration"].startswith("nominal")

    root2 = tmp_path / "extracted"
    base = root2 / "coral reef" / "coral"
    _pair(base / "images/left/000010.png", base / "images/right/000010.png")
    (base / "disparity").mkdir()
    write_pfm(base / "disparity/000010.pfm", d)
    ds2 = open_dataset(f"uwstereo:{root2}")
    assert ds2.splits == ["Coral"] and ds2.entries[0].id == "Coral/000010"


def test_uwstereo_negative_disparity_is_refused(tmp_path):
    _pair(tmp_path / "Default/images/left/1.png", tmp_path / "Default/images/right/1.png")
    (tmp_path / "Default/disparity").mkdir()
    write_pfm(tmp_path / "Default/disparity/1.pfm", -_disp())
    ds = open_dataset(f"uwstereo:{tmp_path}")
    with pytest.raises(InputError, match="wrong sign convention"):
        ds[0]


# --- FLSea and SQUID (raw pairs, rectified with a calibration .mat) ----------------------------

K = np.array([[500.0, 0, 9.5], [0, 500.0, 5.5], [0, 0, 1]])


def _rig_mat(path, baseline_mm=100.0, matlab=False):
    if matlab:
        cam = {"IntrinsicMatrix": (K + [[0, 0, 1], [0, 0, 1], [0, 0, 0]]).T,
               "RadialDistortion": [0.0, 0.0], "TangentialDistortion": [0.0, 0.0]}
        scipy.io.savemat(path, {"stereoParams": {"CameraParameters1": cam, "CameraParameters2": cam,
                                                 "RotationOfCamera2": np.eye(3),
                                                 "TranslationOfCamera2": [-baseline_mm, 0.0, 0.0]}})
    else:
        scipy.io.savemat(path, {"K1": K, "K2": K, "D1": np.zeros(5), "D2": np.zeros(5), "R": np.eye(3),
                                "T": np.array([-baseline_mm, 0.0, 0.0])})


def _raw_pair(left, right):
    rng = np.random.default_rng(1)
    for p in (left, right):
        p.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(p), (rng.random((H, W, 3)) * 65535).astype(np.uint16))


@pytest.mark.parametrize("matlab", [False, True])
def test_flsea_rectified_depth_to_disparity(tmp_path, matlab):
    base = tmp_path / "canyons" / "flatiron"
    _raw_pair(base / "LFT/LFT_0001.tif", base / "RGT/RGT_0001.tif")
    z = np.repeat(np.linspace(2.0, 6.0, W, dtype=np.float32)[None], H, axis=0)
    z[3, 4] = 0.0  # no depth
    (base / "depth").mkdir()
    cv2.imwrite(str(base / "depth/LFT_0001_abs_depth.tif"), z)
    _rig_mat(tmp_path / "canyons" / "stereoParams.mat", matlab=matlab)
    ds = open_dataset(f"flsea:{tmp_path}")
    assert ds.splits == ["Canyon"] and ds.entries[0].id == "Canyon/canyons/flatiron/LFT_0001"
    s = ds[0]
    c = s.calibration
    assert c.baseline == pytest.approx(0.1) and s.meta["translation_unit"] == "mm"
    # An already-rectified rig keeps its camera, so d = f B / z exactly.
    assert c.fx == pytest.approx(500.0) and c.cx == pytest.approx(9.5, abs=1e-6)
    with np.errstate(divide="ignore"):
        expected = 500.0 * 0.1 / z
    assert np.isnan(s.disparity[3, 4])
    ok = np.isfinite(s.disparity)
    assert ok.sum() >= H * W - 1
    np.testing.assert_allclose(s.disparity[ok], expected[ok], rtol=1e-5)


def test_squid_range_converted_to_depth_before_disparity(tmp_path):
    site = tmp_path / "Michmoret"
    _raw_pair(site / "imgs/LFT_3374.tif", site / "imgs/RGT_3374.tif")
    z = np.full((H, W), 4.0, np.float32)
    u = (np.arange(W) - 9.5) / 500.0
    v = (np.arange(H) - 5.5) / 500.0
    rng = z * np.sqrt(1 + u[None] ** 2 + v[:, None] ** 2)
    (site / "distanceFromCamera").mkdir()
    scipy.io.savemat(site / "distanceFromCamera/LFT_3374.mat", {"dist": rng})
    _rig_mat(site / "calib_stereo.mat", baseline_mm=250.0)
    ds = open_dataset(f"squid:{tmp_path}")
    assert ds.entries[0].id == "Michmoret/LFT_3374" and ds.splits == ["Michmoret"]
    np.testing.assert_allclose(ds[0].disparity, 500.0 * 0.25 / 4.0, rtol=1e-5)


def test_flsea_without_calibration_says_so(tmp_path):
    base = tmp_path / "rock_garden"
    _raw_pair(base / "LFT/a.tif", base / "RGT/a.tif")
    (base / "depth").mkdir()
    with pytest.raises(InputError, match="calibration"):
        open_dataset(f"flsea:{tmp_path}")


def test_bad_calibration_mat_lists_found_keys(tmp_path):
    from aquastereo.stereo.datasets.rectify import load_rig

    scipy.io.savemat(tmp_path / "x.mat", {"foo": np.eye(3)})
    with pytest.raises(InputError, match="found keys foo"):
        load_rig(tmp_path / "x.mat")


# --- TartanAir ---------------------------------------------------------------------------------

def test_tartanair_depth_npy(tmp_path):
    seq = tmp_path / "ocean" / "Easy" / "P000"
    _pair(seq / "image_left/000000_left.png", seq / "image_right/000000_right.png")
    z = np.linspace(1.0, 40.0, H * W, dtype=np.float32).reshape(H, W)
    (seq / "depth_left").mkdir()
    np.save(seq / "depth_left/000000_left_depth.npy", z)
    ds = open_dataset(f"tartanair:{tmp_path}")
    assert ds.entries[0].id == "ocean/Easy/P000/000000" and ds.splits == ["ocean"]
    np.testing.assert_allclose(ds[0].disparity, 80.0 / z, rtol=1e-6)


# --- the project's store -----------------------------------------------------------------------

def write_store(root, ids=("s0", "s1"), splits=("Coral", "Ship")):
    """A two-sample dataset store, as aquastereo.io.store writes it (format v1)."""
    lines = []
    for i, (sid, split) in enumerate(zip(ids, splits)):
        folder = root / "samples" / sid
        _pair(folder / "left.png", folder / "right.png", seed=i)
        write_pfm(folder / "disparity.pfm", _disp() + i)
        valid = np.ones((H, W), bool)
        valid[:, 0] = False
        write_mask(folder / "valid.png", valid)
        files = {n: {"path": f"samples/{sid}/{n}", "sha256": "0" * 64}
                 for n in ("left.png", "right.png", "disparity.pfm", "valid.png")}
        lines.append(json.dumps({"id": sid, "split": split, "files": files, "calibration": CAL.to_dict()}))
    (root / "manifest.jsonl").write_text("\n".join(lines) + "\n")
    return root


def test_store_loader(tmp_path):
    write_store(tmp_path)
    ds = open_dataset(f"aquastereo:{tmp_path}")
    assert [e.id for e in ds.entries] == ["s0", "s1"] and ds.splits == ["Coral", "Ship"]
    s = ds[1]
    np.testing.assert_array_equal(s.disparity, _disp() + 1)
    assert s.calibration == CAL and not s.valid[:, 0].any() and s.valid[:, 1:].all()


def test_store_without_manifest(tmp_path):
    with pytest.raises(InputError, match="manifest.jsonl"):
        open_dataset(f"aquastereo:{tmp_path}")


# --- registry ----------------------------------------------------------------------------------

def test_registry_names_roots_and_config(tmp_path):
    with pytest.raises(InputError, match="unknown dataset"):
        open_dataset("nyu:/x")
    with pytest.raises(InputError, match="needs a root"):
        open_dataset("kitti15")
    with pytest.raises(InputError, match="not a directory"):
        open_dataset(f"kitti15:{tmp_path / 'missing'}")
    write_store(tmp_path / "store")
    cfg = tmp_path / "datasets.yaml"
    cfg.write_text(f"datasets:\n  aquastereo: {tmp_path / 'store'}\n")
    assert len(open_dataset("aquastereo", config=cfg)) == 2
    assert open_dataset("middlebury-motorcycle").entries[0].id == "motorcycle"


def test_rectified_depth_on_a_rotated_rig_matches_ray_plane_geometry():
    """A tilted plane seen by a rig whose right camera is rotated 3.7 deg: depth in the rectified
    camera, from the raw depth map, against the ray-plane intersection computed directly."""
    import cv2

    from aquastereo.stereo.datasets.rectify import (StereoRig, rectification, rectified_depth_from_depth,
                                                     rectified_depth_from_range)

    w, h = 160, 120
    K = np.array([[150.0, 0, 80], [0, 150.0, 60], [0, 0, 1]])
    R, _ = cv2.Rodrigues(np.array([0.02, np.deg2rad(3.7), 0.01]))
    rig = StereoRig(K1=K, D1=np.zeros(5), K2=K, D2=np.zeros(5), R=R, T=np.array([-0.1, 0.004, 0.002]))
    rect = rectification(rig, w, h)
    assert np.degrees(np.arccos(np.clip((np.trace(rect.R1) - 1) / 2, -1, 1))) > 1.0  # a real rotation
    normal, offset = np.array([0.1, -0.2, 1.0]), 3.0  # plane n . X = offset in the raw left camera
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays_raw = np.stack([(u - 80) / 150, (v - 60) / 150, np.ones_like(u)], -1)
    t = offset / (rays_raw @ normal)  # X = t * ray, so planar raw depth z = t
    depth_raw = t.astype(np.float32)
    range_raw = (t * np.linalg.norm(rays_raw, axis=-1)).astype(np.float32)
    c = rect.calibration
    rays_rect = np.stack([(u - c.cx) / c.fx, (v - c.cy) / c.fy, np.ones_like(u)], -1)
    in_raw = rays_rect @ rect.R1  # R1^T r, row-wise
    z_true = offset / (in_raw @ normal)  # rectified depth: X_rect = z * r_rect
    for got in (rectified_depth_from_depth(depth_raw, rect), rectified_depth_from_range(range_raw, rect)):
        ok = np.isfinite(got)
        assert ok.mean() > 0.8
        # nearest-neighbour resampling of a smooth plane: within one raw pixel's change of depth
        rel = np.abs(got[ok] - z_true[ok]) / z_true[ok]
        assert np.median(rel) < 2e-3 and rel.max() < 2e-2


def test_stray_invalid_ground_truth_is_masked_and_counted_not_fatal(tmp_path):
    d = _disp()
    d[0, 0], d[0, 1], d[1, 0] = -3.0, np.inf, -0.5  # what the UWStereo release holds here and there
    _pair(tmp_path / "Default/images/left/1.png", tmp_path / "Default/images/right/1.png")
    (tmp_path / "Default/disparity").mkdir()
    write_pfm(tmp_path / "Default/disparity/1.pfm", d)
    sample = open_dataset(f"uwstereo:{tmp_path}")[0]
    assert sample.meta["gt_masked"] == {"inf": 1, "negative": 2}
    assert np.isnan(sample.disparity[[0, 0, 1], [0, 1, 0]]).all()
    keep = np.ones_like(d, bool)
    keep[[0, 0, 1], [0, 1, 0]] = False
    np.testing.assert_allclose(sample.disparity[keep], d[keep], atol=1e-6)


# --- the releases as downloaded ----------------------------------------------------------------

def test_kitti15_without_the_calibration_download(tmp_path):
    d = np.round(_disp() * 256) / 256
    _kitti15(tmp_path, d)
    import shutil

    shutil.rmtree(tmp_path / "training/calib_cam_to_cam")
    ds = open_dataset(f"kitti15:{tmp_path}")
    s = ds[0]
    np.testing.assert_allclose(s.disparity[1:], d[1:], atol=1 / 512)
    assert s.meta["calibration"].startswith("nominal") and ds.info["calibration"].startswith("nominal")


@pytest.mark.parametrize("folder,ext", [("frames_cleanpass", ".png"), ("frames_finalpass_webp", ".webp")])
def test_sceneflow_detects_the_pass_that_is_there(tmp_path, folder, ext):
    rel = "TRAIN/15mm_focallength/scene_forwards/fast"
    rng = np.random.default_rng(0)
    for side in ("left", "right"):
        p = tmp_path / "Driving" / folder / rel / side / f"0001{ext}"
        p.parent.mkdir(parents=True)
        Image.fromarray((rng.random((H, W, 3)) * 255).astype(np.uint8)).save(p, lossless=True)
    (tmp_path / "Driving/disparity" / rel / "left").mkdir(parents=True)
    d = _disp()
    write_pfm(tmp_path / "Driving/disparity" / rel / "left/0001.pfm", d)
    ds = open_dataset(f"sceneflow:{tmp_path}")
    want = "final" if "final" in folder else "clean"
    assert ds.info["passes"] == [want] and ds.info["folders"] == [f"Driving/{folder}"]
    s = ds[0]
    np.testing.assert_array_equal(s.disparity, d)
    assert s.calibration.fx == 450.0
    other = "clean" if want == "final" else "final"
    with pytest.raises(InputError, match=f"passes={other}.*holds only"):
        open_dataset(f"sceneflow:{tmp_path}", passes=other)


def test_eth3d_root_above_both_downloads(tmp_path):
    d = _disp()
    scene = tmp_path / "two_view_training" / "delivery_area_1l"
    _pair(scene / "im0.png", scene / "im1.png")
    write_calib(scene / "calib.txt", CAL, width=W, height=H)
    gt = tmp_path / "two_view_training_gt" / "delivery_area_1l"
    gt.mkdir(parents=True)
    write_pfm(gt / "disp0GT.pfm", d)
    ds = open_dataset(f"eth3d:{tmp_path}")
    assert [e.id for e in ds.entries] == ["delivery_area_1l"]
    np.testing.assert_array_equal(ds[0].disparity, d)


def test_uwstereo_release_with_its_split_lists(tmp_path):
    root = tmp_path / "UWStereo"
    folders = {"Default": "default/default", "Coral": "coral reef/coral", "Industry": "industry/industry",
               "Ship": "ship split/ship"}
    lines = {"test": [], "train": []}
    for k, (split, folder) in enumerate(folders.items()):
        for n, which in ((1, "test"), (2, "train")):
            stem = f"{k}{n:05d}"
            base = root / folder
            _pair(base / "images/left" / f"{stem}.png", base / "images/right" / f"{stem}.png", seed=k)
            (base / "disparity").mkdir(exist_ok=True)
            d = _disp() + k + n
            d[0, 0] = np.inf
            d[0, 1] = -1.0  # the release has stray invalid values
            write_pfm(base / "disparity" / f"{stem}.pfm", d)
            lines[which].append(f"{folder}/images/left/{stem}.png {folder}/images/right/{stem}.png "
                                f"{folder}/disparity/{stem}.pfm")
    for which, text in lines.items():
        (root / f"all_{which}.txt").write_text("\n".join(text) + "\n")
    ds = open_dataset(f"uwstereo:{root}")
    assert ds.info["split_list"].endswith("UWStereo/all_test.txt") and len(ds) == 4
    assert ds.splits == ["Coral", "Default", "Industry", "Ship"]
    s = ds[0]  # Coral, k = 1, n = 1
    want = _disp() + 2
    np.testing.assert_allclose(s.disparity[1:], want[1:], atol=1e-3)
    assert s.meta["gt_masked"] == {"inf": 1, "negative": 1}
    assert len(open_dataset(f"uwstereo:{root}", split_list="train")) == 4
    assert len(open_dataset(f"uwstereo:{root}", split_list="none")) == 8
    (root / "all_test.txt").write_text("just one path.png\n")
    with pytest.raises(InputError, match="all_test.txt:1 names .*just, which is not there"):
        open_dataset(f"uwstereo:{root}")
    (root / "all_test.txt").write_text("a.png b.png\n")
    with pytest.raises(InputError, match="all_test.txt:1: expected 3 fields 'left right disparity', got 2"):
        open_dataset(f"uwstereo:{root}")


def _h5mat(path, variables):
    """A MATLAB v7.3 .mat as MATLAB writes it: HDF5 behind a 512-byte header, arrays column-major."""
    import h5py

    with h5py.File(path, "w", userblock_size=512) as f:
        for name, value in variables.items():
            if isinstance(value, str):  # a MATLAB object: only MATLAB can decode it
                ds = f.create_dataset(name, data=np.arange(6, dtype=np.uint32).reshape(1, 6))
                ds.attrs["MATLAB_class"] = np.bytes_(value)
                ds.attrs["MATLAB_object_decode"] = np.int32(3)
                continue
            arr = np.atleast_2d(np.asarray(value, dtype=np.float64))
            ds = f.create_dataset(name, data=arr.T)
            ds.attrs["MATLAB_class"] = np.bytes_("double")
    with open(path, "r+b") as f:
        f.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Sun Dec 13 2026 HDF5 schema 1.00 .".ljust(116))


def test_flsea_release_with_v73_calibration_on_a_rotated_distorted_rig(tmp_path):
    """Disparity from the FLSea release layout against projecting the scene through the rectified rig."""
    from aquastereo.stereo.datasets.rectify import load_rig, rectification

    h, w = 48, 64
    K1 = np.array([[90.0, 0, 31.0], [0, 91.0, 24.5], [0, 0, 1]])
    K2 = np.array([[92.0, 0, 33.0], [0, 92.5, 23.0], [0, 0, 1]])
    D1, D2 = np.array([0.04, -0.01, 0.001, -0.0005, 0.0]), np.array([-0.03, 0.008, 0.0, 0.001, 0.0])
    R, _ = cv2.Rodrigues(np.array([0.01, np.deg2rad(3.7), -0.02]))
    T = np.array([-120.0, 3.0, 1.5])  # mm, as FLSea's
    root = tmp_path / "FLSea"
    cal = root / "calibration" / "calibration"
    cal.mkdir(parents=True)
    for n, (K, D) in enumerate(((K1, D1), (K2, D2)), 1):
        km = K.T.copy()
        km[2, :2] += 1.0  # MATLAB: transposed, 1-based principal point
        _h5mat(cal / f"CameraParameters{n}.mat", {"IntrinsicMatrix": km, "RadialDistortion": D[[0, 1]],
                                                  "TangentialDistortion": D[[2, 3]]})
    _h5mat(cal / "ExtrinsicParameters.mat", {"RotationOfCamera2": R.T, "TranslationOfCamera2": T})
    seq = root / "canyon1"
    rng = np.random.default_rng(3)
    for side in ("LFT", "RGT"):
        (seq / "imgs" / side).mkdir(parents=True)
        cv2.imwrite(str(seq / "imgs" / side / "16234.tif"), (rng.random((h, w, 3)) * 65535).astype(np.uint16))
    (seq / "depth" / "LFT").mkdir(parents=True)
    z0 = 3.0
    cv2.imwrite(str(seq / "depth/LFT/16234_abs_depth.tif"), np.full((h, w), z0, np.float32))
    ds = open_dataset(f"flsea:{root}")
    assert [e.id for e in ds.entries] == ["Canyon/canyon1/imgs/16234"]
    s = ds[0]
    assert s.meta["translation_unit"] == "mm" and s.meta["rectified_from"].endswith("calibration")

    rig = load_rig(cal)
    np.testing.assert_allclose(rig.K1, K1)
    np.testing.assert_allclose(rig.R, R)
    np.testing.assert_allclose(rig.D2, D2)
    R1, R2, P1, P2, *_ = cv2.stereoRectify(K1, D1, K2, D2, (w, h), R, (T / 1000).reshape(3, 1),
                                           flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    # scene points on the plane z = z0 of the raw left camera, seen through each rectified camera
    xs, ys = np.meshgrid(np.linspace(-0.6, 0.6, 9), np.linspace(-0.5, 0.5, 7))
    X = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z0)], 1)
    # P1 and P2 both take points in the rectified left frame (P2 holds the baseline)
    left_px = P1 @ np.vstack([R1 @ X.T, np.ones(len(X))])
    right_px = P2 @ np.vstack([R1 @ X.T, np.ones(len(X))])
    # the same point through the right camera's own rotation lands on the same row
    right_own = P2[:, :3] @ (R2 @ (R @ X.T + (T / 1000).reshape(3, 1)))
    np.testing.assert_allclose(right_own[0] / right_own[2], right_px[0] / right_px[2], atol=1e-6)
    ul, vl = left_px[0] / left_px[2], left_px[1] / left_px[2]
    truth = ul - right_px[0] / right_px[2]
    inside = (ul > 2) & (ul < w - 3) & (vl > 2) & (vl < h - 3)
    assert inside.sum() >= 20
    # a plane's disparity is affine in the image, so bilinear reading of the map is exact
    got = cv2.remap(s.disparity, ul[inside].astype(np.float32)[None], vl[inside].astype(np.float32)[None],
                    cv2.INTER_LINEAR)[0]
    np.testing.assert_allclose(got, truth[inside], atol=1e-3)


def test_squid_release_pairs_by_order_and_reads_a_struct_export(tmp_path):
    site = tmp_path / "SQUID" / "Satil"
    h, w = H, W
    rng = np.random.default_rng(2)
    s1 = site / "image_set_01"
    s1.mkdir(parents=True)
    for name in ("LFT_3374resizedUndistort.tif", "RGT_3381resizedUndistort.tif"):
        cv2.imwrite(str(s1 / name), (rng.random((h, w, 3)) * 65535).astype(np.uint16))  # 16-bit RGB
    z = np.full((h, w), 5.0)
    u = (np.arange(w) - 9.5) / 500.0
    v = (np.arange(h) - 5.5) / 500.0
    dist = z * np.sqrt(1 + u[None] ** 2 + v[:, None] ** 2)
    dist[0, 0] = np.nan
    scipy.io.savemat(s1 / "distanceFromCamera.mat", {"dist_map_l": dist, "dist_map_r": dist * 1.1})
    (site / "image_set_02").mkdir()
    scipy.io.savemat(site / "image_set_02" / "xyzPoints.mat", {"xyzPoints": np.zeros((h, w, 3))})
    for name in ("LFT_3390resizedUndistort.tif", "RGT_3397resizedUndistort.tif"):
        cv2.imwrite(str(site / "image_set_02" / name), (rng.random((h, w, 3)) * 65535).astype(np.uint16))
    _h5mat(site / "stereoParams0.5.mat", {"stereoParams": "stereoParameters"})  # an object with no properties
    with pytest.raises(InputError, match=r"MATLAB objects that mat-io could not read.*toStruct\(stereoParams\)"):
        open_dataset(f"squid:{tmp_path / 'SQUID'}")
    _rig_mat(site / "stereoParams0.5_struct.mat", baseline_mm=250.0, matlab=True)
    ds = open_dataset(f"squid:{tmp_path / 'SQUID'}")
    assert [e.id for e in ds.entries] == ["Satil/image_set_01", "Satil/image_set_02"]
    with pytest.raises(InputError, match="xyzPoints holds no finite point in front of the camera"):
        ds[1]
    s = ds[0]
    assert s.meta["distortion"].startswith("none") and "dist_map_l" in s.meta["ground_truth"]
    assert np.isnan(s.disparity[0, 0])
    np.testing.assert_allclose(s.disparity[1:, 1:], 500.0 * 0.25 / 5.0, rtol=1e-5)
