"""File formats (images, disparity, HDR, calibration) and the dataset store.

The names below are imported on first use, so that ``aquastereo.io.store``
(and the command line's flag checks) do not pay for the image libraries.
"""

from importlib import import_module

_WHERE = {
    "read_exr": "exr", "write_exr": "exr",
    "linear_to_srgb": "images", "linear_to_srgb8": "images", "srgb_to_linear": "images", "read_image": "images",
    "write_png": "images",
    "read_mask": "images", "write_mask": "images",
    "read_kitti_disparity": "kitti", "write_kitti_disparity": "kitti",
    "read_calib": "middlebury", "write_calib": "middlebury", "read_calibration": "middlebury",
    "read_pfm": "pfm", "write_pfm": "pfm",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name in _WHERE:
        value = getattr(import_module(f".{_WHERE[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
