"""The one place versions are collected: this package's, Python's and the installed packages'."""

from __future__ import annotations

import platform
from importlib import metadata

#: What every record names (generate's dataset.json, experiment.json, evaluate's result, info).
PACKAGES = ("aquastereo", "numpy", "torch", "mitsuba", "drjit", "jerlov", "colour-science", "trimesh", "kornia",
            "OpenEXR", "opencv-python-headless", "scikit-image", "pyoidn")
#: The learning stack, added where models are trained or refined.
LEARNING = ("timm", "diffusers", "transformers", "safetensors")


def version_of(name: str) -> str:
    """An installed distribution's version, or "not installed"."""
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


def aquastereo_version() -> str:
    """This package's version: the installed distribution's, or the source tree's when not installed."""
    found = version_of("aquastereo")
    if found != "not installed":
        return found
    from . import __version__

    return __version__


def package_versions(extra: tuple[str, ...] = ()) -> dict[str, str]:
    """Python's and the packages' versions ("not installed" where absent); ``extra`` adds names."""
    out = {"python": platform.python_version()}
    for name in (*PACKAGES, *extra):
        out[name] = aquastereo_version() if name == "aquastereo" else version_of(name)
    return out
