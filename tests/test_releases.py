"""Real releases read as downloaded: each layout built from its real structure (issue 26).

UWStereo's split lists beside ``UWScene/``, FLSea's ``<seq>/imgs`` and ``<seq>/depth`` folders, SQUID's
MATLAB ``stereoParameters`` object (v7 and v7.3) and its ``xyzPoints.mat`` sets, MiddEval3 below the
folder a user names and at several resolutions, and the authors' training checkpoints.
"""

import json

import cv2
import numpy as np
import pytest
import scipy.io
import torch

from aquastereo.cli import main
from aquastereo.errors import InputError
from aquastereo.io import write_pfm, write_png
from aquastereo.stereo.datasets import open_dataset

torch.set_num_threads(1)
H, W = 12, 20


def _disp(lo=2.0, hi=30.0):
    return np.repeat(np.linspace(lo, hi, H, dtype=np.float32)[:, None], W, axis=1)


def _png_pair(left, right, seed=0):
    rng = np.random.default_rng(seed)
    for p in (left, right):
        p.parent.mkdir(parents=True, exist_ok=True)
        write_png(p, rng.random((H, W, 3)))


# --- UWStereo: the lists sit in uwstereo/, their paths inside uwstereo/UWScene/ --------------------

def _uwstereo_release(tmp_path):
    """uwstereo/{all_test.txt, all_train.txt, UWScene/<split>/<split>/images/{left,right}, disparity}."""
    top = tmp_path / "uwstereo"
    scene = top / "UWScene"
    lines = {"test": [], "train": []}
    for k, split in enumerate(("coral", "default", "industry", "ship")):
        for n in range(1, 5):
            stem = f"{n:06d}"
            base = scene / split / split
            _png_pair(base / "images/left" / f"{stem}.png", base / "images/right" / f"{stem}.png", seed=n)
            (base / "disparity").mkdir(exist_ok=True)
            d = _disp() + k
            if n == 3:
                d[0, :3] = [-2.0, -5.0, -1.0]  # negative ground truth, which the authors' evaluation counts
            write_pfm(base / "disparity" / f"{stem}.pfm", d)
            which = "test" if (k, n) == (3, 3) else "train"  # one test pair: ship/000003
            lines[which].append(f"{split}/{split}/images/left/{stem}.png {split}/{split}/images/right/{stem}.png "
                                f"{split}/{split}/disparity/{stem}.pfm")
    for which, text in lines.items():
        (top / f"all_{which}.txt").write_text("\n".join(text) + "\n")
    return top


@pytest.mark.parametrize("below", [False, True])
def test_uwstereo_release_split_from_either_root(tmp_path, below):
    top = _uwstereo_release(tmp_path)
    root = top / "UWScene" if below else top
    ds = open_dataset(f"uwstereo:{root}")
    assert [e.id for e in ds.entries] == ["Ship/000003"]  # 1 test pair, not 16
    assert ds.info["split_list"] == str(top / "all_test.txt")
    assert ds.info["list_paths_relative_to"] == str(top / "UWScene")
    s = ds[0]
    np.testing.assert_allclose(s.disparity[1:], (_disp() + 3)[1:])
    assert np.isnan(s.disparity[0, :3]).all() and s.meta["gt_masked"]["negative"] == 3
    np.testing.assert_allclose(s.meta["gt_released"][0, :3], [-2.0, -5.0, -1.0])
    assert len(open_dataset(f"uwstereo:{root}", split_list="train")) == 15
    assert len(open_dataset(f"uwstereo:{root}", split_list="none")) == 16


def test_uwstereo_negative_ground_truth_counts_under_paper_only(tmp_path):
    from aquastereo.stereo.evaluate import evaluate
    from aquastereo.stereo.interface import Prediction
    from aquastereo.stereo.protocols import get_protocol

    ds = open_dataset(f"uwstereo:{_uwstereo_release(tmp_path)}")

    class Zero:
        name = "zero"

        def predict(self, sample):
            return Prediction(np.zeros_like(sample.disparity))

        def to_dict(self):
            return {"name": "zero"}

    paper = evaluate(Zero(), ds, get_protocol("paper"), progress=False)[0]
    kitti = evaluate(Zero(), ds, get_protocol("all-pixels"), progress=False)[0]
    assert paper["samples"][0]["n_valid"] == H * W and kitti["samples"][0]["n_valid"] == H * W - 3
    gt = _disp() + 3
    released = gt.copy()
    released[0, :3] = [-2.0, -5.0, -1.0]
    assert paper["total"]["epe"] == pytest.approx(float(np.abs(released).mean()), rel=1e-5)
    known = np.ones((H, W), bool)
    known[0, :3] = False  # negative: unknown to every other protocol
    assert kitti["total"]["epe"] == pytest.approx(float(gt[known].mean()), rel=1e-5)


