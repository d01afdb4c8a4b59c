"""8/16-bit images and the sRGB transfer function (through colour-science)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from ..errors import InputError


def _colour():
    """colour-science, imported when a transfer function is first needed (it takes about 1.5 s)."""
    import colour

    return colour


def srgb_to_linear(image: np.ndarray) -> np.ndarray:
    """Display sRGB in [0, 1] to scene-linear (IEC 61966-2-1 EOTF).

    An 8-bit image (uint8, or float32 holding exactly ``k / 255``, as read
    from a PNG) is looked up in colour-science's decoding of the 256 codes:
    the same float32 values, about 5x sooner than decoding each pixel.
    """
    image = np.asarray(image)
    codes = _eight_bit_codes(image)
    if codes is not None:
        return _decode_table()[codes]
    return np.asarray(_colour().cctf_decoding(np.clip(image, 0.0, 1.0), function="sRGB"), dtype=np.float32)


@lru_cache(maxsize=1)
def _decode_table() -> np.ndarray:
    table = np.asarray(_colour().cctf_decoding(np.arange(256, dtype=np.float32) / np.float32(255), function="sRGB"),
                       dtype=np.float32)
    table.flags.writeable = False
    return table


def _eight_bit_codes(image: np.ndarray) -> np.ndarray | None:
    """The image's 8-bit codes (uint8) if it holds nothing else, else None."""
    if image.dtype == np.uint8:
        return image
    if image.dtype != np.float32 or image.size == 0:
        return None
    scaled = np.rint(image * np.float32(255))
    if not (scaled.min() >= 0 and scaled.max() <= 255):  # also False with NaN
        return None
    codes = scaled.astype(np.uint8)
    return codes if np.array_equal(codes.astype(np.float32) / np.float32(255), image) else None


def linear_to_srgb(image: np.ndarray) -> np.ndarray:
    """Scene-linear to display sRGB in [0, 1], clipping out-of-gamut values."""
    return np.asarray(_colour().cctf_encoding(np.clip(image, 0.0, 1.0), function="sRGB"), dtype=np.float32)


def linear_to_srgb8(image: np.ndarray) -> np.ndarray:
    """Scene-linear to 8-bit display sRGB codes (uint8), clipping out-of-gamut values (NaN -> 0).

    Each value gets the code nearest its sRGB encoding (colour-science's, in
    float64; a value exactly half-way rounds up), found from where the codes
    change in linear light: the code of the value's float32 bucket (its
    sign, exponent and first 10 mantissa bits), plus one if the value lies
    past the one boundary that bucket may hold. About 5x sooner than
    encoding each pixel and rounding (:func:`linear_to_srgb`, then
    :func:`to_uint8`), whose float32 rounding gives the neighbouring code for
    4-7 values in a million (measured on random values and procedural scenes).
    """
    x = np.clip(np.nan_to_num(np.asarray(image, dtype=np.float32), nan=0.0), np.float32(0.0), np.float32(1.0))
    base, bound = _encode_table()
    bucket = (x.view(np.uint32) & np.uint32(0x7FFFFFFF)) >> _BUCKET_SHIFT  # -0.0 in the bucket of 0
    return base[bucket] + (x >= bound[bucket])


#: Low mantissa bits dropped from a float32 to find its bucket in :func:`linear_to_srgb8`'s table.
_BUCKET_SHIFT = 13


@lru_cache(maxsize=1)
def _encode_table() -> tuple[np.ndarray, np.ndarray]:
    """Per float32 bucket of [0, 1]: the code at its lowest value, and the linear value from which the next
    code starts (float32, the smallest one at or past the boundary; inf past the last code)."""
    # Where code k + 1 starts: the decoding of (k + 0.5) / 255, through colour-science in float64.
    edges = np.asarray(_colour().cctf_decoding((np.arange(255) + 0.5) / 255, function="sRGB"), dtype=np.float64)
    edges32 = edges.astype(np.float32)
    edges32 = np.where(edges32 < edges, np.nextafter(edges32, np.float32(np.inf)), edges32)  # x >= e exactly
    lowest = (np.arange((np.float32(1.0).view(np.uint32) >> _BUCKET_SHIFT) + 1, dtype=np.uint32)
              << _BUCKET_SHIFT).view(np.float32)
    base = np.searchsorted(edges32, lowest, side="right")
    if np.diff(base).max() > 1 or (edges32[1:] <= edges32[:-1]).any():
        raise AssertionError("a float32 bucket spans two 8-bit sRGB codes' boundaries")
    bound = np.append(edges32, np.float32(np.inf))[base].astype(np.float32)
    base = base.astype(np.uint8)
    base.flags.writeable = bound.flags.writeable = False
    return base, bound


def open_image(path: str | Path, what: str = "image") -> Image.Image:
    """Open and decode an image file; a missing or unreadable one is one clear line naming ``what`` it is."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} not found: {path}")
    try:
        img = Image.open(path)
        img.load()
    except (UnidentifiedImageError, OSError) as exc:
        raise InputError(f"cannot read {what} {path}: {exc}") from None
    return img




def read_image(path: str | Path, channels: str = "convert") -> np.ndarray:
    """Read an 8- or 16-bit image as float32 RGB in [0, 1], H x W x 3.

    ``channels="convert"`` turns grayscale into three equal channels and drops
    an alpha channel; ``"strict"`` refuses anything that is not RGB.
    """
    img = open_image(path)
    if channels == "strict" and img.mode not in ("RGB",):
        raise InputError(f"{path}: expected an RGB image, got mode {img.mode}")
    if img.mode in ("I;16", "I;16B", "I;16L", "I"):
        arr = np.asarray(img, dtype=np.float32) / 65535.0
        return np.repeat(arr[..., None], 3, axis=2)
    return np.asarray(img.convert("RGB"), dtype=np.float32) / 255.0


def to_uint8(image: np.ndarray) -> np.ndarray:
    """Quantise [0, 1] floats to 8 bits, rounding to nearest (NaN -> 0)."""
    return np.round(np.clip(np.nan_to_num(image, nan=0.0), 0.0, 1.0) * 255.0).astype(np.uint8)


#: zlib level of the PNGs written. Lossless at any level; 1 encodes several times faster than PIL's
#: default 6 for somewhat larger files (the pixels are the same at every level).
PNG_COMPRESS_LEVEL = 1


def write_png(path: str | Path, srgb: np.ndarray) -> None:
    """Write display sRGB in [0, 1] (H x W x 3 or H x W) as an 8-bit PNG."""
    Image.fromarray(to_uint8(srgb)).save(path, format="PNG", compress_level=PNG_COMPRESS_LEVEL)


def write_mask(path: str | Path, mask: np.ndarray) -> None:
    """Write a bool mask as an 8-bit PNG (255 = True)."""
    Image.fromarray(np.where(np.asarray(mask, dtype=bool), 255, 0).astype(np.uint8), mode="L").save(
        path, format="PNG", compress_level=PNG_COMPRESS_LEVEL)


def read_mask(path: str | Path) -> np.ndarray:
    """Read a mask PNG: pixels above half intensity are True."""
    arr = np.asarray(open_image(path, "mask").convert("L"))
    return arr >= 128
