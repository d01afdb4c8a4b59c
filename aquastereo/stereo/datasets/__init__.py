"""Dataset loaders behind one registry: ``open_dataset("kitti15:/data/kitti")``.

Every loader returns :class:`~aquastereo.sample.StereoSample` with disparity
in the project convention (float32 pixels, NaN unknown, ``x_right = x_left - d``)
and the pair's calibration; ``meta["split"]`` names its split and, where the
dataset ships one, ``meta["noc"]`` marks non-occluded pixels.

Specs are ``NAME:ROOT`` (``NAME`` alone for built-ins such as
``middlebury-motorcycle``). A root can also come from a config: a YAML file
mapping names to roots (``kitti15: /data/kitti2015``), given as ``config=`` or
in ``$AQUASTEREO_DATASETS``; a name maps to a string root or to a mapping with
``root`` and loader options. Roots are never hard-coded.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from ...errors import InputError
from .base import Dataset, Entry


@dataclass(frozen=True)
class DatasetFamily:
    name: str
    open: Callable[..., Dataset]
    needs_root: bool
    help: str


DATASETS: dict[str, DatasetFamily] = {}


def register_dataset(name: str, opener: Callable[..., Dataset], needs_root: bool = True, help: str = "") -> None:
    DATASETS[name] = DatasetFamily(name, opener, needs_root, help)


def _motorcycle(root=None, **_: Any) -> Dataset:
    from ...sources.motorcycle import load_motorcycle

    def load():
        return load_motorcycle()  # carries Middlebury's ndisp, scaled to scikit-image's copy

    return Dataset("middlebury-motorcycle", "middlebury-motorcycle",
                   [Entry("motorcycle", "Motorcycle", load)], default_protocol="paper",
                   info={"source": "scikit-image data.stereo_motorcycle (Middlebury 2014, quarter size)"})


def _lazy(module: str, func: str, **fixed: Any) -> Callable[..., Dataset]:
    def opener(root=None, **options: Any) -> Dataset:
        import importlib

        mod = importlib.import_module(f"{__name__}.{module}")
        return getattr(mod, func)(root, **fixed, **options)
    return opener


register_dataset("middlebury-motorcycle", _motorcycle, needs_root=False,
                 help="the Motorcycle pair scikit-image ships (no root)")
register_dataset("sceneflow", _lazy("sceneflow", "open_sceneflow"), help="FlyingThings3D/Driving/Monkaa, PFM")
register_dataset("kitti15", _lazy("kitti", "open_kitti", version="kitti15"), help="KITTI 2015 training")
register_dataset("kitti12", _lazy("kitti", "open_kitti", version="kitti12"), help="KITTI 2012 training")
register_dataset("middlebury", _lazy("middlebury", "open_middlebury"), help="MiddEval3 or Middlebury 2014")
register_dataset("eth3d", _lazy("middlebury", "open_eth3d"), help="ETH3D two-view training")
register_dataset("uwstereo", _lazy("underwater", "open_uwstereo"), help="UWStereo: Coral, Default, Industry, Ship")
register_dataset("flsea", _lazy("underwater", "open_flsea"), help="FLSea stereo: Canyon, Rock (raw, rectified here)")
register_dataset("squid", _lazy("underwater", "open_squid"), help="SQUID: four sites, distance maps")
register_dataset("tartanair", _lazy("tartanair", "open_tartanair"), help="TartanAir (e.g. ocean), depth .npy")
register_dataset("aquastereo", _lazy("store", "open_store"), help="this project's dataset store")
register_dataset("aquastereo-clean", _lazy("store", "open_store", pair="clean"),
                 help="the clean source pairs of this project's dataset store")
_ALIASES = {"kitti2015": "kitti15", "kitti2012": "kitti12", "middeval3": "middlebury", "store": "aquastereo",
            "flsea-stereo": "flsea"}


def _config_entry(name: str, config: str | Path | None) -> tuple[str | None, dict[str, Any]]:
    path = config or os.environ.get("AQUASTEREO_DATASETS")
    if not path:
        return None, {}
    import yaml

    p = Path(path)
    if not p.is_file():
        raise InputError(f"dataset config not found: {p}")
    data = yaml.safe_load(p.read_text()) or {}
    data = data.get("datasets", data) if isinstance(data, dict) else {}
    value = data.get(name)
    if value is None:
        return None, {}
    if isinstance(value, str):
        return value, {}
    if isinstance(value, dict):
        opts = {k: v for k, v in value.items() if k != "root"}
        return value.get("root"), opts
    raise InputError(f"{p}: entry {name!r} must be a root path or a mapping with 'root'")


def open_dataset(spec: str, config: str | Path | None = None, **options: Any) -> Dataset:
    """Open ``NAME[:ROOT][?key=value&...]`` (see the module docstring); options go to the loader."""
    name, _, root = spec.partition(":")
    root, query = (root.rsplit("?", 1) + [""])[:2] if "?" in root else (root, "")
    for item in filter(None, query.split("&")):  # NAME:ROOT?key=value&key=value: loader options
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise InputError(f"dataset spec {spec!r}: options after '?' are key=value pairs joined by '&'")
        options.setdefault(key, value)
    name = _ALIASES.get(name, name)
    if name not in DATASETS:
        raise InputError(f"unknown dataset {name!r}: use one of {', '.join(sorted(DATASETS))} (as NAME:ROOT)")
    family = DATASETS[name]
    conf_root, conf_opts = _config_entry(name, config) if family.needs_root and not root else (None, {})
    root = root or conf_root
    if family.needs_root and not root:
        raise InputError(f"dataset {name} needs a root: use {name}:ROOT or a config entry '{name}: ROOT'")
    return family.open(root or None, **{**conf_opts, **options})


__all__ = ["Dataset", "Entry", "DATASETS", "open_dataset", "register_dataset"]
