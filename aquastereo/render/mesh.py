"""Depth to mesh: lift the left disparity through the calibration and
triangulate the pixel grid.

One vertex per pixel with a finite, positive ``d + doffs``, placed at the
pixel centre's ray in the LEFT camera frame (x right, y down, z forward,
metres): ``z = fx b / (d + doffs)``, ``x = (u - cx) z / fx``,
``y = (v - cy) z / fy``. Each 2 x 2 block of pixels gives two triangles,
split along the diagonal whose two depths are closer (so a corner of an
object is not bridged). A triangle is cut (left out) when

- its depths differ by more than ``ratio`` (``max z / min z``): a depth
  discontinuity, which would otherwise become a rubber sheet between a
  foreground object and the background; or
- it is seen at a grazing angle: the angle between its normal and the left
  camera's ray to its centroid exceeds ``grazing_deg`` (such faces are
  stretched over many depth samples and are usually discontinuities that the
  ratio test missed).

With ``skirt=True`` each cut face is put back behind the gap it leaves,
with its nearer vertices pushed along their own rays to the depth of its
farthest vertex (and textured from it): the background continued under the
foreground's edge, as the analytic renderer's filled ranges have it. From
the left camera the skirt fills exactly the gaps (a rendered pixel at an
edge then sees the foreground or the background, never open water through
a crack: with the crack, the Middlebury Motorcycle at 185 x 125 px showed
open water in 12 % of its pixels' area, and the surface light scattered
towards the camera was 5 % short). From the right camera the skirt is a strip
one left pixel wide at the background's depth: the rest of a disocclusion
holds nothing the left camera saw; :func:`right_view_patch` puts the source
right image's surface there. (A back layer,
the background continued behind the foreground out to 10 degrees off its
edges, was tried and left out: in Jerlov II it raised the surface light
reaching the camera by 1.5 % but darkened the path-traced veil by 7 % in
green, away from the light model, whose veil assumes a closed surface at the
range seen.)

Faces are wound so that their normals point towards the camera (Mitsuba's
area emitters emit on the front side only). UVs map each vertex to its own
pixel centre in the left image, in trimesh's (OpenGL) convention:
``u = (x + 0.5) / W``, ``v = 1 - (y + 0.5) / H``.
"""

from __future__ import annotations

import numpy as np
import trimesh

from ..errors import InputError
from ..geometry import disparity_to_points
from ..media.light.veil import SCENE_HORIZON
from ..sample import Calibration


def disparity_to_mesh(
    disparity: np.ndarray,
    calib: Calibration,
    ratio: float = 1.1,
    grazing_deg: float = 85.0,
    skirt: bool = False,
) -> trimesh.Trimesh:
    """A triangle mesh of the surface seen by the left camera.

    Args:
        disparity: H x W left disparity (pixels), NaN or inf unknown.
        calib: the pair's calibration.
        ratio: cut triangles whose ``max z / min z`` exceeds this (> 1).
        grazing_deg: cut triangles seen at more than this angle from their
            normal (degrees, in (0, 90]).
        skirt: put the cut faces back, pushed to their farthest depth (see the module docstring).

    Returns:
        ``trimesh.Trimesh`` (not processed: vertices are never merged or
        reordered) with one vertex per valid pixel in row-major order,
        ``mesh.visual.uv`` (N x 2, see the module docstring) and
        ``mesh.metadata["pixel_yx"]`` (N x 2 int, each vertex's pixel) and
        ``mesh.metadata["image_size"]`` ((H, W)). With ``skirt`` the pushed copies of vertices follow
        (their pixel is the vertex's own) and ``mesh.metadata["skirt_faces"]`` counts the faces put back.
    """
    if not ratio > 1.0:
        raise InputError(f"mesh cut ratio must be > 1, got {ratio}")
    if not 0.0 < grazing_deg <= 90.0:
        raise InputError(f"grazing angle must be in (0, 90] degrees, got {grazing_deg}")
    points, valid = disparity_to_points(disparity, calib)
    h, w = valid.shape
    index = np.full((h, w), -1, dtype=np.int64)
    n = int(valid.sum())
    if n == 0:
        raise InputError("disparity has no valid pixel to build a mesh from")
    index[valid] = np.arange(n)
    vertices = points[valid]
    ys, xs = np.nonzero(valid)
    uv = np.stack([(xs + 0.5) / w, 1.0 - (ys + 0.5) / h], axis=1)

    faces = _grid_faces(index, points[..., 2])
    keep = _kept(faces, vertices, ratio, grazing_deg)
    pixel_yx = np.stack([ys, xs], axis=1)
    n_skirt = 0
    if skirt and not keep.all():
        vertices, uv, pixel_yx, back = _skirt(faces[~keep], vertices, uv, pixel_yx)
        n_skirt = len(back)
        faces = np.concatenate([faces[keep], back])
    else:
        faces = faces[keep]
    mesh = trimesh.Trimesh(
        vertices=vertices,
        faces=faces,
        visual=trimesh.visual.TextureVisuals(uv=uv),
        process=False,
        validate=False,
    )
    mesh.metadata["pixel_yx"] = pixel_yx
    mesh.metadata["image_size"] = (h, w)
    if skirt:
        mesh.metadata["skirt_faces"] = n_skirt
    return mesh


