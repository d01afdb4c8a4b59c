"""Mitsuba rendering of the lifted disparity: radiometry, alignment, disparity, validity, denoise.

Truth is analytic (Beer-Lambert, plane geometry), never another render.
"""

import numpy as np
import pytest

torch = pytest.importorskip("torch")
mi = pytest.importorskip("mitsuba")

from aquastereo.geometry import ray_norm  # noqa: E402
from aquastereo.media.optics import WaterOptics  # noqa: E402
from aquastereo.render.denoise import denoise  # noqa: E402
from aquastereo.render.mitsuba_render import build_view_scenes, render_pair  # noqa: E402
from aquastereo.render.mesh import disparity_to_mesh  # noqa: E402
from aquastereo.render.variant import LLVM_VARIANTS, VariantInfo, find_libllvm, select_variant  # noqa: E402
from aquastereo.sample import Calibration  # noqa: E402

torch.set_num_threads(1)


def optics(c=(0.12, 0.06, 0.03), albedo=(0.0, 0.0, 0.0), g=0.9, sun=(1.0, 1.0, 1.0)) -> WaterOptics:
    b = tuple(ci * ai for ci, ai in zip(c, albedo))
    a = tuple(ci - bi for ci, bi in zip(c, b))
    return WaterOptics(
        a=a, b=b, c=c, albedo=albedo, g=g, kd=a, sun_at_depth=sun,
        beta_d=c, beta_b=c, b_inf=(0.0, 0.0, 0.0), camera="test",
    )


def _variants():
    out = [pytest.param("scalar_rgb", id="scalar_rgb")]
    llvm = next((v for v in LLVM_VARIANTS if v in mi.variants()), None)
    path, why = find_libllvm()
    reason = None if (llvm and path) else ("no LLVM variant in the wheel" if not llvm else why)
    out.append(pytest.param(llvm or "llvm_ad_rgb", id="llvm",
                            marks=pytest.mark.skipif(reason is not None, reason=reason or "")))
    return out


@pytest.fixture(autouse=True)
def _restore_variant():
    yield
    select_variant("scalar_rgb")


def test_select_variant_reports_choice():
    info = select_variant()
    assert isinstance(info, VariantInfo)
    assert info.variant == mi.variant()
    assert select_variant() is info  # idempotent
    if info.variant.startswith("llvm"):
        assert info.llvm_path


@pytest.mark.parametrize("variant", _variants())
def test_absorbing_water_beer_lambert(variant):
    """Emissive fronto-parallel plane in a pure absorber: L = J exp(-c r) per channel."""
    select_variant(variant)
    h = w = 16
    cal = Calibration(fx=16.0, fy=16.0, cx=7.5, cy=7.5, baseline=0.1)
    c = np.array([0.12, 0.06, 0.03])
    J = np.array([0.8, 0.5, 0.3], np.float32)
    tex = np.broadcast_to(J, (h, w, 3)).copy()
    for z in (1.0, 3.0, 10.0):
        d = np.full((h, w), cal.fx * cal.baseline / z, np.float32)
        out = render_pair(tex, d, cal, optics(c=tuple(c)), lights="sun", spp=384, aov_spp=128, denoise=False)
        assert out.variant == variant
        r = z * ray_norm(h, w, cal).astype(np.float64)
        truth = J * np.exp(-c * r[..., None])
        inner = (slice(1, -1), slice(1, -1))  # border pixels are half covered by the mesh
        ratio = (out.left_linear[inner] / truth[inner]).reshape(-1, 3).mean(axis=0)
        np.testing.assert_allclose(ratio, 1.0, atol=0.02, err_msg=f"range {z} m")
        centre = (out.left_linear[6:10, 6:10] / truth[6:10, 6:10]).reshape(-1, 3).mean(axis=0)
        np.testing.assert_allclose(centre, 1.0, atol=0.03, err_msg=f"range {z} m, centre")
        # Range AOV is the distance along the ray.
        np.testing.assert_allclose(out.left_range[inner], r[inner], rtol=0.003)


