"""Float32 scene-linear RGB as OpenEXR (ZIP-compressed, lossless)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenEXR

from ..errors import InputError


#: Scene-linear float32 radiance is mostly mantissa noise to a lossless coder: ZIP saves a few per cent
#: at ten times the time, and the better codecs (ZSTD, HTJ2K) need OpenEXR >= 3.4 to read. So views are
#: written uncompressed: lossless and readable by every EXR reader.
EXR_COMPRESSION = OpenEXR.NO_COMPRESSION


def write_exr(path: str | Path, rgb: np.ndarray) -> None:
    """Write an H x W x 3 float32 image to ``path`` (uncompressed: :data:`EXR_COMPRESSION`)."""
    rgb = np.ascontiguousarray(rgb, dtype=np.float32)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"write_exr expects H x W x 3, got {rgb.shape}")
    header = {"compression": EXR_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"RGB": rgb}) as f:
        f.write(str(path))


def read_exr(path: str | Path) -> np.ndarray:
    """Read the RGB channels of an EXR as H x W x 3 float32."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"EXR not found: {path}")
    try:
        with OpenEXR.File(str(path)) as f:
            channels = f.channels()
            if "RGB" in channels:
                return np.asarray(channels["RGB"].pixels, dtype=np.float32)
            if "RGBA" in channels:
                return np.asarray(channels["RGBA"].pixels[..., :3], dtype=np.float32)
    except (OSError, RuntimeError) as exc:
        raise InputError(f"cannot read EXR {path}: {exc}") from None
    raise InputError(f"{path}: EXR has no RGB channels (found {', '.join(channels)})")