def _grid_faces(index: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Two triangles per 2 x 2 pixel block whose vertices exist, normals towards the camera."""
    a, b = index[:-1, :-1], index[:-1, 1:]  # (y, x), (y, x+1)
    c, d = index[1:, :-1], index[1:, 1:]  # (y+1, x), (y+1, x+1)
    za, zb, zc, zd = z[:-1, :-1], z[:-1, 1:], z[1:, :-1], z[1:, 1:]
    with np.errstate(invalid="ignore"):
        # Split along a-d when those two are closer in depth than b-c.
        split_ad = np.abs(np.log(za / zd)) < np.abs(np.log(zb / zc))
    split_ad = np.where(np.isfinite(za) & np.isfinite(zd) & ~(np.isfinite(zb) & np.isfinite(zc)), True, split_ad)
    split_ad = np.where(np.isfinite(zb) & np.isfinite(zc) & ~(np.isfinite(za) & np.isfinite(zd)), False, split_ad)
    # Winding (a, c, b) has normal -z in a frame with x right, y down: towards the camera.
    tris = [
        np.stack([a, c, d], -1)[split_ad],
        np.stack([a, d, b], -1)[split_ad],
        np.stack([a, c, b], -1)[~split_ad],
        np.stack([b, c, d], -1)[~split_ad],
    ]
    faces = np.concatenate(tris, axis=0)
    return faces[(faces >= 0).all(axis=1)]


def _kept(faces: np.ndarray, vertices: np.ndarray, ratio: float, grazing_deg: float) -> np.ndarray:
    """Which faces pass the depth-ratio and grazing-angle tests (bool per face)."""
    if faces.size == 0:
        return np.zeros(0, dtype=bool)
    tri = vertices[faces]  # F x 3 x 3
    z = tri[..., 2]
    keep = z.max(axis=1) <= ratio * z.min(axis=1)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ray = tri.mean(axis=1)
    cos = np.abs((normal * ray).sum(axis=1)) / (
        np.linalg.norm(normal, axis=1) * np.linalg.norm(ray, axis=1) + 1e-300
    )
    keep &= cos >= np.cos(np.deg2rad(grazing_deg))
    return keep


def _skirt(cut: np.ndarray, vertices: np.ndarray, uv: np.ndarray, pixel_yx: np.ndarray):
    """The cut faces put back behind their gaps: (vertices, uv, pixel_yx with the pushed copies, faces).

    Each cut face's vertices nearer than its farthest vertex get copies of
    their own at that depth on their own rays (the camera is at the origin,
    so the point scales with z; the picture of the face, hence its winding,
    is unchanged), with that farthest vertex's texture coordinates. Copies
    are not shared between faces: a face is put back flat at its own far
    depth, never stretched towards a deeper neighbour's (seen from the right
    camera, a stretched face would smear across the disocclusion). The
    farthest vertex itself is kept, so each face still joins the background.
    """
    z = vertices[:, 2]
    fz = z[cut]  # (F, 3)
    far_depth = fz.max(axis=1)
    far_vertex = cut[np.arange(len(cut)), fz.argmax(axis=1)]
    pushed = fz < far_depth[:, None] * (1.0 - 1e-9)  # (F, 3)
    face, corner = np.nonzero(pushed)
    v = cut[face, corner]
    faces = cut.copy()
    faces[face, corner] = len(vertices) + np.arange(len(v))
    vertices = np.concatenate([vertices, vertices[v] * (far_depth[face] / z[v])[:, None]])
    return (vertices, np.concatenate([uv, uv[far_vertex[face]]]), np.concatenate([pixel_yx, pixel_yx[v]]), faces)


#: Segments of the left surface wider than this many right pixels also get the patch behind them.
PATCH_SPAN = 1.5
#: The patch lies this factor farther along the right camera's rays than the depth it continues, so
#: that where it meets the left mesh (the pixels around a disocclusion) the left mesh is in front.
PATCH_BEHIND = 1.01


def right_view_patch(disparity: np.ndarray, calib: Calibration, ratio: float = 1.1,
                     grazing_deg: float = 85.0) -> trimesh.Trimesh | None:
    """What the right camera sees that the left does not, as a mesh textured from the source RIGHT image.

    The right view's disocclusions (and its border beyond the left view) hold nothing of the left
    mesh: rendered from it alone they open onto water, although the source's right image shows a
    surface there. This patch puts that surface back: one vertex per right pixel of the
    disocclusions and the pixels around them, on the right camera's ray at the depth the analytic
    renderer gives them (the right disparity rasterised from the left, its holes filled from the
    farther neighbour along the row: the background continued), in the LEFT camera frame (the
    right camera sits at ``x = baseline``). Faces that reach a pixel the left mesh covers pass the
    left mesh's cut tests; faces wholly inside a disocclusion are kept. Seen from the left camera
    the patch lies behind the foreground that hides it.

    Returns None when the right view has no disocclusion. ``mesh.visual.uv`` maps each vertex to
    its own pixel centre in the right image; ``mesh.metadata["patch_pixels"]`` counts the
    disoccluded right pixels.
    """
    from ..geometry import fill_disparity_holes, right_view_disparity

    d_left = fill_disparity_holes(disparity)
    d_right, _ = right_view_disparity(d_left, max_ratio=ratio, doffs=calib.doffs)
    if np.isfinite(d_right).all():
        return None
    filled = fill_disparity_holes(d_right)
    # Where the patch goes: the disocclusions, and the steep surfaces (segments over PATCH_SPAN right
    # pixels), which the left mesh may leave open from the right camera. The patch lies at the
    # background's depth, so where the left mesh does cover a pixel it hides the patch.
    steep, _ = right_view_disparity(d_left, max_ratio=ratio, max_span=PATCH_SPAN, doffs=calib.doffs)
    hole = ~np.isfinite(steep)
    h, w = hole.shape
    from scipy.ndimage import binary_dilation, minimum_filter

    # The holes and one pixel around them, so the patch meets the left mesh without a crack.
    near = binary_dilation(hole, structure=np.ones((3, 3), bool))
    # Each patch pixel at the farthest depth around it: the pixels around a disocclusion on the
    # foreground's side go back to the background, behind the foreground's edge, so the patch reaches
    # under that edge without a crack (and is hidden where the foreground covers it).

    farthest = minimum_filter(filled.astype(np.float64), size=3, mode="nearest")
    with np.errstate(divide="ignore", invalid="ignore"):  # PATCH_BEHIND: never in front of the left mesh
        z = PATCH_BEHIND * calib.fx * calib.baseline / (farthest + calib.doffs)
    use = near & np.isfinite(z) & (z > 0)
    if not use.any():
        return None
    ys, xs = np.nonzero(use)
    zz = z[ys, xs]
    cx_right = calib.cx + calib.doffs
    vertices = np.stack([(xs - cx_right) * zz / calib.fx + calib.baseline, (ys - calib.cy) * zz / calib.fy, zz], 1)
    index = np.full((h, w), -1, dtype=np.int64)
    index[use] = np.arange(len(ys))
    faces = _grid_faces(index, np.where(use, z, np.nan))
    if len(faces):
        # Faces wholly inside a disocclusion are the background continued (its fill may step between
        # rows) and stay; a face reaching a pixel the left mesh covers passes the left mesh's cuts.
        inside = hole[ys, xs][faces].all(axis=1)
        faces = faces[inside | _kept(faces, vertices - [calib.baseline, 0.0, 0.0], ratio, grazing_deg)]
    if len(faces) == 0:
        return None
    uv = np.stack([(xs + 0.5) / w, 1.0 - (ys + 0.5) / h], axis=1)
    patch = trimesh.Trimesh(vertices=vertices, faces=faces, visual=trimesh.visual.TextureVisuals(uv=uv),
                            process=False, validate=False)
    patch.metadata["patch_pixels"] = int(hole.sum())
    return patch


def with_right_patch(mesh: trimesh.Trimesh, patch: trimesh.Trimesh) -> trimesh.Trimesh:
    """The left mesh and the right-view patch as one mesh over a two-image texture atlas: the left
    image in the atlas's left half, the right image in its right half (``u`` halved, the patch's
    shifted by one half). The metadata of the left mesh is kept, with the patch's face count."""
    uv_left = np.asarray(mesh.visual.uv, dtype=np.float64).copy()
    uv_patch = np.asarray(patch.visual.uv, dtype=np.float64).copy()
    uv_left[:, 0] *= 0.5
    uv_patch[:, 0] = 0.5 + 0.5 * uv_patch[:, 0]
    n = len(mesh.vertices)
    both = trimesh.Trimesh(
        vertices=np.concatenate([mesh.vertices, patch.vertices]),
        faces=np.concatenate([mesh.faces, np.asarray(patch.faces) + n]),
        visual=trimesh.visual.TextureVisuals(uv=np.concatenate([uv_left, uv_patch])),
        process=False, validate=False)
    both.metadata.update(mesh.metadata)
    both.metadata["left_faces"] = int(len(mesh.faces))
    both.metadata["right_patch_faces"] = int(len(patch.faces))
    both.metadata["right_patch_pixels"] = int(patch.metadata.get("patch_pixels", 0))
    return both


