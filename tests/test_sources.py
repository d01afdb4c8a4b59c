"""Source pairs: the embedded Motorcycle, procedural scenes with exact disparity, folders, resizing."""

import os

import numpy as np
import pytest

from aquastereo.errors import InputError
from aquastereo.geometry import disparity_to_depth, lr_consistency
from aquastereo.io import write_calib, write_kitti_disparity, write_pfm, write_png
from aquastereo.sample import Calibration
from aquastereo.sources import open_source, resize_sample
from aquastereo.sources.procedural import ProceduralScene


def test_motorcycle_calibration_puts_the_scene_a_few_metres_away():
    s = open_source("middlebury-motorcycle").get(0)
    assert s.left.shape == (500, 741, 3) and s.calibration.doffs == pytest.approx(31.086)
    z = disparity_to_depth(s.disparity, s.calibration)
    # Middlebury 2014's Motorcycle was shot at roughly 2-6 m
    assert 1.5 < np.nanpercentile(z, 5) < np.nanpercentile(z, 95) < 7.0
    # the real pair agrees with its ground truth: most pixels warp to within 0.1
    assert lr_consistency(s.left, s.right, s.disparity).break_px < 5.0


def test_procedural_disparity_is_exact_on_the_back_wall():
    src = open_source("procedural:120x160", seed=3)
    s = src.get(5)
    scene = ProceduralScene(np.random.default_rng([3, 5, 0x5EED]))
    cal = s.calibration
    # every left pixel's ray, intersected by hand with the wall plane, where the wall is what it sees
    v, u = np.mgrid[0:120, 0:160].astype(float)
    dirs = np.stack([(u - cal.cx) / cal.fx, (v - cal.cy) / cal.fy, np.ones_like(u)], -1)
    t = (scene.wall.point @ scene.wall.normal) / (dirs @ scene.wall.normal)
    d_wall = cal.fx * cal.baseline / t  # dirs have unit z, so t is z
    on_wall = np.isclose(s.disparity, d_wall, rtol=1e-6)
    assert on_wall.mean() > 0.1  # the wall is visible somewhere
    assert np.all(s.disparity[~on_wall] > d_wall[~on_wall] - 1e-4)  # everything else is in front of it
    # the right view, cast from its own camera, agrees with the left through the disparity
    # (up to texture aliasing: nothing is anti-aliased)
    assert lr_consistency(s.left, s.right, s.disparity).break_px < 1.0


def test_procedural_is_seeded_and_unbounded():
    a, b = open_source("procedural:32x48", seed=1), open_source("procedural:32x48", seed=1)
    assert np.array_equal(a.get(7).left, b.get(7).left)
    assert not np.array_equal(a.get(7).left, a.get(8).left)
    assert not np.array_equal(a.get(7).left, open_source("procedural:32x48", seed=2).get(7).left)
    assert a.size is None


# --- the procedural source against the plain per-ray algorithm ---------------------------------
#
# The source skips work that cannot change a result and runs the rest vectorised (and, with Dr.Jit's
# LLVM backend, as kernels). These are the algorithm it replaced, written out plainly: every ray
# against every object, the terrain marched on the whole grid and bisected, the texture corner by
# corner. A seed must give the same bytes through both.

def _ref_value_noise(p, seed):
    cell = np.floor(p).astype(np.int64)
    f = p - cell
    f = f * f * (3.0 - 2.0 * f)

    def h(ix, iy, iz):
        n = (ix * 73856093) ^ (iy * 19349663) ^ (iz * 83492791) ^ (seed * 2654435761)
        n = (n ^ (n >> 13)) * 1274126177
        return ((n ^ (n >> 16)) & 0xFFFF) / 65535.0

    x, y, z = cell[:, 0], cell[:, 1], cell[:, 2]
    out = 0.0
    for dx in (0, 1):
        wx = f[:, 0] if dx else 1 - f[:, 0]
        for dy in (0, 1):
            wy = f[:, 1] if dy else 1 - f[:, 1]
            for dz in (0, 1):
                wz = f[:, 2] if dz else 1 - f[:, 2]
                out = out + wx * wy * wz * h(x + dx, y + dy, z + dz)
    return out


def _ref_texture(points, palette, freq, seed, stripes):
    n = np.zeros(len(points))
    amp, total = 1.0, 0.0
    for octave in range(4):
        n += amp * _ref_value_noise(points * freq * 2**octave, seed + octave)
        total += amp
        amp *= 0.5
    n /= total
    if stripes:
        n = 0.5 * n + 0.5 * (0.5 + 0.5 * np.sin(points[:, 0] * freq * 1.5 + points[:, 2] * freq * 0.7))
    t = np.clip((n - 0.2) / 0.6, 0, 1)[:, None]
    lo, mid, hi = palette
    return np.clip(np.where(t < 0.5, lo + (mid - lo) * (t * 2), mid + (hi - mid) * (t * 2 - 1)), 0.01, 0.95)