@pytest.mark.parametrize("variant", _variants())
def test_coverage_and_range_of_half_covered_pixels(variant):
    """The mesh ends mid-pixel on the border: those pixels are half covered, at the plane's true range.

    Mitsuba's shape_index AOV holds a registry id that grows with every scene a
    process loads (not 1): read as 1, half-covered pixels came out covered, at
    half their range, and a pair rendered twice differed (ids 2, then 3).
    """
    select_variant(variant)
    h = w = 16
    cal = Calibration(fx=16.0, fy=16.0, cx=7.5, cy=7.5, baseline=0.1)
    tex = np.full((h, w, 3), 0.5, np.float32)
    d = np.full((h, w), cal.fx * cal.baseline / 2.0, np.float32)
    keep = [mi.load_dict({"type": "scene", "r": {"type": "rectangle"}}) for _ in range(3)]  # registry ids move on
    # the AOV pass (spp < aov_spp), then (vectorised variants) the surface pass's own camera rays
    for spp, aov_spp in ((4, 256), (256, 256)):
        runs = [render_pair(tex, d, cal, optics(), lights="sun", spp=spp, aov_spp=aov_spp, denoise=False)
                for _ in range(2)]
        r = 2.0 * ray_norm(h, w, cal).astype(np.float64)
        for out in runs:
            edge = out.left_coverage[1:-1, 0]
            assert np.all(np.abs(out.left_coverage[1:-1, 1:-1] - 1.0) < 1e-6)
            assert np.all((edge > 0.35) & (edge < 0.65)), edge
            np.testing.assert_allclose(out.left_range[1:-1, 0], r[1:-1, 0], rtol=0.01)
            np.testing.assert_allclose(out.left_range[1:-1, 1:-1], r[1:-1, 1:-1], rtol=0.003)
        np.testing.assert_array_equal(runs[0].left_coverage, runs[1].left_coverage)
        assert runs[0].settings["aov"] == ("surface pass camera rays" if spp >= aov_spp and variant != "scalar_rgb"
                                           else "aov pass")
    del keep


def test_texture_and_principal_point_alignment():
    """The left view reproduces its texture pixel for pixel, with an off-centre principal point."""
    select_variant("scalar_rgb")
    h, w = 12, 20
    cal = Calibration(fx=18.0, fy=18.0, cx=6.3, cy=7.8, baseline=0.1)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    tex = np.stack([0.05 + 0.04 * xs, 0.1 + 0.06 * ys, np.full_like(xs, 0.5)], axis=2)  # ramps: box-filter exact
    d = np.full((h, w), cal.fx * cal.baseline / 2.0, np.float32)
    out = render_pair(tex, d, cal, optics(c=(1e-6, 1e-6, 1e-6)), spp=64, aov_spp=256, denoise=False)
    np.testing.assert_allclose(out.left_linear[1:-1, 1:-1], tex[1:-1, 1:-1], atol=0.01)
    # Range minimum sits on the principal point's ray: compare the whole map to the analytic range.
    np.testing.assert_allclose(out.left_range[1:-1, 1:-1], 2.0 * ray_norm(h, w, cal)[1:-1, 1:-1], rtol=0.003)
    # The mesh spans pixel centres: border pixels are half covered, exactly.
    np.testing.assert_allclose(out.left_coverage[3:-3, 0], 0.5, atol=0.1)
    np.testing.assert_allclose(out.left_coverage[3:-3, 3:-3], 1.0)


def _stepped_scene():
    """48 x 64: a slanted background plane (disparity linear in x, y) and a nearer box."""
    h, w = 48, 64
    cal = Calibration(fx=60.0, fy=60.0, cx=30.3, cy=21.7, baseline=0.2)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    a, bx, cy_ = 6.0, 0.05, 0.03
    d = a + bx * xs + cy_ * ys
    box = (ys >= 15) & (ys <= 35) & (xs >= 25) & (xs <= 45)
    d[box] = 12.0
    return cal, d.astype(np.float32), (a, bx, cy_)


