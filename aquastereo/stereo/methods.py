"""Stereo methods behind one interface: a pair in, a left disparity out.

Built in:

- ``sgbm[:key=value,...]``: OpenCV StereoSGBM (see :class:`SGBMMethod` for the
  tuned defaults). Pixels SGBM leaves without a match are holes; they are
  filled by background interpolation (the KITTI devkit's rule: each row's gap
  takes the smaller neighbouring disparity, border gaps the nearest value) and
  the share of filled pixels is reported per sample.
- ``predictions:DIR``: another method's outputs, ``DIR/<id>.pfm`` (float32 left
  disparity) or ``DIR/<id>.png`` (KITTI uint16/256, 0 = none), ``<id>`` as in
  the evaluation JSON's ``samples`` (ids containing ``/`` are sub-folders).
- a path to a checkpoint file: loaded through ``aquastereo.stereo.models``
  (the project's matcher) when that module exists.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..errors import InputError
from ..geometry import check_sign
from ..io import read_kitti_disparity, read_pfm
from ..io.images import to_uint8
from ..sample import StereoSample
from .interface import Method, Prediction
from .metrics import fill_background

__all__ = ["Method", "Prediction", "SGBMMethod", "PredictionsMethod", "open_method"]


def _parse_options(text: str) -> dict[str, str]:
    out = {}
    for item in filter(None, text.split(",")):
        if "=" not in item:
            raise InputError(f"method option {item!r} must be KEY=VALUE")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


class SGBMMethod(Method):
    """OpenCV semi-global block matching on the sRGB pair.

    Defaults (tuned on Middlebury-like scenes, never per test): 5 px blocks,
    P1 = 8 * 3 * 5^2, P2 = 32 * 3 * 5^2, uniqueness 10 %, speckle window 100 px
    with range 2, left-right check 1 px, full 8-path mode (``MODE_HH``).
    ``num_disp`` (a multiple of 16) defaults to the sample's ``ndisp`` when its
    calibration gives one, else 192; columns closer to the left border than
    that, and rejected matches, are holes filled as the module docstring says.
    """

    name = "sgbm"

    def __init__(self, num_disp: int | None = None, block: int = 5, uniqueness: int = 10,
                 speckle_window: int = 100, speckle_range: int = 2, disp12_max_diff: int = 1,
                 mode: str = "hh", fill: str = "background") -> None:
        if num_disp is not None and (num_disp <= 0 or num_disp % 16):
            raise InputError(f"sgbm num_disp must be a positive multiple of 16, got {num_disp}")
        if block < 1 or block % 2 == 0:
            raise InputError(f"sgbm block must be an odd positive number, got {block}")
        if mode not in ("sgbm", "hh", "3way"):
            raise InputError(f"sgbm mode must be sgbm, hh or 3way, got {mode!r}")
        if fill not in ("background", "none"):
            raise InputError(f"sgbm fill must be background or none, got {fill!r}")
        self.num_disp, self.block, self.uniqueness = num_disp, block, uniqueness
        self.speckle_window, self.speckle_range, self.disp12_max_diff = speckle_window, speckle_range, disp12_max_diff
        self.mode, self.fill = mode, fill

    @classmethod
    def from_options(cls, options: dict[str, str]) -> "SGBMMethod":
        kinds = {"num_disp": int, "block": int, "uniqueness": int, "speckle_window": int,
                 "speckle_range": int, "disp12_max_diff": int, "mode": str, "fill": str}
        unknown = set(options) - set(kinds)
        if unknown:
            raise InputError(f"unknown sgbm options: {', '.join(sorted(unknown))} (known: {', '.join(kinds)})")
        try:
            return cls(**{k: kinds[k](v) for k, v in options.items()})
        except ValueError as exc:
            raise InputError(f"bad sgbm option: {exc}") from None

    def _num_disp(self, sample: StereoSample) -> int:
        if self.num_disp is not None:
            return self.num_disp
        ndisp = sample.meta.get("ndisp")
        return int(np.ceil(float(ndisp) / 16.0) * 16) if ndisp else 192

    def predict(self, sample: StereoSample) -> Prediction:
        nd = self._num_disp(sample)
        width = sample.left.shape[1]
        if width - nd <= self.block // 2:  # OpenCV refuses such a search with an exception
            raise InputError(f"sgbm: {getattr(sample, 'id', None) or 'the pair'} is {width} px wide, too narrow for num_disp={nd} and "
                             f"block={self.block} (needs width > num_disp + block/2): pass sgbm:num_disp=N with a "
                             "smaller multiple of 16")
        ch = 3
        mode = {"sgbm": cv2.STEREO_SGBM_MODE_SGBM, "hh": cv2.STEREO_SGBM_MODE_HH,
                "3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY}[self.mode]
        matcher = cv2.StereoSGBM_create(
            minDisparity=0, numDisparities=nd, blockSize=self.block,
            P1=8 * ch * self.block ** 2, P2=32 * ch * self.block ** 2,
            disp12MaxDiff=self.disp12_max_diff, uniquenessRatio=self.uniqueness,
            speckleWindowSize=self.speckle_window, speckleRange=self.speckle_range, mode=mode)
        to8 = lambda im: np.ascontiguousarray(to_uint8(im)[..., ::-1])  # noqa: E731 - OpenCV wants BGR
        raw = matcher.compute(to8(sample.left), to8(sample.right)).astype(np.float32) / 16.0
        disp = np.where(raw >= 0, raw, np.nan).astype(np.float32)
        holes = int(np.count_nonzero(~np.isfinite(disp)))
        if self.fill == "background":
            disp, _ = fill_background(disp)
        return Prediction(disp, {"holes": holes, "hole_pct": 100.0 * holes / disp.size,
                                 "holes_filled_by": self.fill if self.fill != "none" else None,
                                 "num_disp": nd})

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "opencv": cv2.__version__, "num_disp": self.num_disp or "ndisp or 192",
                "block": self.block, "P1": f"8*3*{self.block}^2", "P2": f"32*3*{self.block}^2",
                "uniqueness": self.uniqueness, "speckle_window": self.speckle_window,
                "speckle_range": self.speckle_range, "disp12_max_diff": self.disp12_max_diff,
                "mode": self.mode, "holes": f"filled by {self.fill} interpolation" if self.fill != "none"
                else "left as NaN (the protocol's fill_holes applies)"}


class PredictionsMethod(Method):
    """Read ``DIR/<id>.pfm`` or ``DIR/<id>.png`` (KITTI uint16/256) for each sample."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        if not self.directory.is_dir():
            raise InputError(f"predictions: {self.directory} is not a directory (expected DIR/<id>.pfm or .png)")
        self.name = f"predictions:{self.directory.name}"

    def predict(self, sample: StereoSample) -> Prediction:
        pfm, png = self.directory / f"{sample.id}.pfm", self.directory / f"{sample.id}.png"
        if pfm.is_file():
            disp, path = read_pfm(pfm), pfm
            if disp.ndim == 3:
                disp = disp[..., 0]
        elif png.is_file():
            disp, path = read_kitti_disparity(png), png
        else:
            raise InputError(f"predictions: no prediction for sample {sample.id!r}: expected {pfm} or {png}")
        if disp.shape != sample.disparity.shape:
            raise InputError(f"predictions: {path} is {disp.shape[1]}x{disp.shape[0]}, "
                             f"sample {sample.id} is {sample.width}x{sample.height}")
        check_sign(disp, f"predictions: {path}")
        disp = np.where(np.isfinite(disp) & (disp >= 0), disp, np.nan).astype(np.float32)
        holes = int(np.count_nonzero(~np.isfinite(disp)))
        return Prediction(disp, {"holes": holes, "hole_pct": 100.0 * holes / disp.size, "file": path.name})

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "directory": str(self.directory),
                "formats": "<id>.pfm float32 or <id>.png KITTI uint16/256"}


