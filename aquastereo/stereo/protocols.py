"""Evaluation protocols: which pixels count, how images are averaged, the outlier test.

A protocol is data. Every result records the full :meth:`Protocol.to_dict`,
so a number can always be traced back to the exact counting rule behind it.

Pixel selection, in order: ground truth finite; inside the sample's ``valid``
mask when the protocol uses it; ``min_disp < d_gt`` (or ``|d_gt|``);
``d_gt < max_disp`` (strict); outside occlusions when ``region == "noc"``.
Loaders turn negative ground truth into NaN; a protocol with
``negative_gt="count"`` scores the ground truth as released instead (negative
values included) where the loader kept it (``meta["gt_released"]``).

Averaging: ``"image"`` takes EPE and outlier rate per image, then the mean of
the per-image values; ``"pixel"`` pools all counted pixels of the set (sum of
errors over sum of pixels), as the KITTI devkit does. ``outlier_averaging``
sets the outlier rate's own rule where it differs from the EPE's.

``paper`` is not one rule: the authors' ``evaluate_stereo.py`` (qz-wei/AquaStereo)
counts differently per dataset, and :func:`resolve_protocol` picks the rule for
the dataset at hand (``paper-uwstereo``, ``paper-kitti``, ``paper-sceneflow``,
``paper-middlebury``, ``paper-eth3d``). Their code scores an outlier as
``err > 3 px`` alone, although the paper's text defines D1 as
``err > max(3 px, 5 %)``; these rules follow the code (the tables' numbers came
from it) and so report ``bad-3.0``, not D1. Datasets their code does not
evaluate (FLSea, SQUID, TartanAir, this project's stores) get the UWStereo rule,
the paper's underwater one, and the result says so.

The outlier rate is stored in results under the protocol's ``outlier_key``:
``d1`` only for KITTI's D1 (``err > 3 px`` and ``err > 5 %`` of ``|d_gt|``),
``bad2.0`` for the plain ``err > 2.0 px`` test, and so on. Results written
before the key existed hold every outlier rate under ``d1``: read them with
:func:`stored_outlier_key`.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from typing import Any

from ..errors import InputError

D1_ABS, D1_REL = 3.0, 0.05  # KITTI's D1: err > 3 px and err > 5 % of |d_gt|
_KEY = re.compile(r"[a-z][a-z0-9._-]*")
_RESERVED_KEYS = {"epe", "n", "pixels", "bad", "id", "split", "n_valid", "not_run"}  # other keys of a result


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
        outlier_name: what the outlier rate is called in tables (``D1``, ``bad-2.0``).
        outlier_key: the key of the outlier rate in result dicts: ``d1`` for
            KITTI's D1 test (3 px and 5 %) and nothing else, ``bad2.0`` for ``err > 2.0 px``.
        averaging: ``"image"`` (mean of per-image values) or ``"pixel"`` (pooled).
        fill_holes: how non-finite predicted pixels are treated:
            ``"background"`` fills them as the KITTI devkit does (row-wise with
            the smaller neighbour, extrapolated at the borders) and reports
            how many were filled; ``"reject"`` refuses such predictions.
        bad_taus: extra bad-tau thresholds reported beside EPE and the outlier rate.
        negative_gt: ``"exclude"`` (negative ground truth is unknown) or ``"count"``
            (scored as released, where the loader kept it).
        outlier_averaging: the outlier rate's averaging when it differs from ``averaging``.
        source: where the rule comes from (a benchmark's devkit, the authors' code).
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
    outlier_key: str = "d1"
    averaging: str = "image"
    fill_holes: str = "background"
    bad_taus: tuple[float, ...] = (1.0, 2.0, 3.0)
    negative_gt: str = "exclude"
    outlier_averaging: str | None = None
    source: str = ""

    def __post_init__(self) -> None:
        if self.negative_gt not in ("exclude", "count"):
            raise InputError(f"protocol {self.name}: negative_gt must be 'exclude' or 'count'")
        if self.outlier_averaging not in (None, "image", "pixel"):
            raise InputError(f"protocol {self.name}: outlier_averaging must be 'image' or 'pixel'")
        if self.region not in ("all", "noc"):
            raise InputError(f"protocol {self.name}: region must be 'all' or 'noc', got {self.region!r}")
        if self.averaging not in ("image", "pixel"):
            raise InputError(f"protocol {self.name}: averaging must be 'image' or 'pixel', got {self.averaging!r}")
        if self.fill_holes not in ("background", "reject"):
            raise InputError(f"protocol {self.name}: fill_holes must be 'background' or 'reject'")
        is_d1 = self.outlier_abs == D1_ABS and self.outlier_rel == D1_REL
        if (self.outlier_key == "d1") != is_d1 or (self.outlier_name == "D1") != is_d1:
            test = f"err > {self.outlier_abs:g} px" + ("" if self.outlier_rel is None else
                                                        f" and > {100 * self.outlier_rel:g} %")
            raise InputError(f"protocol {self.name}: the key 'd1' and the name 'D1' are for KITTI's D1 "
                             f"(err > 3 px and > 5 %) only; this protocol's outlier test ({test}) has "
                             f"outlier_key {self.outlier_key!r} and outlier_name {self.outlier_name!r}")
        if not _KEY.fullmatch(self.outlier_key) or self.outlier_key in _RESERVED_KEYS:
            raise InputError(f"protocol {self.name}: outlier_key {self.outlier_key!r} is not a free result key")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["bad_taus"] = list(self.bad_taus)
        d["outlier_unit"] = "percent of counted pixels"
        d["outlier_averaging"] = self.outlier_averaging or self.averaging
        d["mask"] = self.mask_rule()
        d["outlier"] = self.outlier_rule()
        return d

    def mask_rule(self) -> str:
        """Which pixels count, in words (printed by evaluate, recorded in every result)."""
        v = "|d_gt|" if self.abs_disp else "d_gt"
        parts = ["finite ground truth" + (" (negative values as released)" if self.negative_gt == "count" else "")]
        if self.min_disp != float("-inf"):
            parts.append(f"{v} > {self.min_disp:g}")
        if self.max_disp is not None:
            parts.append(f"{v} < {self.max_disp:g}")
        if self.use_valid_mask:
            parts.append("inside the sample's valid mask")
        if self.region == "noc":
            parts.append("non-occluded")
        return ", ".join(parts)

    def outlier_rule(self) -> str:
        test = f"err > {self.outlier_abs:g} px" + ("" if self.outlier_rel is None else
                                                    f" and err > {100 * self.outlier_rel:g} % of |d_gt|")
        avg = {"image": "per image, then averaged", "pixel": "pooled over all pixels"}
        epe, out = self.averaging, self.outlier_averaging or self.averaging
        return (f"{self.outlier_name} = {test}; EPE {avg[epe]}, {self.outlier_name} {avg[out]}" if epe != out
                else f"{self.outlier_name} = {test}; {avg[epe]}")


def stored_outlier_key(protocol: Protocol | dict[str, Any] | None) -> str:
    """The key under which a result holds its outlier rate.

    ``protocol`` is a :class:`Protocol` or the ``protocol`` dict of a result
    (:meth:`Protocol.to_dict`). Results written before protocols declared an
    ``outlier_key`` hold every outlier rate under ``d1``, whatever its test.
    """
    if isinstance(protocol, Protocol):
        return protocol.outlier_key
    return (protocol or {}).get("outlier_key", "d1")


PROTOCOLS: dict[str, Protocol] = {}
_ALIASES: dict[str, str] = {}


def register_protocol(protocol: Protocol, *aliases: str) -> Protocol:
    PROTOCOLS[protocol.name] = protocol
    for alias in aliases:
        _ALIASES[alias] = protocol.name
    return protocol


AUTHORS = "qz-wei/AquaStereo evaluate_stereo.py"
register_protocol(Protocol(
    name="paper-uwstereo",
    description="the paper's UWStereo rule (authors' validate_UWStereo): every ground truth value with "
                "|d| < 192, negative values included; bad-3.0 = err > 3 px; EPE per image then averaged, "
                "bad-3.0 pooled over all counted pixels",
    max_disp=192.0, min_disp=float("-inf"), abs_disp=True, negative_gt="count", region="all",
    outlier_abs=3.0, outlier_rel=None, outlier_name="bad-3.0", outlier_key="bad3.0",
    averaging="image", outlier_averaging="pixel", source=f"{AUTHORS} validate_UWStereo (commit 1ada227)",
), "uwstereo")
register_protocol(Protocol(
    name="paper-kitti",
    description="the paper's KITTI rule (authors' validate_kitti): ground truth d > 0 and |d| < 192; "
                "bad-3.0 = err > 3 px; EPE per image then averaged, bad-3.0 pooled",
    max_disp=192.0, min_disp=0.0, region="all", outlier_abs=3.0, outlier_rel=None, outlier_name="bad-3.0",
    outlier_key="bad3.0", averaging="image", outlier_averaging="pixel", source=f"{AUTHORS} validate_kitti",
))
register_protocol(Protocol(
    name="paper-sceneflow",
    description="the paper's SceneFlow rule (authors' validate_sceneflow): |d| < 768; bad-3.0 = err > 3 px; "
                "EPE per image then averaged (theirs: per batch of 8), bad-3.0 pooled",
    max_disp=768.0, min_disp=float("-inf"), abs_disp=True, use_valid_mask=False, region="all",
    outlier_abs=3.0, outlier_rel=None, outlier_name="bad-3.0", outlier_key="bad3.0",
    averaging="image", outlier_averaging="pixel", source=f"{AUTHORS} validate_sceneflow",
))
# The dataset each of the authors' rules is for; other datasets get the UWStereo (underwater) rule.
PAPER_RULES = {"uwstereo": "paper-uwstereo", "kitti15": "paper-kitti", "kitti12": "paper-kitti",
               "sceneflow": "paper-sceneflow", "middlebury": "paper-middlebury", "eth3d": "paper-eth3d"}
PAPER_DEFAULT = "paper-uwstereo"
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
    region="noc", outlier_abs=2.0, outlier_rel=None, outlier_name="bad-2.0", outlier_key="bad2.0",
    averaging="image",
    bad_taus=(0.5, 1.0, 2.0, 4.0),
))
register_protocol(Protocol(
    name="eth3d",
    description="ETH3D two-view: non-occluded pixels with ground truth, outliers err > 1.0 px (bad-1.0), "
                "per image then averaged over images",
    region="noc", outlier_abs=1.0, outlier_rel=None, outlier_name="bad-1.0", outlier_key="bad1.0",
    averaging="image",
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


# The authors count Middlebury and ETH3D as the benchmarks do: the same rules, named for the paper.
for _bench, _title in (("middlebury", "Middlebury"), ("eth3d", "ETH3D")):
    register_protocol(dataclasses.replace(
        PROTOCOLS[_bench], name=f"paper-{_bench}", source=f"{AUTHORS} validate_{_bench}",
        description=f"the paper's {_title} rule (authors' validate_{_bench}), the benchmark's own: "
                    + PROTOCOLS[_bench].description.split(": ", 1)[1]))


def get_protocol(name: str) -> Protocol:
    """The protocol called ``name`` (or an alias such as ``uwstereo``); ``paper`` without a dataset is the
    paper's underwater (UWStereo) rule: use :func:`resolve_protocol` where the dataset is known."""
    if name == "paper":
        return PROTOCOLS[PAPER_DEFAULT]
    key = _ALIASES.get(name, name)
    if key not in PROTOCOLS:
        known = sorted(set(PROTOCOLS) | set(_ALIASES) | {"paper"})
        raise InputError(f"unknown protocol {name!r}: use one of {', '.join(known)}")
    return PROTOCOLS[key]


def resolve_protocol(name: str, dataset: str) -> Protocol:
    """The protocol ``name`` for the dataset family ``dataset`` (``uwstereo``, ``kitti15``, ...):
    ``paper`` becomes the authors' rule for that dataset, anything else is :func:`get_protocol`."""
    if name != "paper":
        return get_protocol(name)
    if dataset in PAPER_RULES:
        return PROTOCOLS[PAPER_RULES[dataset]]
    rule = PROTOCOLS[PAPER_DEFAULT]
    return dataclasses.replace(rule, source=f"{rule.source}; the authors' code evaluates no {dataset}, so the "
                                            "paper's underwater (UWStereo) rule is applied")
