"""Depth to mesh: vertices at pixel centres, cuts at depth steps and grazing faces."""

import numpy as np
import pytest

from aquastereo.errors import InputError
from aquastereo.render.mesh import disparity_to_mesh
from aquastereo.sample import Calibration

CAL = Calibration(fx=50.0, fy=50.0, cx=11.3, cy=7.6, baseline=0.2)


def test_vertex_count_is_finite_pixels():
    d = np.full((12, 16), 5.0, np.float32)
    d[2, 3] = np.nan
    d[5, 7:10] = np.inf
    d[8, 1] = -1.0  # behind the camera: no vertex
    mesh = disparity_to_mesh(d, CAL)
    assert len(mesh.vertices) == np.isfinite(d).sum() - 1
    yx = {tuple(p) for p in np.asarray(mesh.metadata["pixel_yx"]).tolist()}
    assert (8, 1) not in yx and (2, 3) not in yx and (5, 8) not in yx  # behind the camera, NaN, inf: no vertex
    assert (8, 2) in yx and len(yx) == len(mesh.vertices)


def test_flat_plane_exact_depth_and_pixel_centres():
    h, w = 10, 14
    d = np.full((h, w), 4.0, np.float32)
    mesh = disparity_to_mesh(d, CAL)
    z_true = CAL.fx * CAL.baseline / 4.0
    v = np.asarray(mesh.vertices)
    np.testing.assert_allclose(v[:, 2], z_true, rtol=1e-12)
    ys, xs = np.mgrid[0:h, 0:w]
    # Each vertex projects back to its own pixel centre.
    np.testing.assert_allclose(CAL.fx * v[:, 0] / v[:, 2] + CAL.cx, xs.ravel(), atol=1e-9)
    np.testing.assert_allclose(CAL.fy * v[:, 1] / v[:, 2] + CAL.cy, ys.ravel(), atol=1e-9)
    assert len(mesh.faces) == 2 * (h - 1) * (w - 1)
    # Normals face the camera (-z), so one-sided emitters shine at it.
    assert (mesh.face_normals[:, 2] < -0.999).all()
    uv = np.asarray(mesh.visual.uv)
    np.testing.assert_allclose(uv[:, 0], (xs.ravel() + 0.5) / w)
    np.testing.assert_allclose(uv[:, 1], 1.0 - (ys.ravel() + 0.5) / h)


def test_depth_step_is_cut():
    d = np.full((12, 16), 4.0, np.float32)
    d[3:9, 5:11] = 8.0  # a box twice as near
    mesh = disparity_to_mesh(d, CAL)
    z = np.asarray(mesh.vertices)[:, 2][mesh.faces]
    # No triangle spans the step: each has one depth only.
    assert np.allclose(z.max(axis=1), z.min(axis=1))
    # Both the box and the background are still meshed.
    assert np.isclose(z, CAL.fx * CAL.baseline / 8.0).all(axis=1).sum() == 2 * 5 * 5
    assert len(mesh.faces) > 2 * 5 * 5 + 100


def _projected(mesh, faces):
    """The faces' vertices projected into the left image, (F, 3, 2) as (x, y)."""
    v = np.asarray(mesh.vertices)[faces]
    return np.stack([CAL.fx * v[..., 0] / v[..., 2] + CAL.cx, CAL.fy * v[..., 1] / v[..., 2] + CAL.cy], axis=-1)


def test_skirt_fills_the_cuts_at_the_background_depth():
    h, w = 12, 16
    d = np.full((h, w), 4.0, np.float32)
    d[3:9, 5:11] = 8.0  # a box twice as near
    z_far = CAL.fx * CAL.baseline / 4.0
    cut = disparity_to_mesh(d, CAL)
    mesh = disparity_to_mesh(d, CAL, skirt=True)
    n_cut = 2 * (h - 1) * (w - 1) - len(cut.faces)
    assert n_cut > 0 and mesh.metadata["skirt_faces"] == n_cut
    assert len(mesh.faces) == 2 * (h - 1) * (w - 1)  # every cell of the pixel grid is covered again
    back = np.asarray(mesh.faces)[len(cut.faces):]
    # the faces put back lie at the background's depth and project where the cut ones did
    np.testing.assert_allclose(np.asarray(mesh.vertices)[back][..., 2], z_far, rtol=1e-12)
    cut_faces = set(map(tuple, np.sort(np.asarray(cut.faces), axis=1).tolist()))
    all_faces = disparity_to_mesh(d, CAL, ratio=1e9, grazing_deg=90.0)
    removed = np.array([f for f in np.asarray(all_faces.faces) if tuple(sorted(f)) not in cut_faces])
    np.testing.assert_allclose(np.sort(_projected(mesh, back).reshape(-1, 6), axis=0),
                               np.sort(_projected(all_faces, removed).reshape(-1, 6), axis=0), atol=1e-9)
    assert (mesh.face_normals[:, 2] < -0.999).all()  # still facing the camera
    # textured from the background: the pushed copies carry a far pixel's coordinates
    uv = np.asarray(mesh.visual.uv)[back].reshape(-1, 2)
    cols = np.round(uv[:, 0] * w - 0.5).astype(int)
    rows = np.round((1.0 - uv[:, 1]) * h - 0.5).astype(int)
    assert (d[rows, cols] == 4.0).all()
    assert len(mesh.metadata["pixel_yx"]) == len(mesh.vertices)


