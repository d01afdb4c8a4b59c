"""Round trips of every file format, byte order and invalid marker."""

import numpy as np
import pytest

from aquastereo.errors import InputError
from aquastereo.io import (
    linear_to_srgb, read_calib, read_exr, read_image, read_kitti_disparity, read_mask, read_pfm,
    srgb_to_linear, write_calib, write_exr, write_kitti_disparity, write_mask, write_pfm, write_png,
)
from aquastereo.sample import Calibration


@pytest.mark.parametrize("little", [True, False])
@pytest.mark.parametrize("shape", [(5, 7), (4, 6, 3)])
def test_pfm_round_trip_both_byte_orders(tmp_path, little, shape):
    a = np.random.default_rng(0).normal(size=shape).astype(np.float32)
    a.flat[3] = np.nan
    a.flat[4] = np.inf
    write_pfm(tmp_path / "a.pfm", a, little_endian=little)
    assert np.array_equal(read_pfm(tmp_path / "a.pfm"), a, equal_nan=True)


def test_pfm_rows_are_bottom_up_on_disk(tmp_path):
    # A hand-made big-endian file: the first stored row is the image's bottom row.
    body = np.array([[1, 2], [3, 4]], dtype=">f4")  # stored rows: bottom (1,2) then top (3,4)
    (tmp_path / "h.pfm").write_bytes(b"Pf\n2 2\n1.0\n" + body.tobytes())
    assert np.array_equal(read_pfm(tmp_path / "h.pfm"), [[3, 4], [1, 2]])


def test_pfm_truncated_is_input_error(tmp_path):
    (tmp_path / "t.pfm").write_bytes(b"Pf\n4 4\n-1.0\n" + b"\0" * 10)
    with pytest.raises(InputError, match="truncated"):
        read_pfm(tmp_path / "t.pfm")


def test_kitti_png_round_trip_and_zero_invalid(tmp_path):
    d = np.round(np.random.default_rng(1).uniform(0.5, 200, (6, 9)) * 256) / 256
    d[2, 3] = np.nan
    write_kitti_disparity(tmp_path / "d.png", d)
    back = read_kitti_disparity(tmp_path / "d.png")
    assert np.isnan(back[2, 3])
    assert np.allclose(back, d, equal_nan=True, atol=0)
    from PIL import Image

    raw = np.asarray(Image.open(tmp_path / "d.png"))
    assert raw.dtype == np.uint16 and raw[2, 3] == 0 and raw[0, 0] == int(round(d[0, 0] * 256))


def test_exr_round_trip_is_exact(tmp_path):
    x = np.random.default_rng(2).uniform(0, 8, (5, 7, 3)).astype(np.float32)
    write_exr(tmp_path / "x.exr", x)
    assert np.array_equal(read_exr(tmp_path / "x.exr"), x)


def test_srgb_transfer_matches_the_standard():
    # IEC 61966-2-1: linear 0.0031308 is the knee; sRGB 0.5 is linear 0.21404.
    assert srgb_to_linear(np.array([0.5]))[0] == pytest.approx(0.214041, abs=1e-5)
    assert linear_to_srgb(np.array([0.0031308]))[0] == pytest.approx(0.04045, abs=1e-5)
    x = np.linspace(0, 1, 101)
    assert np.allclose(linear_to_srgb(srgb_to_linear(x)), x, atol=1e-6)