def _ref_plane_t(pl, origin, dirs):
    denom = dirs @ pl.normal
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((pl.point - origin) @ pl.normal) / denom
    p = origin + dirs * t[:, None] - pl.point
    inside = (np.abs(p @ pl.u_axis) <= pl.half_u) & (np.abs(p @ pl.v_axis) <= pl.half_v)
    return np.where(inside & np.isfinite(t), t, np.inf)


def _ref_box_t(box, origin, dirs):
    c, s = np.cos(box.yaw), np.sin(box.yaw)
    rot = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
    o = rot @ (origin - box.center)
    d = dirs @ rot.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-box.half - o) / d, (box.half - o) / d
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    return np.where((tmax >= tmin) & (tmax > 0), np.where(tmin > 0, tmin, np.inf), np.inf)


def _ref_cast(scene, origin, dirs):
    best_t, best_id = np.full(len(dirs), np.inf), np.full(len(dirs), -1)

    def take(t, obj):
        nonlocal best_t, best_id
        better = (t > 1e-6) & (t < best_t)
        best_t, best_id = np.where(better, t, best_t), np.where(better, obj, best_id)

    take(_ref_plane_t(scene.wall, origin, dirs), 1)
    for i, box in enumerate(scene.boxes):
        take(_ref_box_t(box, origin, dirs), 2 + i)
    for i, plate in enumerate(scene.plates):
        take(_ref_plane_t(plate, origin, dirs), 2 + len(scene.boxes) + i)
    found = np.full(len(dirs), np.inf)
    active = np.flatnonzero(dirs[:, 1] > 1e-3)
    prev_t = prev_s = None
    rays, los, his = [], [], []
    for t in np.geomspace(0.3, 60.0, 64):
        if prev_t is not None:
            keep = prev_t < best_t[active]
            active, prev_s = active[keep], prev_s[keep]
        p = origin + dirs[active] * t
        s = p[:, 1] - scene._terrain_height(p[:, 0], p[:, 2])
        if prev_s is not None:
            hit = (prev_s < 0) & (s >= 0)
            rays.append(active[hit])
            los.append(np.full(hit.sum(), prev_t))
            his.append(np.full(hit.sum(), t))
            active, s = active[~hit], s[~hit]
        prev_s, prev_t = s, t
    rays, lo, hi = np.concatenate(rays), np.concatenate(los), np.concatenate(his)
    for _ in range(24):
        mid = 0.5 * (lo + hi)
        pm = origin + dirs[rays] * mid[:, None]
        below = pm[:, 1] - scene._terrain_height(pm[:, 0], pm[:, 2]) >= 0
        hi, lo = np.where(below, mid, hi), np.where(below, lo, mid)
    found[rays] = hi
    take(found, 0)
    return best_t, best_id


def _ref_pair(height, width, seed, index):
    """(left, right, disparity) of the procedural source's pair, by the plain algorithm (each linear value
    turned to the 8-bit code nearest its sRGB encoding, through colour-science in float64)."""
    import colour

    scene = ProceduralScene(np.random.default_rng([seed, index, 0x5EED]))
    cal = open_source(f"procedural:{height}x{width}", seed=seed).calibration(index)  # the pair's own baseline
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    dirs = np.stack([(u - cal.cx) / cal.fx, (v - cal.cy) / cal.fy, np.ones_like(u)], -1).reshape(-1, 3)
    views = []
    for ox in (0.0, cal.baseline):
        origin = np.array([ox, 0.0, 0.0])
        t, ids = _ref_cast(scene, origin, dirs)
        pts = origin + dirs * np.where(np.isfinite(t), t, 0.0)[:, None]
        rgb = np.zeros((len(dirs), 3))
        for obj in np.unique(ids[ids >= 0]):
            m = ids == obj
            rgb[m] = _ref_texture(pts[m], scene.palettes[obj], scene.freqs[obj], scene.tex_seed + 7 * obj,
                                  bool(scene.stripes[obj]))
        srgb = np.asarray(colour.cctf_encoding(np.clip(rgb.astype(np.float32), 0.0, 1.0), function="sRGB"))
        codes = np.floor(srgb * 255 + 0.5).astype(np.uint8)
        views.append((codes.reshape(height, width, 3).astype(np.float32) / np.float32(255), t.reshape(height, width)))
    (left, z), (right, _) = views
    disparity = np.where(np.isfinite(z), cal.fx * cal.baseline / z, np.nan).astype(np.float32)
    return left, right, disparity


