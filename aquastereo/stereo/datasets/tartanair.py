"""TartanAir (e.g. its underwater ``ocean`` environment): depth in metres as .npy.

Layout (TartanAir v1 as distributed)::

    ROOT/<env>/<Easy|Hard>/<P000>/image_left/000000_left.png
                                   image_right/000000_right.png
                                   depth_left/000000_left_depth.npy

``ROOT`` may also be one environment folder. The documented rig: 640 x 480,
fx = fy = 320, cx = 320, cy = 240, baseline 0.25 m, so ``d = 80 / z``.
Splits are environment names; ids ``<env>/<Easy|Hard>/<P000>/<frame>``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import InputError
from ...geometry import depth_to_disparity
from ...io import read_image
from ...sample import Calibration, StereoSample
from .base import Dataset, Entry, layout_error, require_root

CALIBRATION = Calibration(fx=320.0, fy=320.0, cx=320.0, cy=240.0, baseline=0.25)
EXPECTED = "ROOT/<env>/<Easy|Hard>/<P000>/image_left/*_left.png, image_right/*_right.png, depth_left/*_left_depth.npy"


def open_tartanair(root=None, env: str | None = None, **_: object) -> Dataset:
    """TartanAir stereo with disparity from the left depth; ``env`` keeps one environment."""
    root = require_root(root, "tartanair", EXPECTED)
    entries = []
    for left in sorted(root.rglob("image_left/*_left.png")):
        seq = left.parent.parent
        rel = seq.relative_to(root).parts
        # <env>/<level>/<P000> below ROOT, or <level>/<P000> when ROOT is one environment.
        env_name = rel[0] if len(rel) >= 3 else root.name
        if env and env_name != env:
            continue
        frame = left.stem[: -len("_left")]
        sid = "/".join(([env_name] if len(rel) < 3 else []) + list(rel) + [frame])
        entries.append(Entry(sid, env_name, _loader(seq, frame, sid)))
    if not entries:
        raise layout_error("tartanair", root, EXPECTED)
    return Dataset("tartanair", f"tartanair:{root}", entries, default_protocol="paper")


def _loader(seq: Path, frame: str, sid: str):
    def load() -> StereoSample:
        paths = [seq / "image_left" / f"{frame}_left.png", seq / "image_right" / f"{frame}_right.png",
                 seq / "depth_left" / f"{frame}_left_depth.npy"]
        for p in paths:
            if not p.is_file():
                raise InputError(f"tartanair: {sid}: missing {p}")
        depth = np.load(paths[2])
        return StereoSample(left=read_image(paths[0]), right=read_image(paths[1]),
                            disparity=depth_to_disparity(depth, CALIBRATION), calibration=CALIBRATION,
                            source=f"tartanair:{paths[0]}")
    return load