def without_right_patch(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The left mesh of :func:`with_right_patch`'s result (its faces come first), same vertices and UVs."""
    n = mesh.metadata.get("left_faces")
    if n is None:
        return mesh
    out = trimesh.Trimesh(vertices=mesh.vertices, faces=np.asarray(mesh.faces)[:n],
                          visual=trimesh.visual.TextureVisuals(uv=np.asarray(mesh.visual.uv)),
                          process=False, validate=False)
    out.metadata.update({k: v for k, v in mesh.metadata.items() if not k.startswith(("left_faces", "right_patch"))})
    return out


#: The scene past the frame sits this factor behind the border it continues, so that the right-view
#: patch (:data:`PATCH_BEHIND` behind the background continued) still shows where both are.
MARGIN_BEHIND = 1.03
#: How far the strip goes past each border, in shares of that side: the scene to the horizon, as the
#: analytic renderer's outer-ring mean and the light model's veil (its scene's extent) have it.
MARGIN_HORIZON = SCENE_HORIZON


def with_margin(mesh: trimesh.Trimesh, disparity: np.ndarray, calib: Calibration, margin: float,
                above_y: float | None = None) -> trimesh.Trimesh:
    """The left mesh with the scene carried on past the picture: a strip outwards from each border.

    With ``margin > 0`` each border pixel is continued outwards at its own depth,
    :data:`MARGIN_BEHIND` behind, to :data:`MARGIN_HORIZON` of that side past the border (along the
    rows or columns of pixels past it), and the corners by the corner pixel: the border carried
    outwards, as the analytic renderer's spread replicates its border blocks by ``margin`` and goes
    on past them with their outer ring's mean (so here ``margin`` only turns the strip on: the
    strip repeats the border all the way). Every vertex of the strip takes the
    texture of the border pixel it continues (its uv), so the strip needs no texture of its own and
    is lit and emits as that pixel does. Seen from the left camera it lies outside the picture (but
    for the border pixels' outer half); it sends the water its light, as the world around the
    frame would. ``above_y``: the strip past the top ends where it meets this y (the sea surface of a
    path-traced veil), as the wall it continues would.

    The strip's faces follow the left mesh's (before any right-view patch) and face the camera;
    ``mesh.metadata["margin_faces"]`` counts them and ``mesh.metadata["margin"]`` is the share.
    """
    if not margin >= 0.0:
        raise InputError(f"margin must be >= 0 (a share of each side), got {margin:g}")
    h, w = disparity.shape
    on = int(round(margin * w)) > 0 or int(round(margin * h)) > 0
    mx, my = (MARGIN_HORIZON * w, MARGIN_HORIZON * h) if on else (0, 0)
    mesh.metadata["margin"] = float(margin)
    if not on:
        mesh.metadata["margin_faces"] = 0
        return mesh
    points, valid = disparity_to_points(disparity, calib)
    z = np.where(valid, points[..., 2], np.nan) * MARGIN_BEHIND

    def lift(xs, ys, depth):  # pixel coordinates (past the picture too) at depths, in the left camera frame
        return np.stack([(xs - calib.cx) * depth / calib.fx, (ys - calib.cy) * depth / calib.fy, depth], axis=-1)

    verts, uvs, pixels, quads = [], [], [], []
    count = 0

    def below(py, depth):  # a row past the top held where it meets the plane y = above_y (the sea surface)
        if above_y is None:
            return py
        with np.errstate(invalid="ignore"):
            return np.maximum(py, calib.cy + above_y * calib.fy / depth)

    def strip(px, py, out_x, out_y):
        """Quads from the border pixels (px, py) (in order along the border) to the points past it."""
        nonlocal count
        depth = z[py, px]
        inner = lift(px.astype(float), py.astype(float), depth)
        outer = lift(px + out_x, below(py + out_y, depth), depth)
        uv = np.stack([(px + 0.5) / w, 1.0 - (py + 0.5) / h], axis=1)
        n = len(px)
        verts.extend([inner, outer])
        uvs.extend([uv, uv])
        pixels.extend([np.stack([py, px], axis=1)] * 2)
        i = np.arange(n - 1)
        ok = np.isfinite(depth[:-1]) & np.isfinite(depth[1:])
        quads.append(np.stack([count + i, count + i + 1, count + n + i + 1, count + n + i], axis=1)[ok])
        count += 2 * n

    xs, ys = np.arange(w), np.arange(h)
    if my:
        strip(xs, np.zeros(w, int), 0.0, -my)
        strip(xs, np.full(w, h - 1), 0.0, my)
    if mx:
        strip(np.zeros(h, int), ys, -mx, 0.0)
        strip(np.full(h, w - 1), ys, mx, 0.0)
    if mx and my:  # the corners: one quad each, at the corner pixel's depth
        for cx_, cy_, sx, sy in ((0, 0, -1, -1), (w - 1, 0, 1, -1), (0, h - 1, -1, 1), (w - 1, h - 1, 1, 1)):
            depth = z[cy_, cx_]
            if not np.isfinite(depth):
                continue
            px = np.array([cx_, cx_ + sx * mx, cx_ + sx * mx, cx_], float)
            py = below(np.array([cy_, cy_, cy_ + sy * my, cy_ + sy * my], float), np.full(4, depth))
            verts.append(lift(px, py, np.full(4, depth)))
            uvs.append(np.tile([(cx_ + 0.5) / w, 1.0 - (cy_ + 0.5) / h], (4, 1)))
            pixels.append(np.tile([cy_, cx_], (4, 1)))
            quads.append(np.array([[count, count + 1, count + 2, count + 3]]))
            count += 4
    v = np.concatenate(verts)
    q = np.concatenate(quads)
    tris = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    # Towards the camera: the normal against the ray to the face's centre (Mitsuba's emitters are one-sided).
    a, b, c = v[tris[:, 0]], v[tris[:, 1]], v[tris[:, 2]]
    away = np.einsum("ij,ij->i", np.cross(b - a, c - a), (a + b + c) / 3.0) > 0
    tris[away] = tris[away][:, ::-1]
    area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    tris = tris[area > 0]
    n0 = len(mesh.vertices)
    out = trimesh.Trimesh(vertices=np.concatenate([mesh.vertices, v]),
                          faces=np.concatenate([mesh.faces, tris + n0]),
                          visual=trimesh.visual.TextureVisuals(uv=np.concatenate([mesh.visual.uv, np.concatenate(uvs)])),
                          process=False, validate=False)
    out.metadata.update(mesh.metadata)
    if "pixel_yx" in mesh.metadata:  # each strip vertex's pixel: the border pixel it continues
        out.metadata["pixel_yx"] = np.concatenate([mesh.metadata["pixel_yx"], *pixels])
    out.metadata["margin_faces"] = int(len(tris))
    return out