@pytest.mark.parametrize("kernels", [False, True])
def test_procedural_pairs_are_those_of_the_plain_algorithm(monkeypatch, kernels):
    """The same bytes as the plain per-ray algorithm, through numpy alone and through the Dr.Jit kernels."""
    from aquastereo.sources import procedural

    size = (120, 176)  # 21120 rays: above the kernels' threshold
    assert size[0] * size[1] >= procedural.KERNEL_MIN_RAYS
    monkeypatch.setattr(procedural, "USE_KERNELS", kernels)
    if kernels and procedural._Kernels.get(size[0] * size[1]) is None:
        pytest.skip("Dr.Jit's LLVM backend is not available")
    for seed, index in ((0, 0), (3, 5), (11, 2)):
        s = open_source(f"procedural:{size[0]}x{size[1]}", seed=seed).get(index)
        left, right, disparity = _ref_pair(*size, seed, index)
        assert np.array_equal(s.left, left) and np.array_equal(s.right, right)
        assert np.array_equal(s.disparity, disparity, equal_nan=True)
    small = open_source("procedural:40x56", seed=2).get(1)  # below the threshold: numpy either way
    assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip((small.left, small.right, small.disparity),
                                                                    _ref_pair(40, 56, 2, 1)))


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_a_forked_child_makes_the_same_pairs_without_the_parents_kernels():
    """A child forked from a process that ran the Dr.Jit kernels cannot use the parent's threads:
    it takes the numpy path, with the same bytes."""
    from aquastereo.sources import procedural

    s = open_source("procedural:120x176", seed=1).get(3)
    pid = os.fork()
    if pid == 0:  # the child: exit 0 when its pair is the parent's and it had no kernels
        code = 1
        try:
            c = open_source("procedural:120x176", seed=1).get(3)
            same = all(np.array_equal(a, b, equal_nan=True)
                       for a, b in zip((s.left, s.right, s.disparity), (c.left, c.right, c.disparity)))
            code = 0 if same and procedural._Kernels.get(10**6) is None else 1
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0


def test_procedural_cast_without_a_raster_and_the_march_grid_count():
    from aquastereo.sources.procedural import _MARCH_T, _count_below

    src = open_source("procedural:60x80", seed=4)
    dirs = src._rays()
    raster = (dirs[:80, 0], dirs[::80, 1])
    scene = ProceduralScene(np.random.default_rng([4, 0, 0x5EED]))
    for origin in (np.zeros(3), np.array([0.12, 0.0, 0.0])):
        a, b = scene.cast(origin, dirs, raster), scene.cast(origin, dirs)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    values = np.concatenate([_MARCH_T, np.nextafter(_MARCH_T, 0), np.nextafter(_MARCH_T, np.inf),
                             np.random.default_rng(0).uniform(0.0, 80.0, 1000), [0.0, 1e-7, np.inf]])
    assert np.array_equal(_count_below(_MARCH_T, values), np.searchsorted(_MARCH_T, values))


def test_folder_split_layout_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    cal = Calibration(fx=80.0, fy=80.0, cx=20.0, cy=15.0, baseline=0.1, doffs=1.5)
    for sub in ("left", "right", "disparity"):
        (tmp_path / sub).mkdir()
    imgs = {}
    for stem, enc in (("a", "pfm"), ("b", "png")):
        left = np.round(rng.random((30, 40, 3)) * 255) / 255
        d = np.round(rng.uniform(1, 20, (30, 40)) * 256) / 256
        write_png(tmp_path / "left" / f"{stem}.png", left)
        write_png(tmp_path / "right" / f"{stem}.png", left)
        if enc == "pfm":
            write_pfm(tmp_path / "disparity" / f"{stem}.pfm", d)
        else:
            write_kitti_disparity(tmp_path / "disparity" / f"{stem}.png", d)
        imgs[stem] = (left, d)
    write_calib(tmp_path / "calib.txt", cal, ndisp=32)
    src = open_source(f"folder:{tmp_path}")
    assert src.size == 2
    for i, stem in enumerate(("a", "b")):
        s = src.get(i)
        assert s.id == stem and np.allclose(s.left, imgs[stem][0]) and np.allclose(s.disparity, imgs[stem][1])
        assert s.calibration.to_dict() == pytest.approx(cal.to_dict()) and s.meta["ndisp"] == 32