CHECKPOINT_SUFFIXES = (".pt", ".pth", ".ckpt", ".safetensors", ".bin")


def _check_readable(path: Path) -> None:
    """Open the checkpoint without building a model, so a corrupt file is named as such."""
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            load_file(str(path))
        else:
            from .models.weights import load_torch_file

            load_torch_file(path)
    except InputError:
        raise
    except Exception as exc:  # torch/safetensors raise many types for a damaged file
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if "Weights only load failed" in str(exc):  # torch's advice (weights_only=False) would run the file's code
            first = "it holds Python objects besides tensors, which are not unpickled here (loading them could run code)"
        raise InputError(f"checkpoint does not load: {path}: {first}") from None


def _load_checkpoint(path: Path) -> Method:
    _check_readable(path)
    from .models import load_method

    try:
        method = load_method(path)
    except InputError:
        raise
    except Exception as exc:  # a corrupt file surfaces as any of torch's or safetensors' errors
        raise InputError(f"checkpoint does not load: {path}: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None
    return method


def open_method(spec: str) -> Method:
    """``sgbm[:k=v,...]``, ``predictions:DIR`` or a path to a checkpoint file."""
    name, _, rest = spec.partition(":")
    if name == "sgbm":
        return SGBMMethod.from_options(_parse_options(rest))
    if name == "predictions":
        if not rest:
            raise InputError("predictions needs a folder: predictions:DIR")
        return PredictionsMethod(rest)
    path = Path(spec).expanduser()
    if path.is_file() or path.suffix in CHECKPOINT_SUFFIXES:
        if not path.is_file():
            raise InputError(f"checkpoint not found: {path}")
        return _load_checkpoint(path)
    raise InputError(f"unknown method {spec!r}: use sgbm, predictions:DIR or a checkpoint file")