def test_uwstereo_list_lines_that_are_wrong_exit_2(tmp_path, capsys):
    top = _uwstereo_release(tmp_path)
    good = (top / "all_test.txt").read_text()
    cases = [
        (good.replace("000003.pfm", "000009.pfm"), "all_test.txt:1 names .*000009.pfm, which is not there"),
        ("a.png b.png\n", "all_test.txt:1: expected 3 fields 'left right disparity', got 2"),
        (good + "x.png y.png z.pfm extra\n", "all_test.txt:2: expected 3 fields 'left right disparity', got 4"),
    ]
    for text, words in cases:
        (top / "all_test.txt").write_text(text)
        out = tmp_path / "res.json"
        rc = main(["evaluate", "--method", "sgbm:num_disp=16", "--dataset", f"uwstereo:{top}", "--out", str(out),
                   "--no-progress"])
        err = capsys.readouterr().err
        assert rc == 2 and len(err.strip().splitlines()) == 1, err
        import re

        assert re.search(words, err), err
        assert not out.exists()


def test_evaluate_says_what_it_read_and_how_it_counted(tmp_path, capsys):
    top = _uwstereo_release(tmp_path)
    out = tmp_path / "res" / "r.json"
    assert main(["evaluate", "--method", "sgbm:num_disp=16", "--dataset", f"uwstereo:{top}", "--out", str(out),
                 "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert f"dataset uwstereo:{top}: 1 pair evaluated of 1 (split list {top / 'all_test.txt'}" in printed
    assert "protocol paper-uwstereo: counts finite ground truth (negative values as released), |d_gt| < 192" \
        in printed
    assert "bad-3.0 = err > 3 px; EPE per image, then averaged, bad-3.0 pooled over all pixels" in printed
    result = json.loads(out.read_text())
    assert result["dataset"]["split_list"].endswith("all_test.txt") and result["dataset"]["size"] == 1
    assert result["protocol"]["name"] == "paper-uwstereo" and "validate_UWStereo" in result["protocol"]["source"]


# --- FLSea: <seq>/imgs/{LFT,RGT}, <seq>/depth/{LFT,RGT} ------------------------------------------

K = np.array([[500.0, 0, 9.5], [0, 500.0, 5.5], [0, 0, 1]])


def _flsea_release(root, calib_var="CameraParameters1"):
    from test_datasets import _h5mat  # MATLAB v7.3 as MATLAB writes it

    cal = root / "calibration" / "calibration"
    cal.mkdir(parents=True)
    km = K.T.copy()
    km[2, :2] += 1.0
    for n in (1, 2):
        _h5mat(cal / f"CameraParameters{n}.mat", {"IntrinsicMatrix": km, "RadialDistortion": [0.0, 0.0],
                                                  "TangentialDistortion": [0.0, 0.0]})
    _h5mat(cal / "ExtrinsicParameters.mat", {"RotationOfCamera2": np.eye(3), "TranslationOfCamera2": [-100.0, 0, 0]})
    seq = root / "canyons" / "flatiron"
    rng = np.random.default_rng(4)
    z = {"16233": 2.0, "16234": 4.0}
    for stem, depth in z.items():
        for side in ("LFT", "RGT"):
            (seq / "imgs" / side).mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(seq / "imgs" / side / f"{stem}.tif"), (rng.random((H, W, 3)) * 65535).astype(np.uint16))
            (seq / "depth" / side).mkdir(parents=True, exist_ok=True)  # the release has right depth too
            cv2.imwrite(str(seq / "depth" / side / f"{stem}_abs_depth.tif"),
                        np.full((H, W), depth if side == "LFT" else 99.0, np.float32))
    return z


def test_flsea_release_reads_image_pairs_never_depth_maps(tmp_path):
    root = tmp_path / "FLSea"
    z = _flsea_release(root)
    ds = open_dataset(f"flsea:{root}")
    assert [e.id for e in ds.entries] == ["Canyon/canyons/flatiron/imgs/16233", "Canyon/canyons/flatiron/imgs/16234"]
    for s, depth in zip(ds, z.values()):
        assert s.left.dtype == np.float32 and s.left.max() <= 1.0  # an image, not a depth map
        np.testing.assert_allclose(s.disparity, 500.0 * 0.1 / depth, rtol=1e-5)
    # a folder it cannot classify is named, not paired
    (root / "canyons" / "flatiron" / "extra" / "LFT").mkdir(parents=True)
    ds = open_dataset(f"flsea:{root}")
    assert len(ds) == 2 and ds.info["skipped"] == ["canyons/flatiron/extra/LFT (no RGT/right folder beside it)"]


def test_flsea_camera_variable_found_whatever_its_name(tmp_path):
    """Public readers take the one struct in CameraParameters1.mat whatever MATLAB called it."""
    from aquastereo.stereo.datasets.rectify import load_rig

    cal = tmp_path / "calibration"
    cal.mkdir()
    km = K.T.copy()
    km[2, :2] += 1.0
    cam = {"IntrinsicMatrix": km, "RadialDistortion": [0.01, 0.0], "TangentialDistortion": [0.0, 0.0]}
    scipy.io.savemat(cal / "CameraParameters1.mat", {"cameraParams_left": cam})  # v5, another name
    scipy.io.savemat(cal / "CameraParameters2.mat", {"params": cam})
    scipy.io.savemat(cal / "ExtrinsicParameters.mat", {"RotationOfCamera2": np.eye(3),
                                                       "TranslationOfCamera2": [-100.0, 0, 0]})
    rig = load_rig(cal)
    np.testing.assert_allclose(rig.K1, K)
    np.testing.assert_allclose(rig.K2, K)
    assert rig.D1[0] == pytest.approx(0.01)


def test_matlab_K_field_has_the_same_one_based_principal_point():
    from aquastereo.stereo.datasets.rectify import _matlab_camera
    from types import SimpleNamespace

    k_matlab = K.copy()
    k_matlab[:2, 2] += 1.0  # MATLAB's K: not transposed, but 1-based like IntrinsicMatrix
    got, _ = _matlab_camera(SimpleNamespace(K=k_matlab))
    np.testing.assert_allclose(got, K)
    got, _ = _matlab_camera(SimpleNamespace(IntrinsicMatrix=k_matlab.T))
    np.testing.assert_allclose(got, K)


# --- SQUID: the stereoParameters object as MATLAB saves it ------------------------------------------

def _camera_parameters(K_cv, radial=(0.0, 0.0)):
    """A cameraParameters object as MATLAB stores it: a saveobj class, so its one property ``any`` holds the
    struct its saveobj returns (RadialDistortion ... IntrinsicMatrix, Version)."""
    from matio.utils import MatlabOpaque

    im = K_cv.T.copy()
    im[2, :2] += 1.0
    saved = {"RadialDistortion": np.array([radial]), "TangentialDistortion": np.array([[0.0, 0.0]]),
             "ImageSize": np.array([[float(H), float(W)]]), "WorldPoints": np.zeros((4, 2)), "WorldUnits": "mm",
             "EstimateSkew": False, "NumRadialDistortionCoefficients": 2.0, "EstimateTangentialDistortion": False,
             "RotationVectors": np.zeros((2, 3)), "TranslationVectors": np.zeros((2, 3)),
             "ReprojectionErrors": np.zeros((4, 2, 2)), "IntrinsicMatrix": im, "Version": "9.0"}
    return MatlabOpaque(properties={"any": saved}, classname="cameraParameters")


def _stereo_parameters_mat(path, version, baseline_mm=250.0):
    """``save('stereoParams0.5.mat', 'stereoParams')`` of a stereoParameters object, written by mat-io's MCOS
    writer: the object's stored properties (two nested cameraParameters objects, the rotation and translation
    of camera 2, a RectificationParameters object, the version)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from matio import save_to_mat
        from matio.utils import MatlabOpaque

    props = {"CameraParameters1": _camera_parameters(K), "CameraParameters2": _camera_parameters(K),
             "RotationOfCamera2": np.eye(3), "TranslationOfCamera2": np.array([[-baseline_mm, 0.0, 0.0]]),
             "RectificationParams": MatlabOpaque(properties={"Initialized": False},
                                                 classname="vision.internal.calibration.RectificationParameters"),
             "Version": "9.0"}
    save_to_mat(str(path), {"stereoParams": MatlabOpaque(properties=props, classname="stereoParameters")},
                version=version, saveobj_classes=["cameraParameters"])


@pytest.mark.parametrize("version", ["v7", "v7.3"])
def test_squid_stereo_parameters_object_is_read_without_matlab(tmp_path, version):
    from aquastereo.stereo.datasets.rectify import load_rig

    path = tmp_path / "stereoParams0.5.mat"
    _stereo_parameters_mat(path, version)
    if version == "v7":  # scipy sees what MATLAB wrote: an opaque object, not a struct
        loaded = scipy.io.loadmat(str(path))
        assert any(isinstance(v, scipy.io.matlab.MatlabOpaque) for k, v in loaded.items() if not k.startswith("__"))
    rig = load_rig(path)
    np.testing.assert_allclose(rig.K1, K)
    np.testing.assert_allclose(rig.K2, K)
    np.testing.assert_allclose(rig.R, np.eye(3))
    np.testing.assert_allclose(rig.T, [-0.25, 0.0, 0.0])
    assert rig.translation_unit == "mm"


def _range_map(z):
    u = (np.arange(W) - 9.5) / 500.0
    v = (np.arange(H) - 5.5) / 500.0
    return z * np.sqrt(1 + u[None] ** 2 + v[:, None] ** 2)


def _squid_set(folder, names, rng):
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        cv2.imwrite(str(folder / name), (rng.random((H, W, 3)) * 65535).astype(np.uint16))


def test_squid_release_as_downloaded(tmp_path):
    """Katzaa with distance maps (one set holding raw and undistorted images), Nachsholim with only xyzPoints,
    one ambiguous set; the calibration is the released stereoParameters object."""
    rng = np.random.default_rng(5)
    root = tmp_path / "SQUID"
    katzaa = root / "Katzaa"
    _squid_set(katzaa / "image_set_01", ["LFT_3374.tif", "LFT_3374resizedUndistort.tif",
                                         "RGT_3381.tif", "RGT_3381resizedUndistort.tif"], rng)
    scipy.io.savemat(katzaa / "image_set_01" / "distanceFromCamera.mat", {"dist_map_l": _range_map(5.0)})
    _squid_set(katzaa / "image_set_02", ["LFT_1resizedUndistort.tif", "LFT_2resizedUndistort.tif",
                                         "RGT_1resizedUndistort.tif"], rng)
    scipy.io.savemat(katzaa / "image_set_02" / "distanceFromCamera.mat", {"dist_map_l": _range_map(5.0)})
    _stereo_parameters_mat(katzaa / "stereoParams0.5.mat", "v7")
    nach = root / "Nachsholim"
    _squid_set(nach / "image_set_01", ["LFT_10resizedUndistort.tif", "RGT_11resizedUndistort.tif"], rng)
    # xyzPoints as reconstructScene gives them: the left camera's frame, the calibration's unit (mm)
    z_mm = 4000.0
    u = (np.arange(W) - K[0, 2]) / K[0, 0]
    v = (np.arange(H) - K[1, 2]) / K[1, 1]
    xyz = np.stack([np.broadcast_to(u[None] * z_mm, (H, W)), np.broadcast_to(v[:, None] * z_mm, (H, W)),
                    np.full((H, W), z_mm)], axis=2)
    xyz[2, 3] = np.nan
    scipy.io.savemat(nach / "image_set_01" / "xyzPoints.mat", {"xyzPoints": xyz})
    _stereo_parameters_mat(nach / "stereoParams0.5.mat", "v7.3")

    ds = open_dataset(f"squid:{root}")
    assert [e.id for e in ds.entries] == ["Katzaa/image_set_01", "Nachsholim/image_set_01"]
    assert ds.info["skipped"] == ["Katzaa/image_set_02 (2 LFT_* and 1 RGT_* images: cannot tell which pair the "
                                  "distance map belongs to)"]
    katz, nachs = ds[0], ds[1]
    assert "resizedUndistort" in katz.source
    np.testing.assert_allclose(katz.disparity, 500.0 * 0.25 / 5.0, rtol=1e-5)
    assert np.isnan(nachs.disparity[2, 3]) and "xyzPoints" in nachs.meta["ground_truth"]
    ok = np.isfinite(nachs.disparity)
    np.testing.assert_allclose(nachs.disparity[ok], 500.0 * 0.25 / 4.0, rtol=1e-5)

    # points on another grid (MATLAB's rectified view) are refused, never resampled by guess
    scipy.io.savemat(nach / "image_set_01" / "xyzPoints.mat", {"xyzPoints": xyz[:, ::-1]})
    with pytest.raises(InputError, match=r"do not project onto their own pixels .* px off"):
        open_dataset(f"squid:{root}")[1]
    # a set with no distance map in any known form
    (nach / "image_set_01" / "xyzPoints.mat").unlink()
    with pytest.raises(InputError, match="image_set_01: no distance map in any known form"):
        open_dataset(f"squid:{root}")


# --- Middlebury: ROOT above MiddEval3, one resolution per call --------------------------------------

def _middeval3(root):
    from aquastereo.io import write_calib
    from aquastereo.sample import Calibration

    for res, scale in (("F", 1.0), ("H", 0.5), ("Q", 0.25)):
        if res == "Q":
            continue  # only F and H downloaded
        for scene in ("Adirondack", "Jadeplant"):
            folder = root / "MiddEval3" / f"training{res}" / scene
            _png_pair(folder / "im0.png", folder / "im1.png")
            write_pfm(folder / "disp0GT.pfm", _disp() * scale)
            write_calib(folder / "calib.txt", Calibration(fx=100.0 * scale, fy=100.0 * scale, cx=9.5, cy=5.5,
                                                          baseline=0.2))


def test_middlebury_root_above_middeval3_one_resolution(tmp_path):
    _middeval3(tmp_path)
    ds = open_dataset(f"middlebury:{tmp_path}")
    assert ds.info["resolution"] == "F" and ds.info["resolutions_present"] == ["F", "H"]
    assert [e.id for e in ds.entries] == ["trainingF/Adirondack", "trainingF/Jadeplant"]
    np.testing.assert_allclose(ds[0].disparity, _disp())
    half = open_dataset(f"middlebury:{tmp_path}", resolution="H")
    assert len(half) == 2 and half.info["resolution"] == "H"
    np.testing.assert_allclose(half[0].disparity, _disp() * 0.5)
    assert open_dataset(f"middlebury:{tmp_path}?resolution=h").info["resolution"] == "H"
    with pytest.raises(InputError, match="resolution Q is not in .*found trainingF, trainingH"):
        open_dataset(f"middlebury:{tmp_path}", resolution="Q")


def test_middlebury_missing_resolution_exits_2(tmp_path, capsys):
    _middeval3(tmp_path)
    out = tmp_path / "r.json"
    rc = main(["evaluate", "--method", "sgbm", "--dataset", f"middlebury:{tmp_path}", "--option", "resolution=Q",
               "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "resolution Q is not in" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


# --- The authors' training checkpoints -------------------------------------------------------------

def _authors_checkpoint(path, extra=None):
    """What the authors' train.py saves: model_state, AdamW and OneCycleLR state, scaler, step, args. Under
    torch 2.0 OneCycleLR keeps its anneal function as a bound method in its state; the same is made here."""
    from torch import nn

    model = nn.Sequential(nn.Conv2d(3, 4, 3), nn.BatchNorm2d(4))
    opt = torch.optim.AdamW(model.parameters(), lr=2e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, 2e-4, 300, pct_start=0.01, cycle_momentum=False,
                                                anneal_strategy="linear")
    opt.step()
    sched.step()
    state = sched.state_dict()
    state["anneal_func"] = sched.get_lr  # a bound method: pickled as getattr(<OneCycleLR>, name)
    ck = {"model_state": model.state_dict(), "optimizer": opt.state_dict(), "scheduler": state,
          "scaler": torch.amp.GradScaler("cpu", enabled=False).state_dict(), "step": 1,
          "args": {"lr": 2e-4, "name": "aquastereo", "train_datasets": ["uw"]}, "vit_size": "vitb",
          "contains_dinov2": True, **(extra or {})}
    torch.save(ck, path)
    return model.state_dict()


def test_authors_training_checkpoint_is_read_safely(tmp_path):
    from aquastereo.stereo.models.weights import read_state_dict

    path = tmp_path / "aquastereo.pth"
    want = _authors_checkpoint(path)
    with pytest.raises(Exception, match="Weights only load failed"):
        torch.load(str(path), weights_only=True)  # what torch alone does with it
    got = read_state_dict(path, "weights")
    assert set(got) == set(want)
    for k in want:
        torch.testing.assert_close(got[k], want[k])


class _Payload:
    """A global outside the allowed set: must never be found, let alone called."""

    def __reduce__(self):
        import os

        return (os.system, ("echo should-not-run",))


def test_a_checkpoint_naming_another_global_is_refused(tmp_path, capsys):
    from aquastereo.stereo.models.weights import read_state_dict

    path = tmp_path / "evil.pth"
    _authors_checkpoint(path, extra={"hook": _Payload()})
    with pytest.raises(InputError, match=r"its pickle names (posix|os)\.system, which is not allowed here"):
        read_state_dict(path, "weights")
    rc = main(["evaluate", "--method", str(path), "--dataset", "middlebury-motorcycle", "--no-progress",
               "--out", str(tmp_path / "r.json")])
    captured = capsys.readouterr()
    assert rc == 2 and "which is not allowed here" in captured.err and "should-not-run" not in captured.out
    assert not (tmp_path / "r.json").exists()
