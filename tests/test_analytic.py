"""The analytic renderer against the revised model's closed form."""

import numpy as np
import pytest
import torch

from aquastereo.geometry import lr_consistency
from aquastereo.io import linear_to_srgb, srgb_to_linear
from aquastereo.media import WaterCondition, resolve_optics
from aquastereo.render.analytic import backscatter, render_pair_analytic, revised_model
from aquastereo.sample import Calibration
from aquastereo.sources.motorcycle import load_motorcycle


def test_backscatter_matches_closed_form_to_float_precision():
    r = torch.tensor([0.0, 0.5, 1.0, 3.0, 10.0, 50.0, float("inf")], dtype=torch.float64).view(1, 1, 1, -1)
    beta_b = torch.tensor([[0.4, 0.1, 0.05]], dtype=torch.float64)
    b_inf = torch.tensor([[0.2, 0.5, 0.7]], dtype=torch.float64)
    got = backscatter(r, beta_b, b_inf)[0, :, 0].numpy()
    rr = r.view(-1).numpy()
    for k in range(3):
        want = b_inf[0, k].item() * (1 - np.exp(-beta_b[0, k].item() * rr))
        assert np.allclose(got[k], want, rtol=1e-14, atol=0)
    # rises with range and levels off at B_inf
    assert np.all(np.diff(got, axis=1) >= 0)
    assert np.allclose(got[:, -1], b_inf[0].numpy())


def test_revised_model_is_direct_plus_backscatter():
    j = torch.rand(2, 3, 4, 5, dtype=torch.float64)
    r = torch.rand(2, 1, 4, 5, dtype=torch.float64) * 10
    bd, bb, binf = (torch.rand(2, 3, dtype=torch.float64) for _ in range(3))
    out = revised_model(j, r, bd, bb, binf)
    want = j * torch.exp(-bd[:, :, None, None] * r) + binf[:, :, None, None] * (1 - torch.exp(-bb[:, :, None, None] * r))
    assert torch.allclose(out, want, rtol=1e-12)
    # open water (no surface) is pure veiling light
    r[0, 0, 0, 0] = float("inf")
    assert torch.allclose(revised_model(j, r, bd, bb, binf)[0, :, 0, 0], binf[0])


def test_fronto_parallel_plane_pair_is_attenuated_as_predicted():
    cal = Calibration(fx=50.0, fy=50.0, cx=15.5, cy=11.5, baseline=0.1)
    d = np.full((24, 32), 5.0, np.float32)  # z = 1 m
    tex = np.full((24, 32, 3), 0.5, np.float32)
    optics = resolve_optics(WaterCondition(water_type="II", depth_m=3.0))
    r = render_pair_analytic(tex, tex, d, cal, optics, lights="sun")
    centre_range = r.left_range[11, 15]
    expected = [0.5 * s * np.exp(-bd * centre_range) + bi * (1 - np.exp(-bb * centre_range))
                for s, bd, bb, bi in zip(optics.sun_at_depth, optics.beta_d, optics.beta_b, optics.b_inf)]
    assert np.allclose(r.left[11, 15], expected, rtol=1e-5)
    # A uniform fronto-parallel plane: each right pixel's ray has the same length as the
    # left pixel's at the same column, so where the right view sees the plane it matches.
    assert r.right_valid[:, :27].all() and not r.right_valid[:, 28:].any()
    assert np.allclose(r.right[:, :27], r.left[:, :27], rtol=1e-5)


def test_motorcycle_pair_stays_lr_consistent():
    s = load_motorcycle()
    optics = resolve_optics(WaterCondition(water_type="IB", depth_m=5.0))
    r = render_pair_analytic(srgb_to_linear(s.left), srgb_to_linear(s.right), s.disparity, s.calibration, optics)
    gain = 0.9 / np.percentile(r.left.max(axis=2), 99.5)
    lr = lr_consistency(linear_to_srgb(r.left * gain), linear_to_srgb(r.right * gain), s.disparity)
    assert lr.break_px <= 1.0
    assert lr.n > 0.8 * s.disparity.size