def test_eight_bit_images_decode_by_table_to_the_same_values():
    """8-bit images (uint8, or float32 k/255 as read from a PNG) take the 256-code table; the values are
    colour-science's own decoding of each pixel, and anything else still goes through colour-science."""
    import colour

    def per_pixel(x):
        return np.asarray(colour.cctf_decoding(np.clip(x, 0.0, 1.0), function="sRGB"), dtype=np.float32)

    codes = np.random.default_rng(5).integers(0, 256, (31, 17, 3)).astype(np.uint8)
    as_read = codes.astype(np.float32) / np.float32(255)
    want = per_pixel(as_read)
    assert np.array_equal(srgb_to_linear(as_read), want)
    assert np.array_equal(srgb_to_linear(codes), want)
    assert srgb_to_linear(codes).dtype == np.float32
    off = as_read + np.float32(1e-3)  # not 8-bit: per pixel, clipped
    assert np.array_equal(srgb_to_linear(off), per_pixel(off))
    over = as_read.copy()
    over[0, 0, 0] = 2.0  # 510 / 255: not a code, so clipped to 1 as before
    assert srgb_to_linear(over)[0, 0, 0] == np.float32(1.0)
    bad = as_read.copy()
    bad[1, 1, 1] = np.nan
    assert np.array_equal(srgb_to_linear(bad), per_pixel(bad), equal_nan=True)


def test_eight_bit_encoding_gives_the_code_nearest_each_values_srgb():
    """linear_to_srgb8 against colour-science's float64 encoding rounded to the nearest code, on random
    values over four decades and on every float32 within 3 ulps of each code's boundary."""
    import colour

    from aquastereo.io import linear_to_srgb8
    from aquastereo.io.images import to_uint8

    def nearest(x):
        x = np.clip(np.nan_to_num(np.asarray(x, dtype=np.float32), nan=0.0), 0.0, 1.0).astype(np.float64)
        return np.floor(np.asarray(colour.cctf_encoding(x, function="sRGB")) * 255 + 0.5).astype(np.uint8)

    rng = np.random.default_rng(9)
    x = np.concatenate([rng.random(200_000, dtype=np.float32) ** k for k in (1, 2, 4, 8)])
    assert np.array_equal(linear_to_srgb8(x), nearest(x))
    edges = np.asarray(colour.cctf_decoding((np.arange(255) + 0.5) / 255, function="sRGB"), dtype=np.float32)
    near = np.concatenate([(edges.view(np.int32) + d).view(np.float32) for d in range(-3, 4)])
    got = linear_to_srgb8(near)
    assert np.array_equal(got, nearest(near))
    assert set(np.unique(got)) == set(range(256))  # every code is reached
    # Hand-checked values: the knee, mid grey, out of range, NaN, -0.0; shape and dtype are kept.
    special = np.array([[0.0031308, 0.18, 0.5], [-0.0, -1.0, 2.0], [np.nan, np.inf, 1.0]], dtype=np.float32)
    assert linear_to_srgb8(special).tolist() == [[10, 118, 188], [0, 0, 255], [0, 255, 255]]
    assert linear_to_srgb8(special).dtype == np.uint8
    assert linear_to_srgb8(np.zeros((0, 3))).shape == (0, 3)
    # What the float path rounds to agrees except at a handful of boundaries (float32 rounding).
    assert np.count_nonzero(linear_to_srgb8(x) != to_uint8(linear_to_srgb(x))) <= 10


def test_png_and_mask_round_trip(tmp_path):
    img = np.random.default_rng(3).integers(0, 256, (4, 5, 3)).astype(np.float32) / 255
    write_png(tmp_path / "i.png", img)
    assert np.array_equal(read_image(tmp_path / "i.png"), img)
    m = np.random.default_rng(4).random((4, 5)) > 0.5
    write_mask(tmp_path / "m.png", m)
    assert np.array_equal(read_mask(tmp_path / "m.png"), m)


def test_calib_txt_round_trip_in_millimetres(tmp_path):
    c = Calibration(fx=3979.911, fy=3979.911, cx=1244.772, cy=1019.507, baseline=0.193001, doffs=124.343)
    write_calib(tmp_path / "calib.txt", c, ndisp=270)
    text = (tmp_path / "calib.txt").read_text()
    assert "baseline=193.001" in text
    back, extra = read_calib(tmp_path / "calib.txt")
    assert back.to_dict() == pytest.approx(c.to_dict())
    assert extra["ndisp"] == 270


def test_missing_files_are_input_errors(tmp_path):
    for reader in (read_pfm, read_exr, read_image, read_kitti_disparity, read_calib):
        with pytest.raises(InputError, match="not found"):
            reader(tmp_path / "nope")
