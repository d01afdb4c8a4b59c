"""Portable Float Map: the disparity format of SceneFlow and Middlebury.

Rows are stored bottom-up; a negative scale means little-endian data.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import InputError

_HEADER = re.compile(rb"^(PF|Pf)\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s", re.S)


def read_pfm(path: str | Path) -> np.ndarray:
    """Read a PFM as float32, top row first: H x W (``Pf``) or H x W x 3 (``PF``)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"PFM not found: {path}")
    data = path.read_bytes()
    # The header is three whitespace-separated lines; the scale line ends with one whitespace byte.
    m = _HEADER.match(data)
    if m is None:
        raise InputError(f"{path}: not a PFM file (bad header)")
    kind, width, height, scale = m.group(1), int(m.group(2)), int(m.group(3)), float(m.group(4))
    channels = 3 if kind == b"PF" else 1
    dtype = np.dtype("<f4") if scale < 0 else np.dtype(">f4")
    count = width * height * channels
    body = data[m.end(): m.end() + count * 4]
    if len(body) != count * 4:
        raise InputError(f"{path}: PFM truncated ({len(body)} of {count * 4} data bytes)")
    arr = np.frombuffer(body, dtype=dtype).reshape(height, width, channels)[::-1]
    arr = arr.astype(np.float32)
    return arr[..., 0] if channels == 1 else arr


def pfm_size(path: str | Path) -> tuple[int, int]:
    """(width, height) from a PFM's header, checking that the file holds all its data."""
    path = Path(path)
    with open(path, "rb") as f:
        head = f.read(256)
    m = _HEADER.match(head)
    if m is None:
        raise InputError(f"{path}: not a PFM file (bad header)")
    width, height = int(m.group(2)), int(m.group(3))
    need = m.end() + width * height * (3 if m.group(1) == b"PF" else 1) * 4
    if path.stat().st_size < need:
        raise InputError(f"{path}: PFM truncated ({path.stat().st_size} of {need} bytes)")
    return width, height


def write_pfm(path: str | Path, array: np.ndarray, little_endian: bool = True) -> None:
    """Write an H x W or H x W x 3 float array as PFM, bottom row first."""
    arr = np.asarray(array, dtype=np.float32)
    if arr.ndim == 2:
        kind = b"Pf"
    elif arr.ndim == 3 and arr.shape[2] == 3:
        kind = b"PF"
    else:
        raise ValueError(f"write_pfm expects H x W or H x W x 3, got {arr.shape}")
    h, w = arr.shape[:2]
    dtype = np.dtype("<f4") if little_endian else np.dtype(">f4")
    scale = b"-1.0" if little_endian else b"1.0"
    with open(path, "wb") as f:
        f.write(kind + b"\n" + f"{w} {h}\n".encode() + scale + b"\n")
        f.write(np.ascontiguousarray(arr[::-1], dtype=dtype).tobytes())