def test_skirt_faces_lie_flat_at_their_own_far_depth():
    """Where a near box meets two background depths, each face put back lies flat (fronto-parallel) at the
    depth of its own farthest vertex: none is stretched towards a deeper neighbour's depth."""
    h, w = 12, 18
    d = np.full((h, w), 4.0, np.float32)
    d[:, 9:] = 2.0  # the background steps back halfway across
    d[3:9, 6:12] = 8.0  # a near box over the step
    cut = disparity_to_mesh(d, CAL)
    mesh = disparity_to_mesh(d, CAL, skirt=True)
    original = disparity_to_mesh(d, CAL, ratio=1e9, grazing_deg=90.0)
    kept = set(map(tuple, np.sort(np.asarray(cut.faces), axis=1).tolist()))
    removed = np.array([f for f in np.asarray(original.faces) if tuple(sorted(f)) not in kept])
    back = np.asarray(mesh.faces)[len(cut.faces):]
    z_back = np.asarray(mesh.vertices)[back][..., 2]  # (F, 3)
    np.testing.assert_allclose(z_back, z_back[:, :1].repeat(3, axis=1), rtol=1e-12)  # flat
    want = np.sort(np.asarray(original.vertices)[removed][..., 2].max(axis=1))
    np.testing.assert_allclose(np.sort(z_back[:, 0]), want, rtol=1e-12)  # at each face's own far depth
    assert len(np.unique(np.round(z_back[:, 0], 9))) > 1  # both background depths occur


def test_grazing_faces_are_cut():
    h, w = 8, 40
    # A plane almost along the rays: disparity rising fast across the image.
    d = np.tile((0.3 + 0.4 * np.arange(w, dtype=np.float32))[None, :], (h, 1))
    kept_all = disparity_to_mesh(d, CAL, ratio=1e6, grazing_deg=90.0)
    cut = disparity_to_mesh(d, CAL, ratio=1e6, grazing_deg=85.0)
    assert len(cut.faces) < len(kept_all.faces)
    tri = np.asarray(cut.vertices)[cut.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ray = tri.mean(axis=1)
    cos = np.abs((n * ray).sum(1)) / np.linalg.norm(n, axis=1) / np.linalg.norm(ray, axis=1)
    assert (np.degrees(np.arccos(cos)) <= 85.0 + 1e-6).all()
    tri_all = np.asarray(kept_all.vertices)[kept_all.faces]
    n_all = np.cross(tri_all[:, 1] - tri_all[:, 0], tri_all[:, 2] - tri_all[:, 0])
    ray_all = tri_all.mean(axis=1)
    cos_all = np.abs((n_all * ray_all).sum(1)) / np.linalg.norm(n_all, axis=1) / np.linalg.norm(ray_all, axis=1)
    assert (np.degrees(np.arccos(cos_all)) > 85.0).sum() == len(kept_all.faces) - len(cut.faces)


def test_doffs_is_honoured():
    cal = Calibration(fx=50.0, fy=50.0, cx=8.0, cy=6.0, baseline=0.2, doffs=2.0)
    mesh = disparity_to_mesh(np.full((4, 4), 3.0, np.float32), cal)
    np.testing.assert_allclose(np.asarray(mesh.vertices)[:, 2], 50.0 * 0.2 / 5.0)


def test_bad_input():
    with pytest.raises(InputError):
        disparity_to_mesh(np.full((4, 4), np.nan, np.float32), CAL)
    with pytest.raises(InputError):
        disparity_to_mesh(np.ones((4, 4), np.float32), CAL, ratio=0.5)


def test_the_margin_strip_continues_each_border_behind_it_and_outside_the_picture():
    """The strip past the frame: every vertex on a border pixel's row or column, MARGIN_BEHIND behind that
    pixel's depth, textured by it, outside the picture (but for the border pixels' own centres), and
    every face towards the camera; margin 0 adds nothing."""
    from aquastereo.render.mesh import MARGIN_BEHIND, MARGIN_HORIZON, with_margin

    h, w = 6, 8
    cal = Calibration(fx=10.0, fy=10.0, cx=3.5, cy=2.5, baseline=0.1)
    disp = np.linspace(0.5, 1.0, w, dtype=np.float32)[None, :].repeat(h, axis=0)  # depth varies along rows
    mesh = disparity_to_mesh(disp, cal)
    n0, f0 = len(mesh.vertices), len(mesh.faces)
    assert with_margin(disparity_to_mesh(disp, cal), disp, cal, 0.0).metadata["margin_faces"] == 0
    out = with_margin(mesh, disp, cal, 0.25)
    assert out.metadata["margin_faces"] == len(out.faces) - f0 > 0
    v = np.asarray(out.vertices[n0:])
    uv = np.asarray(out.visual.uv[n0:])
    px = uv[:, 0] * w - 0.5  # the border pixel each vertex continues
    py = (1.0 - uv[:, 1]) * h - 0.5
    assert np.all(np.isin(np.round(px), [0, w - 1]) | np.isin(np.round(py), [0, h - 1]))
    z_border = cal.fx * cal.baseline / disp[np.round(py).astype(int), np.round(px).astype(int)]
    np.testing.assert_allclose(v[:, 2], MARGIN_BEHIND * z_border, rtol=1e-6)
    x_img, y_img = v[:, 0] / v[:, 2] * cal.fx + cal.cx, v[:, 1] / v[:, 2] * cal.fy + cal.cy
    e = 1e-6
    inside = (x_img > e) & (x_img < w - 1 - e) & (y_img > e) & (y_img < h - 1 - e)
    assert not inside.any()
    assert x_img.max() == pytest.approx(w - 1 + MARGIN_HORIZON * w) and y_img.min() == pytest.approx(-MARGIN_HORIZON * h)
    tri = np.asarray(out.vertices)[np.asarray(out.faces[f0:])]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(np.einsum("ij,ij->i", normal, tri.mean(axis=1)) < 0)
