"""Surfaces lit by their orientation: normals from disparity, the in-water irradiance by normal, and a
witness from plain Mitsuba dicts (an irradiance meter in a medium under a sea surface and the sun)."""

import math
import warnings

import numpy as np
import pytest

from aquastereo.geometry import surface_normals
from aquastereo.media import WaterCondition, resolve_optics
from aquastereo.media.light import in_water_light
from aquastereo.media.light.orientation import UP, irradiance, orientation_factor
from aquastereo.sample import Calibration

CAL = Calibration(fx=100.0, fy=100.0, cx=31.5, cy=23.5, baseline=0.1)


def light(water="II", **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return in_water_light(WaterCondition(water_type=water, depth_m=5.0, g=0.9, sun_zenith_deg=30.0, **kw))


def test_normals_of_planes_and_at_a_depth_edge():
    h, w = 48, 64
    wall = surface_normals(np.full((h, w), 2.0, np.float32), CAL)
    np.testing.assert_allclose(wall[5:-5, 5:-5], np.broadcast_to([0, 0, -1], (h - 10, w - 10, 3)), atol=1e-6)
    v = np.arange(h)[:, None] + np.zeros((1, w))
    floor_z = np.where(v > CAL.cy + 2, CAL.fy * 1.0 / (v - CAL.cy), np.nan)     # y = 1 m below the camera
    floor = surface_normals((CAL.fx * CAL.baseline / floor_z).astype(np.float32), CAL)
    np.testing.assert_allclose(floor[36:-3, 5:-5], np.broadcast_to([0, -1, 0], floor[36:-3, 5:-5].shape), atol=1e-4)
    u = np.arange(w)[None, :] + np.zeros((h, 1))
    slant_z = 3.0 / (1 - 0.5 * (u - CAL.cx) / CAL.fx)                           # the plane z = 3 + x / 2
    slant = surface_normals((CAL.fx * CAL.baseline / slant_z).astype(np.float32), CAL)
    np.testing.assert_allclose(slant[24, 10:-10], np.broadcast_to(np.array([0.5, 0, -1]) / math.sqrt(1.25), (w - 20, 3)),
                               atol=1e-4)
    box = np.full((h, w), 2.0, np.float32)
    box[10:30, 20:40] = 6.0                                                      # a box before a wall
    n = surface_normals(box, CAL)
    ray = np.array([(19 - CAL.cx) / CAL.fx, (20 - CAL.cy) / CAL.fy, 1.0])
    np.testing.assert_allclose(n[20, 19], -ray / np.linalg.norm(ray), atol=1e-6)   # the edge faces the camera


def test_a_plate_facing_up_gets_the_walks_downwelling_light():
    for water in ("II", "3C"):
        L = light(water)
        np.testing.assert_allclose(orientation_factor(L, UP), 1.0, rtol=1e-12)
        np.testing.assert_allclose(irradiance(L, UP), L.ed_ratio, rtol=0.015)


def test_without_scattering_only_the_beam_lights_a_surface():
    L = light("II", turbidity=0.0)
    s = L.sun_direction
    normals = np.array([[0, 0, -1.0], [1.0, 0, 0], [0, 0.6, -0.8], [0, -0.6, -0.8], [0, 1.0, 0]])
    want = np.maximum(0.0, -(normals @ s)) / s[1]
    np.testing.assert_allclose(orientation_factor(L, normals), np.repeat(want[:, None], 3, axis=1), atol=1e-12)


def test_both_renderers_light_a_camera_facing_wall_by_the_factor():
    from aquastereo.render.analytic import render_pair_analytic

    L = light("II")
    optics = resolve_optics(WaterCondition(water_type="II", depth_m=5.0, g=0.9, sun_zenith_deg=30.0))
    d = np.full((24, 32), 5.0, np.float32)
    tex = np.full((24, 32, 3), 0.5, np.float32)
    cal = Calibration(fx=50.0, fy=50.0, cx=15.5, cy=11.5, baseline=0.1)
    parts = {sh: render_pair_analytic(tex, tex, d, cal, optics, light=L, shading=sh, margin=0.5).direct
             for sh in ("flat", "orientation")}
    ratio = parts["orientation"][:, 6:-6, 8:-8] / parts["flat"][:, 6:-6, 8:-8]
    np.testing.assert_allclose(ratio, np.broadcast_to(orientation_factor(L, np.array([0, 0, -1.0])), ratio.shape),
                               rtol=1e-5)


def _meter(mi, optics, normal, spp, seed):
    """Irradiance on a 1 cm plate of ``normal`` (world: y up) 5 m under a sea surface lit by the sun
    at 30 deg in water, from plain dicts: volpath, a homogeneous HG medium of the optics' c, albedo, g."""
    c = [float(v) for v in optics.c]
    top = max(c)
    t = math.radians(30.0)
    n = np.asarray(normal, dtype=float)
    p = np.array([0.0, -5.0, 0.0])
    look = mi.ScalarTransform4f().look_at(origin=p.tolist(), target=(p + n).tolist(),
                                          up=[0, 0, 1] if abs(n[2]) < 0.9 else [0, 1, 0])
    scene = {
        "type": "scene", "integrator": {"type": "volpath", "max_depth": -1, "rr_depth": 100},
        "water": {"type": "homogeneous", "sigma_t": {"type": "rgb", "value": [v / top for v in c]}, "scale": top,
                  "albedo": {"type": "rgb", "value": [float(v) for v in optics.albedo]},
                  "phase": {"type": "hg", "g": float(optics.g)}},
        "sea": {"type": "rectangle", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "water"},
                "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 0], target=[0, 1, 0], up=[0, 0, 1])
                @ mi.ScalarTransform4f().scale([1e4, 1e4, 1])},
        "sun": {"type": "directional", "direction": [0.0, -math.cos(t), math.sin(t)],
                "irradiance": {"type": "rgb", "value": [1, 1, 1]}},
        "plate": {"type": "rectangle", "to_world": look @ mi.ScalarTransform4f().scale([0.005, 0.005, 1]),
                  "interior": {"type": "ref", "id": "water"}, "exterior": {"type": "ref", "id": "water"},
                  "sensor": {"type": "irradiancemeter", "medium": {"type": "ref", "id": "water"},
                             "film": {"type": "hdrfilm", "width": 1, "height": 1, "rfilter": {"type": "box"},
                                      "pixel_format": "rgb"},
                             "sampler": {"type": "independent", "sample_count": spp, "seed": seed}}},
    }
    return np.array(mi.render(mi.load_dict(scene), spp=spp)).reshape(-1)[:3]


def test_a_wall_and_a_floor_agree_with_a_path_traced_irradiance_meter():
    """A camera-facing wall's light over a floor's (the sun behind the camera), against an irradiance
    meter path traced in the same water. Measured: II 1.01 / 1.00 / 1.00, 3C 0.92 / 0.94 / 0.93 of the
    witness (in 3C the light model's diffuse field is less peaked towards the sun than the path-traced
    one); a wall turned sideways, II 0.88-0.94, 3C 1.06-1.10."""
    mi = pytest.importorskip("mitsuba")
    from aquastereo.render.variant import select_variant

    select_variant()
    for water, tol in (("II", 0.05), ("3C", 0.10)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            optics = resolve_optics(WaterCondition(water_type=water, depth_m=5.0, g=0.9, sun_zenith_deg=30.0))
        witness = _meter(mi, optics, [0, 0, -1], 2**16, 1) / _meter(mi, optics, [0, 1, 0], 2**16, 2)
        model = orientation_factor(light(water), np.array([0, 0, -1.0]))
        np.testing.assert_allclose(model, witness, rtol=tol)