def _true_left_disparity(x, y, params):
    a, bx, cy_ = params
    inside = (y >= 15) & (y <= 35) & (x >= 25) & (x <= 45)
    return np.where(inside, 12.0, a + bx * x + cy_ * y)


def test_right_view_disparity_matches_geometry():
    select_variant("scalar_rgb")
    cal, d, params = _stepped_scene()
    h, w = d.shape
    tex = np.full((h, w, 3), 0.5, np.float32)
    out = render_pair(tex, d, cal, optics(), spp=4, aov_spp=16, denoise=False)
    np.testing.assert_allclose(out.disparity, d, rtol=1e-5)
    dr = out.right_disparity
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    xl = xs + dr  # where the right pixel's surface point lies in the left view
    truth = _true_left_disparity(xl, ys, params)
    # Away from the box outline (mixed pixels) and the image border.
    near_edge = np.zeros_like(out.right_valid)
    for dx in range(-2, 3):
        for dy in range(-2, 3):
            near_edge |= np.roll(np.roll(np.abs(dr - 12.0) < 1.0, dy, 0), dx, 1) ^ (np.abs(dr - 12.0) < 1.0)
    use = out.right_valid & (out.right_coverage > 0.999) & ~near_edge
    use[:2] = use[-2:] = False
    use[:, :2] = use[:, -2:] = False
    assert use.sum() > 0.5 * h * w
    err = np.abs(dr - truth)[use]
    assert err.mean() < 0.5, err.mean()
    assert np.percentile(err, 95) < 0.5
    # Left range agrees with the plane geometry too.
    zl = cal.fx * cal.baseline / _true_left_disparity(xs, ys, params)
    inner = (out.left_coverage > 0.999)
    rel = np.abs(out.left_range - zl * ray_norm(h, w, cal))[inner] / (zl * ray_norm(h, w, cal))[inner]
    assert np.median(rel) < 0.003


def test_right_view_disocclusion_is_invalid():
    select_variant("scalar_rgb")
    cal, d, _ = _stepped_scene()
    h, w = d.shape
    out = render_pair(np.full((h, w, 3), 0.5, np.float32), d, cal, optics(), spp=2, aov_spp=16, denoise=False)
    rows = slice(18, 33)
    # Box right edge: left x 45 -> right x 33; the background beside it,
    # left x 46, lands at right x = 46 - d(46, y) = 37.7 - 0.03 y (36.7 .. 37.2).
    assert not out.right_valid[rows, 34:37].any()
    assert out.right_valid[rows, 38:52].all()
    # The right image's right edge shows what the left camera never saw (mesh ends at left x 63 -> right ~53).
    assert not out.right_valid[rows, 55:].any()
    assert out.right_valid[rows, 15:32].all()  # the box itself
    assert out.right_valid[rows, 3:11].all()  # background left of the box
    # The skirt (the cut faces pushed back to the background's depth, left x 45..46 at d = 8.3 + 0.03 y)
    # fills the left view's crack only: from the right camera it is a strip at right x ~36.7..37.7, and
    # the rest of the disocclusion still opens onto water the left camera never saw.
    assert np.isnan(out.right_range[rows, 34:36]).all()
    ys = np.arange(h, dtype=np.float64)[rows]
    z_skirt = cal.fx * cal.baseline / (6.0 + 0.05 * 46 + 0.03 * ys)
    np.testing.assert_allclose(out.right_range[rows, 36], z_skirt * ray_norm(h, w, cal)[rows, 36], rtol=0.02)
    bare = render_pair(np.full((h, w, 3), 0.5, np.float32), d, cal, optics(), spp=2, aov_spp=16, denoise=False,
                       mesh_skirt=False)
    assert not bare.right_valid[rows, 34:37].any()
    assert np.isnan(bare.right_range[rows, 34:37]).all()  # without the skirt: seen through the mesh's cut


