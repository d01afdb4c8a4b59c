"""Evaluation protocols: which pixels count, how images are averaged, the outlier test.

A protocol is data. Every result records the full :meth:`Protocol.to_dict`,
so a number can always be traced back to the exact counting rule behind it.

Pixel selection, in order: ground truth finite; inside the sample's ``valid``
mask when the protocol uses it; ``min_disp < d_gt`` (or ``|d_gt|``);
``d_gt < max_disp`` (strict); outside occlusions when ``region == "noc"``.

Averaging: ``"image"`` takes EPE and outlier rate per image, then the mean of
the per-image values; ``"pixel"`` pools all counted pixels of the set (sum of
errors over sum of pixels), as the KITTI devkit does.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ..errors import InputError


@dataclass(frozen=True)
class Protocol:
    """A named, explicit counting rule (see the module docstring).

    Attributes:
        name: registry name.
        description: one sentence for people.
        max_disp: count only ground truth strictly below this (None: no limit).
        min_disp: count only ground truth strictly above this.
        abs_disp: apply ``min_disp``/``max_disp`` to ``|d_gt|`` (SceneFlow style).
        use_valid_mask: intersect with the sample's ``valid`` mask when it has one.
        region: ``"all"`` or ``"noc"`` (non-occluded: the dataset's mask when it
            ships one, else :func:`aquastereo.geometry.occlusion_mask` of the GT).
        outlier_abs: a pixel is an outlier when ``err > outlier_abs`` ...
        outlier_rel: ... and ``err > outlier_rel * |d_gt|`` (None: absolute test only).
        outlier_name: what the outlier rate is called (``D1``, ``bad-2.0``).
        averaging: ``"image"`` (mean of per-image values) or ``"pixel"`` (pooled).
        fill_holes: how non-finite predicted pixels are treated:
            ``"background"`` fills them as the KITTI devkit does (row-wise with
            the smaller neighbour, extrapolated at the borders) and reports
            how many were filled; ``"reject"`` refuses such predictions.
        bad_taus: extra bad-tau thresholds reported beside EPE and the outlier rate.
    """

    name: str
    description: str
    max_disp: float | None = None
    min_disp: float = 0.0
    abs_disp: bool = False
    use_valid_mask: bool = True
    region: str = "all"
    outlier_abs: float = 3.0
    outlier_rel: float | None = 0.05
    outlier_name: str = "D1"
    averaging: str = "image"
    fill_holes: str = "background"
    bad_taus: tuple[float, ...] = (1.0, 2.0, 3.0)

    def __post_init__(self) -> None:
        if self.region not in ("all", "noc"):
            raise InputError(f"protocol {self.name}: region must be 'all' or 'noc', got {self.region!r}")
        if self.averaging not in ("image", "pixel"):
            raise InputError(f"protocol {self.name}: averaging must be 'image' or 'pixel', got {self.averaging!r}")
        if self.fill_holes not in ("background", "reject"):
            raise InputError(f"protocol {self.name}: fill_holes must be 'background' or 'reject'")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["bad_taus"] = list(self.bad_taus)
        d["d1_unit"] = "percent of counted pixels"
        return d


PROTOCOLS: dict[str, Protocol] = {}
_ALIASES: dict[str, str] = {}


def register_protocol(protocol: Protocol, *aliases: str) -> Protocol:
    PROTOCOLS[protocol.name] = protocol
    for alias in aliases:
        _ALIASES[alias] = protocol.name
    return protocol


register_protocol(Protocol(
    name="paper",
    description="UWStereo-style (the paper's tables): valid ground truth with 0 < d < 192, "
                "D1 = err > 3 px and > 5 %, EPE and D1 per image then averaged over images",
    max_disp=192.0, min_disp=0.0, region="all", averaging="image",
), "uwstereo")
register_protocol(Protocol(
    name="kitti",
    description="KITTI 2012/2015 devkit: all pixels with ground truth (d > 0), D1 = err > 3 px and > 5 %, "
                "prediction holes filled by background interpolation, errors pooled over all pixels of the set",
    max_disp=None, min_disp=0.0, region="all", averaging="pixel",
))
register_protocol(Protocol(
    name="kitti-noc",
    description="KITTI devkit on non-occluded pixels (disp_noc), otherwise as 'kitti'",
    max_disp=None, min_disp=0.0, region="noc", averaging="pixel",
))
register_protocol(Protocol(
    name="middlebury",
    description="Middlebury: non-occluded pixels with ground truth, outliers err > 2.0 px (bad-2.0), "
                "per image then averaged over images",
    region="noc", outlier_abs=2.0, outlier_rel=None, outlier_name="bad-2.0", averaging="image",
    bad_taus=(0.5, 1.0, 2.0, 4.0),
))
register_protocol(Protocol(
    name="eth3d",
    description="ETH3D two-view: non-occluded pixels with ground truth, outliers err > 1.0 px (bad-1.0), "
                "per image then averaged over images",
    region="noc", outlier_abs=1.0, outlier_rel=None, outlier_name="bad-1.0", averaging="image",
    bad_taus=(0.5, 1.0, 2.0, 4.0),
))
register_protocol(Protocol(
    name="sceneflow",
    description="SceneFlow: pixels with |d| < 192, D1 = err > 3 px and > 5 %, per image then averaged",
    max_disp=192.0, min_disp=float("-inf"), abs_disp=True, region="all", averaging="image",
))
register_protocol(Protocol(
    name="all-pixels",
    description="every pixel with finite ground truth d > 0, D1 = err > 3 px and > 5 %, per image averaged",
    max_disp=None, min_disp=0.0, region="all", averaging="image",
))
register_protocol(Protocol(
    name="noc",
    description="non-occluded pixels with finite ground truth d > 0, D1 = err > 3 px and > 5 %, per image averaged",
    max_disp=None, min_disp=0.0, region="noc", averaging="image",
))


def get_protocol(name: str) -> Protocol:
    """The protocol called ``name`` (or an alias such as ``uwstereo``)."""
    key = _ALIASES.get(name, name)
    if key not in PROTOCOLS:
        known = sorted(set(PROTOCOLS) | set(_ALIASES))
        raise InputError(f"unknown protocol {name!r}: use one of {', '.join(known)}")
    return PROTOCOLS[key]