@pytest.mark.parametrize("calib, says", [({"fx": 80, "fy": 80, "cx": 20, "cy": 15, "baseline": "ten"},
                                           "calibration baseline must be a number, got 'ten'"),
                                          ({"fx": 80, "fy": 80, "cx": 20, "cy": 15}, "incomplete calibration: no baseline")])
def test_a_bad_calibration_json_names_its_file_and_field(tmp_path, calib, says):
    """One line naming the file and the field, exit 2, nothing written (issue 27, T3)."""
    import json

    from clirun import run_in_process

    for sub in ("left", "right", "disparity"):
        (tmp_path / sub).mkdir()
    write_png(tmp_path / "left" / "a.png", np.full((24, 32, 3), 0.5))
    write_png(tmp_path / "right" / "a.png", np.full((24, 32, 3), 0.5))
    write_pfm(tmp_path / "disparity" / "a.pfm", np.full((24, 32), 4.0, np.float32))
    (tmp_path / "calibration.json").write_text(json.dumps(calib))
    out = tmp_path / "out"
    r = run_in_process("generate", "--out", str(out), "--source", f"folder:{tmp_path}", "--renderer", "analytic",
                       "--num", "1")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    line = r.stderr.strip().splitlines()
    assert len(line) == 1 and "calibration.json" in line[0] and says in line[0]
    assert not out.exists()


def test_folder_missing_partner_file(tmp_path):
    for sub in ("left", "right", "disparity"):
        (tmp_path / sub).mkdir()
    write_png(tmp_path / "left" / "x.png", np.zeros((4, 4, 3)))
    with pytest.raises(InputError, match="'x' has no right, disparity, calibration"):
        open_source(f"folder:{tmp_path}")


def test_resize_scales_disparity_and_calibration():
    s = open_source("procedural:64x96", seed=0).get(0)
    h = resize_sample(s, 0.5)
    assert h.left.shape == (32, 48, 3)
    assert h.calibration.fx == pytest.approx(s.calibration.fx / 2)
    assert np.allclose(h.disparity, s.disparity[1::2, 1::2] / 2)  # nearest pixel centre, halved
    # depth is unchanged by resizing
    assert np.allclose(disparity_to_depth(h.disparity, h.calibration), disparity_to_depth(s.disparity[1::2, 1::2], s.calibration), rtol=1e-5)


# --- pseudo ground truth -----------------------------------------------------------------------

def test_lr_check_on_a_hand_made_case():
    from aquastereo.sources.pseudo import lr_check

    d_left = np.array([[0.0, 1.0, 2.0, 2.0, 5.0]])
    d_right = np.array([[0.0, 1.0, 2.0, 0.5, 9.0]])
    # x=0: lands on 0 (0 vs 0 ok); x=1: lands on 0 (1 vs 0 ok at 1 px); x=2: on 0 (2 vs 0 no);
    # x=3: on 1 (2 vs 1 ok); x=4: lands at -1, outside the right image
    assert lr_check(d_left, d_right, 1.0).tolist() == [[True, True, False, True, False]]
    assert lr_check(d_left, d_right, 0.5).tolist() == [[True, False, False, False, False]]


def _motorcycle_folder(root, with_disparity=False):
    from aquastereo.sources.motorcycle import load_motorcycle

    s = load_motorcycle()
    for sub in ("left", "right") + (("disparity",) if with_disparity else ()):
        (root / sub).mkdir(parents=True)
    write_png(root / "left" / "moto.png", s.left)
    write_png(root / "right" / "moto.png", s.right)
    write_calib(root / "calib.txt", s.calibration, ndisp=int(s.meta["ndisp"]) + 1, width=s.width, height=s.height)
    return s


def test_pseudo_ground_truth_on_the_real_motorcycle_pair(tmp_path):
    """SGBM labels the real pair; the labels kept by the left-right check agree with Middlebury's truth."""
    from aquastereo.generate import make_labeler

    truth = _motorcycle_folder(tmp_path / "pairs")
    with pytest.raises(InputError, match="no disparity.*--pseudo-gt"):
        open_source(f"folder:{tmp_path / 'pairs'}")
    src = open_source(f"folder:{tmp_path / 'pairs'}", labeler=make_labeler("sgbm"))
    s = src.get(0)
    info = s.meta["pseudo_gt"]
    assert info["method"] == "sgbm" and 0.05 < info["masked_share"] < 0.6
    kept = np.isfinite(s.disparity) & np.isfinite(truth.disparity)
    err = np.abs(s.disparity[kept] - truth.disparity[kept])
    assert kept.mean() > 0.3 and np.median(err) < 1.0 and (err > 3).mean() < 0.1