def test_sun_backscatter_and_spot_lights_render():
    """Scattering water lit by the sun glows; spots add light; sun+spot is the sum of both passes."""
    select_variant("scalar_rgb")
    h, w = 12, 16
    cal = Calibration(fx=14.0, fy=14.0, cx=7.5, cy=5.5, baseline=0.1)
    d = np.full((h, w), cal.fx * cal.baseline / 3.0, np.float32)
    tex = np.full((h, w, 3), 0.4, np.float32)
    water = optics(c=(0.4, 0.2, 0.15), albedo=(0.5, 0.7, 0.75), sun=(0.3, 0.6, 0.7))
    clear = optics(c=(0.4, 0.2, 0.15), albedo=(0.0, 0.0, 0.0), sun=(0.3, 0.6, 0.7))
    kw = dict(spp=32, denoise=False)
    sun = render_pair(tex, d, cal, water, lights="sun", **kw).left_linear.mean((0, 1))
    absorb = render_pair(tex, d, cal, clear, lights="sun", **kw).left_linear.mean((0, 1))
    spot = render_pair(tex, d, cal, water, lights="spot", **kw).left_linear.mean((0, 1))
    both = render_pair(tex, d, cal, water, lights="sun+spot", **kw)
    assert (sun > absorb * 1.05).all()  # backscatter and forward scatter add light
    assert (spot > 0).all()
    np.testing.assert_allclose(both.left_linear.mean((0, 1)), sun + spot, rtol=0.1)
    assert np.isfinite(both.left_linear).all() and np.isfinite(both.right_linear).all()
    assert set(both.timings) >= {"scene_build", "render_left", "render_right", "denoise", "total"}


def test_build_view_scenes_are_plain_dicts():
    select_variant("scalar_rgb")
    cal = Calibration(fx=10.0, fy=10.0, cx=4.5, cy=3.5, baseline=0.1)
    d = np.full((8, 10), 0.5, np.float32)
    mesh = disparity_to_mesh(d, cal)
    scenes = build_view_scenes(mesh, np.full((8, 10, 3), 0.5, np.float32), cal, 8, 10, optics(),
                               "right", lights="sun+spot", spp=2, veil="volumetric")
    assert set(scenes) == {"surface", "veil", "spot", "aov"}
    fast = build_view_scenes(mesh, np.full((8, 10, 3), 0.5, np.float32), cal, 8, 10, optics(), "right", lights="sun")
    assert set(fast) == {"surface", "aov"}  # the veil comes from the light model
    for scene in scenes.values():
        assert isinstance(scene, dict) and scene["type"] == "scene"
        img = np.array(mi.render(mi.load_dict(scene), spp=2))
        assert img.shape[:2] == (8, 10)


def test_denoise_reduces_error_without_leaking_across_range_edge():
    rng = np.random.default_rng(0)
    h, w = 40, 40
    truth = np.zeros((h, w, 3), np.float32)
    truth[:, :20] = (0.2, 0.3, 0.4)
    truth[:, 20:] = (0.8, 0.6, 0.5)
    distance = np.where(np.arange(w)[None, :] < 20, 2.0, 5.0) * np.ones((h, 1))
    noisy = truth + rng.normal(0, 0.08, truth.shape).astype(np.float32)
    noisy[3, 4] = np.nan
    distance[10, 30] = np.nan  # a pixel with no surface
    out = denoise(noisy, distance)
    assert np.isfinite(out).all()
    rmse_in = np.sqrt(np.nanmean((noisy - truth) ** 2))
    rmse_out = np.sqrt(np.mean((out - truth) ** 2))
    assert rmse_out < 0.5 * rmse_in
    # Columns next to the range edge keep their side's value (no leak).
    for col in (19, 20):
        np.testing.assert_allclose(out[:, col].mean(axis=0), truth[0, col], atol=0.03)
    # A texture guide keeps texture edges that lie on one surface.
    tex = truth.copy()
    same_range = np.full((h, w), 3.0)
    out_tex = denoise(noisy, same_range, guide_image=tex)
    np.testing.assert_allclose(out_tex[:, 19].mean(axis=0), truth[0, 19], atol=0.03)


