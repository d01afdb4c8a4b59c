"""File formats (images, disparity, HDR, calibration) and the dataset store."""

from .exr import read_exr, write_exr
from .images import linear_to_srgb, read_image, read_mask, srgb_to_linear, write_mask, write_png
from .kitti import read_kitti_disparity, write_kitti_disparity
from .middlebury import read_calib, write_calib
from .pfm import read_pfm, write_pfm

__all__ = [
    "read_exr", "write_exr", "linear_to_srgb", "srgb_to_linear", "read_image", "write_png",
    "read_mask", "write_mask", "read_kitti_disparity", "write_kitti_disparity",
    "read_calib", "write_calib", "read_pfm", "write_pfm",
]
