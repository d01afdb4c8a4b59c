"""Middlebury ``calib.txt``: ``cam0=[fx 0 cx; 0 fy cy; 0 0 1]``, ``doffs``, ``baseline`` (mm)."""

from __future__ import annotations

import re
from pathlib import Path

from ..errors import InputError
from ..sample import Calibration


def parse_calib_text(text: str, where: str = "calib.txt") -> tuple[Calibration, dict[str, float]]:
    """Parse calib.txt text; returns the calibration and the other numeric keys (ndisp, vmin...)."""
    fields: dict[str, str] = {}
    for line in text.splitlines():
        if "=" in line:
            key, value = line.split("=", 1)
            fields[key.strip()] = value.strip()
    if "cam0" not in fields or "baseline" not in fields:
        raise InputError(f"{where}: expected cam0=[...] and baseline= lines (Middlebury calib.txt)")
    nums = [float(x) for x in re.findall(r"[-+0-9.eE]+", fields["cam0"])]
    if len(nums) != 9:
        raise InputError(f"{where}: cam0 must be a 3x3 matrix, got {len(nums)} numbers")
    try:
        calib = Calibration(
            fx=nums[0], fy=nums[4], cx=nums[2], cy=nums[5],
            baseline=float(fields["baseline"]) / 1000.0,
            doffs=float(fields.get("doffs", 0.0)),
        )
        extra = {k: float(v) for k, v in fields.items() if k not in ("cam0", "cam1", "baseline", "doffs")}
    except ValueError as exc:
        raise InputError(f"{where}: {exc}") from None
    return calib, extra


def read_calib(path: str | Path) -> tuple[Calibration, dict[str, float]]:
    """Read a Middlebury calib.txt file (see :func:`parse_calib_text`)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"calibration not found: {path}")
    return parse_calib_text(path.read_text(), str(path))


def read_calibration(path: str | Path) -> Calibration:
    """A pair's calibration from a Middlebury ``calib.txt`` or a JSON file.

    JSON holds ``fx fy cx cy baseline [doffs]`` (baseline in metres), either
    at the top level or under ``"calibration"`` (as a store's manifest line has it).
    """
    import json

    path = Path(path)
    if not path.is_file():
        raise InputError(f"calibration not found: {path}")
    if path.suffix.lower() != ".json":
        return read_calib(path)[0]
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON: {exc}") from None
    if isinstance(data, dict) and isinstance(data.get("calibration"), dict):
        data = data["calibration"]
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a calibration mapping (fx, fy, cx, cy, baseline[, doffs])")
    try:
        return Calibration.from_dict(data)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def write_calib(path: str | Path, calib: Calibration, **extra: float) -> None:
    """Write a calib.txt in Middlebury's layout (baseline in mm)."""
    cam = f"[{calib.fx} 0 {calib.cx}; 0 {calib.fy} {calib.cy}; 0 0 1]"
    lines = [f"cam0={cam}", f"cam1=[{calib.fx} 0 {calib.cx + calib.doffs}; 0 {calib.fy} {calib.cy}; 0 0 1]",
             f"doffs={calib.doffs}", f"baseline={calib.baseline * 1000.0}"]
    lines += [f"{k}={v:g}" for k, v in extra.items()]
    Path(path).write_text("\n".join(lines) + "\n")