@pytest.mark.parametrize("variant", _variants())
def test_right_view_disocclusion_shows_the_source_right_image_not_water(variant):
    """With the source's right image, the right view's disocclusion (beside the box) and its border beyond
    the left view are a surface at the background continued, textured from that image; the valid mask
    keeps its meaning (those pixels stay invalid) and the left view is unchanged where it sees the box.
    (LLVM: the surface pass's own camera rays tell the patch's samples apart; scalar: a second AOV pass.)"""
    select_variant(variant)
    cal, d, _ = _stepped_scene()
    h, w = d.shape
    left = np.full((h, w, 3), 0.5, np.float32)
    right = np.full((h, w, 3), 0.5, np.float32)
    right[..., 0] = 0.9  # the right image's own texture: red, so its pixels are told apart
    kw = dict(spp=16, aov_spp=16, denoise=False)
    bare = render_pair(left, d, cal, optics(), **kw)
    out = render_pair(left, d, cal, optics(), right_linear=right, **kw)
    rows = slice(18, 33)
    assert np.isnan(bare.right_range[rows, 34:36]).all()  # without it: water through the disocclusion
    assert (out.right_coverage[rows, 33:37] >= 0.99).all() and (out.right_coverage[rows, 55:63] >= 0.99).all()
    # at the background continued (the farther neighbour's depth, 1 % behind): the wall's, not the box's
    ys = np.arange(h, dtype=np.float64)[rows]
    z_wall = cal.fx * cal.baseline / (6.0 + 0.05 * 46 + 0.03 * ys)
    np.testing.assert_allclose(out.right_range[rows, 35], 1.01 * z_wall * ray_norm(h, w, cal)[rows, 35], rtol=0.03)
    # its light is the right image's (red), seen through the same water as the wall beside it
    patch, wall = out.right_linear[rows, 34:37].mean((0, 1)), out.right_linear[rows, 44:47].mean((0, 1))
    np.testing.assert_allclose(patch[0] / wall[0], 0.9 / 0.5, rtol=0.1)
    np.testing.assert_allclose(patch[1:] / wall[1:], 1.0, rtol=0.1)
    np.testing.assert_array_equal(out.right_valid, bare.right_valid)  # never counted as seen by both views
    np.testing.assert_allclose(out.left_linear[20:30, 28:42].mean((0, 1)), bare.left_linear[20:30, 28:42].mean((0, 1)),
                               rtol=0.02)
    rec = out.settings["right_patch"]
    assert rec["faces"] > 0 and rec["disoccluded_pixels"] > 0 and bare.settings["right_patch"] is None


@pytest.mark.parametrize("variant, words", [("cuda_ad_rgb", "needs a CUDA GPU"), ("nope_rgb", "not in this build")])
def test_a_forced_variant_this_machine_cannot_run_is_refused_before_anything_is_written(tmp_path, variant, words):
    import os
    import subprocess
    import sys

    drjit = pytest.importorskip("drjit")
    if variant.startswith("cuda") and drjit.has_backend(drjit.JitBackend.CUDA):
        pytest.skip("this machine has a CUDA GPU: the CUDA variant is usable")
    out = tmp_path / "ds"
    r = subprocess.run([sys.executable, "-m", "aquastereo.cli", "generate", "--out", str(out), "--num", "1",
                        "--source", "procedural:32x48", "--water", "IB", "--spp", "2", "--no-progress"],
                       capture_output=True, text=True, env=dict(os.environ, AQUASTEREO_MITSUBA_VARIANT=variant))
    assert r.returncode == 2 and words in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not out.exists()
