"""Colour and contrast statistics against hand-computed cases."""

import numpy as np
import pytest

from aquastereo.quality import image_stats, uciqe, uicm, uiconm, uiqm, uism


def test_a_flat_grey_image_scores_zero():
    grey = np.full((32, 32, 3), 0.5)
    st = image_stats(grey)
    assert abs(st["a_mean"]) < 0.01 and abs(st["b_mean"]) < 0.01  # the sRGB matrix rounds D65 slightly
    assert st["rms_contrast"] == pytest.approx(0, abs=1e-9)
    assert uciqe(grey) == pytest.approx(0, abs=1e-4)
    assert uicm(grey) == 0 and uism(grey) == 0 and uiconm(grey) == 0 and uiqm(grey) == 0


def test_hand_made_cases():
    half = np.zeros((32, 32, 3))
    half[:, 16:] = 1.0  # black and white: L* spread 0..100, no chroma
    assert uciqe(half) == pytest.approx(0.2745, abs=1e-3)
    red = np.zeros((16, 16, 3))
    red[..., 0] = 1.0  # RG = 255, YB = 127.5, no spread
    assert uicm(red) == pytest.approx(-0.0268 * np.hypot(255, 127.5))


def test_haze_lowers_colour_and_contrast_scores():
    rng = np.random.default_rng(0)
    scene = np.clip(rng.random((64, 64, 3)) ** 0.7, 0, 1)
    veil = np.array([0.1, 0.45, 0.5])  # a blue-green backscatter colour
    hazy = 0.35 * scene + 0.65 * veil
    assert uciqe(hazy) < uciqe(scene) and uiqm(hazy) < uiqm(scene)
    assert image_stats(hazy)["rms_contrast"] < image_stats(scene)["rms_contrast"]
