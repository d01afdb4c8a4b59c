"""Render a stereo pair through the water with Mitsuba (volumetric path tracing).

Geometry
    The left disparity is lifted to one mesh (:func:`~aquastereo.render.mesh.disparity_to_mesh`)
    in the left camera frame (x right, y down, z forward, metres), which is
    also Mitsuba's world frame here. Two rectified pinhole cameras see it: the
    left at the origin, the right at ``(baseline, 0, 0)``, both looking along
    +z, with the calibration's ``fx, cx, cy`` (``perspective`` sensor, ``fov``
    from ``fx``, ``principal_point_offset_x/y`` for an off-centre principal
    point). The pair is consistent by construction. Mitsuba's ``look_at``
    puts the camera's local +x at image left; building ``to_world`` with
    ``up = -y`` turns it into our x right, y down, and nothing outside this
    module sees that flip. ``fx`` and ``fy`` must agree (square pixels).

    ``doffs`` is honoured as in Middlebury's rig: the right camera's principal
    point is ``cx + doffs``. The mesh is lifted with ``z = fx b / (d + doffs)``,
    so the rendered pair's disparity is the input disparity itself
    (:attr:`PairRender.disparity`), and the clean and underwater pairs of a
    sample share one ground truth.

Water
    The cameras sit inside a ``homogeneous`` medium: ``sigma_t`` = the beam
    attenuation ``c`` per band, ``albedo = b / c``, Henyey-Greenstein phase
    with the condition's ``g``. A large horizontal ``rectangle`` with a
    ``null`` BSDF is the sea surface, ``interior`` = the water (its normal
    points up, -y), ``depth_m`` above the cameras; the water is unbounded
    sideways and below. The cameras look horizontally.

Lighting (how the clean image's light is treated)
    The clean image's scene-linear values are taken as the surface's radiance
    under terrestrial daylight: its shading and shadows are baked in and are
    not re-lit. Under water:

    - ``"sun"`` in ``lights``: the surface *emits* ``J = clean * sun_at_depth``
      (times its orientation's share, ``shading="orientation"``) per band (an ``area`` emitter with a ``bitmap`` texture on the mesh, UVs
      at the left image's pixel centres), and its BSDF is black so the sun is
      not counted twice: the "surface" pass, the direct signal with its
      forward scattering. In vectorised variants (LLVM, CUDA) that pass runs
      :mod:`.surface_light`'s estimator (the unscattered light added exactly,
      scattering by forced collisions, no next-event estimation towards the
      half-million-triangle emitter): the same expectation as ``volpath``, about
      5x faster and less noisy; ``scalar_rgb`` keeps ``volpath``
      (``surface_estimator`` is recorded). The veil (sunlight scattered by the water) comes
      from the shared light model, :mod:`aquastereo.media.light`, one way or
      the other (``veil``):

      * ``"table"`` (the default): computed per pixel from the view ray's
        direction and range (exact single scattering plus the tabulated
        multiple scattering), noise-free, at no render cost;
      * ``"volumetric"``: path traced, the witness the table is checked
        against (``benchmarks/physics_agreement.py``): a ``directional`` sun
        at in-water zenith ``sun_zenith_deg`` (travelling down, +y, tilted
        towards +z, i.e. from behind the cameras) enters through the water
        surface at its true height, ``depth_m`` above the cameras, with the
        light model's beam irradiance, so that the downwelling irradiance at
        the camera is ``pi * sun_at_depth``, the light J assumes.

      A scene that rises above the sea surface is refused there; with the
      table veil it is rendered as if all under water (the height it
      reaches above the surface is recorded, ``scene_above_surface_m``).
    - ``"spot"`` in ``lights``: two ``spot`` lights on the rig, 0.25 m beside
      each camera, looking forward (cutoff 45 deg), each of intensity
      ``pi * spot_power`` (a white Lambertian surface 1 m in front of one,
      facing it, would have radiance ``spot_power`` in clear water). They
      light a ``diffuse`` BSDF whose reflectance is the clean linear image
      clamped to ``<= 0.95``.
    - ``"sun+spot"``: the two are rendered as separate passes and summed
      (light transport is linear in the emitters). This keeps the sun out of
      the diffuse BSDF (its share is already in the emission) while the spots
      still reflect off it.

    A spot inside the medium makes fireflies even at high spp; the
    edge-aware :func:`~aquastereo.render.denoise.denoise` helps.

Range and validity
    A separate pass renders the mesh alone with the ``aov`` integrator
    (``depth``, ``shape_index``, ``uv``) and a box pixel filter: range
    along each ray (Mitsuba's ``depth`` counts from the near-clip point, so
    ``near_clip * ray_norm`` is added back), the fraction of the pixel that
    sees the mesh, and the texture coordinate (the right view's texture
    guide for the denoiser). Right-view pixels are valid where at least half
    the pixel sees the mesh and the disparity measured from their own range
    agrees (within 1 px) with the left disparity at the pixel they map to:
    disoccluded pixels see through the cuts of the mesh (nothing, or a
    surface further back) and fail.

Timing the bare renders (benchmarks)
    ``scenes = build_view_scenes(mesh, texture, calib, H, W, optics, "left", ...)``
    gives dicts ``{"surface": ..., "spot": ..., "aov": ...}`` (the passes
    the lights need, plus ``"aov"``); time
    ``mi.render(mi.load_dict(scenes[k]), spp=spp)`` for each radiance pass
    (the radiance is their sum) and for ``"aov"`` with ``aov_spp``.
    Call :func:`~aquastereo.render.variant.select_variant` first (the dicts
    hold a ``mi.Mesh`` built for the current variant). The surface pass is
    rendered by :func:`render_surface_pass` (its own estimator in vectorised
    variants), the others by ``mi.render``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import trimesh

from ..errors import InputError
from ..geometry import disparity_to_points, ray_directions, ray_norm
from ..media.light import SPOT_BEAM_DEG, SPOT_CUTOFF_DEG, InWaterLight, blocker_range, light_for, spot_positions
from ..media.optics import WaterOptics
from ..sample import Calibration
from ..progress import report
from .choices import SHADINGS, VEILS
from .denoise import denoise_pass
from .mesh import disparity_to_mesh, right_view_patch, with_margin, with_right_patch, without_right_patch
from .surface_light import SurfaceLight, render_surface_light, vectorised_variant
from .variant import select_variant

LIGHTS = ("sun", "sun+spot", "spot")

#: Camera near clip (m); Mitsuba's depth AOV counts from it, corrected below.
NEAR_CLIP = 1e-3
#: The sea surface is never put closer to the cameras than this (m).
MIN_SURFACE_DEPTH_M = 1e-3
#: Half-size of the water-surface rectangle (m).
SURFACE_HALF_SIZE = 1.0e3
#: Largest diffuse reflectance given to the mesh under spot lights.
MAX_REFLECTANCE = 0.95
#: Right-view disparity must agree with the left's within this (px) to be valid.
VALID_TOLERANCE_PX = 1.0


@dataclass
class PairRender:
    """A rendered stereo pair and what it was rendered from.

    Attributes:
        left_linear, right_linear: H x W x 3 float32 scene-linear radiance.
        left_range, right_range: H x W float32 range along each ray (m), NaN
            where the pixel sees no surface.
        right_valid: H x W bool, right-view pixels that see the mesh where
            the left view saw it (not disoccluded).
        disparity: H x W float32 left disparity of the rendered pair
            (``fx b / z - doffs``: the input's), NaN where the mesh has no vertex.
        right_disparity: H x W float32 disparity measured from the right
            view's own range (``fx b / z - doffs`` at right pixels), NaN where none.
        left_coverage, right_coverage: H x W float32 fraction of each pixel
            that sees the mesh.
        timings: seconds per stage ("mesh", "scene_build", "render_left",
            "render_right", "aov", "denoise", "total").
        variant: the Mitsuba variant used.
        settings: the render settings to record (spp, lights, seeds, sun
            irradiance, surface height, mesh size ...).
    """

    left_linear: np.ndarray
    right_linear: np.ndarray
    left_range: np.ndarray
    right_range: np.ndarray
    right_valid: np.ndarray
    disparity: np.ndarray
    right_disparity: np.ndarray
    left_coverage: np.ndarray
    right_coverage: np.ndarray
    timings: dict[str, float] = field(default_factory=dict)
    variant: str = ""
    settings: dict[str, Any] = field(default_factory=dict)
    left_unscattered: np.ndarray | None = None
    right_unscattered: np.ndarray | None = None


# ----------------------------------------------------------------------------- scene parts


def view_calibration(calib: Calibration, view: str) -> Calibration:
    """One camera's own intrinsics: the right camera's principal point is at ``cx + doffs``."""
    shift = calib.doffs if view == "right" else 0.0
    return Calibration(fx=calib.fx, fy=calib.fy, cx=calib.cx + shift, cy=calib.cy, baseline=calib.baseline, doffs=0.0)


def _check_square_pixels(calib: Calibration) -> None:
    if abs(calib.fx - calib.fy) > 1e-3 * calib.fx:
        raise InputError(
            f"the Mitsuba renderer needs square pixels (fx == fy), got fx={calib.fx} fy={calib.fy}"
        )


def sensor_dict(
    calib: Calibration, height: int, width: int, view: str, spp: int, seed: int,
    medium_id: str | None = "water",
) -> dict[str, Any]:
    """A ``perspective`` sensor for one view of the rectified rig (box pixel filter)."""
    import mitsuba as mi

    _check_square_pixels(calib)
    if view not in ("left", "right"):
        raise InputError(f"view must be 'left' or 'right', got {view!r}")
    x0 = 0.0 if view == "left" else float(calib.baseline)
    cx = view_calibration(calib, view).cx
    origin = [x0, 0.0, 0.0]
    sensor = {
        "type": "perspective",
        "fov": math.degrees(2.0 * math.atan(width / (2.0 * calib.fx))),
        "fov_axis": "x",
        # Offsets are fractions of the film; pixel centre cx lies at (cx + 0.5) / W.
        "principal_point_offset_x": 0.5 - (cx + 0.5) / width,
        "principal_point_offset_y": 0.5 - (calib.cy + 0.5) / height,
        "near_clip": NEAR_CLIP,
        "far_clip": 1.0e5,
        # up = -y: Mitsuba's local +x (image left) becomes world -x, so world +x is image right.
        "to_world": mi.ScalarTransform4f().look_at(origin=origin, target=[x0, 0.0, 1.0], up=[0.0, -1.0, 0.0]),
        "film": {
            "type": "hdrfilm",
            "width": int(width),
            "height": int(height),
            "rfilter": {"type": "box"},
            "pixel_format": "rgb",
            "component_format": "float32",
        },
        "sampler": {"type": "independent", "sample_count": int(spp), "seed": int(seed) % 2**32},
    }
    if medium_id is not None:
        sensor["medium"] = {"type": "ref", "id": medium_id}
    return sensor


def _albedo(optics: WaterOptics) -> list[float]:
    """The single-scattering albedo per band as the renderers use it (clipped to [0, 1])."""
    return [float(min(max(v, 0.0), 1.0)) for v in optics.albedo]


def medium_dict(optics: WaterOptics) -> dict[str, Any]:
    """The water as a ``homogeneous`` medium (sigma_t = c, albedo = b / c, HG phase).

    RGB values in Mitsuba's RGB variants must lie in [0, 1], so sigma_t is
    given normalised to its largest band with that band's value as ``scale``.
    """
    c_max = max(float(v) for v in optics.c)
    scale = c_max if c_max > 0 else 1.0
    return {
        "type": "homogeneous",
        "sigma_t": {"type": "rgb", "value": [float(v) / scale for v in optics.c]},
        "albedo": {"type": "rgb", "value": _albedo(optics)},
        "phase": {"type": "hg", "g": float(optics.g)},
        "scale": scale,
    }


def surface_dict(surface_y: float) -> dict[str, Any]:
    """The water surface: a large ``null``-BSDF rectangle at ``y = surface_y``, water below."""
    import mitsuba as mi

    to_world = mi.ScalarTransform4f().look_at(
        origin=[0.0, surface_y, 0.0], target=[0.0, surface_y - 1.0, 0.0], up=[0.0, 0.0, 1.0]
    ) @ mi.ScalarTransform4f().scale([SURFACE_HALF_SIZE, SURFACE_HALF_SIZE, 1.0])
    return {
        "type": "rectangle",
        "to_world": to_world,  # local +z (the normal) -> world -y: up
        "bsdf": {"type": "null"},
        "interior": {"type": "ref", "id": "water"},
    }


def spot_dicts(calib: Calibration, spot_power: float) -> dict[str, dict[str, Any]]:
    """Two forward-looking ``spot`` lights beside the cameras."""
    import mitsuba as mi

    out = {}
    for name, (x, _, _) in zip(("spot_left", "spot_right"), spot_positions(calib.baseline)):
        out[name] = {
            "type": "spot",
            "to_world": mi.ScalarTransform4f().look_at(origin=[float(x), 0.0, 0.0], target=[float(x), 0.0, 1.0],
                                                       up=[0.0, -1.0, 0.0]),
            "intensity": {"type": "rgb", "value": [math.pi * float(spot_power)] * 3},
            "cutoff_angle": SPOT_CUTOFF_DEG,
            "beam_width": SPOT_BEAM_DEG,
        }
    return out


def _bitmap_texture(image: np.ndarray) -> dict[str, Any]:
    import mitsuba as mi

    return {
        "type": "bitmap",
        "data": mi.TensorXf(np.array(image, dtype=np.float32, order="C", copy=True)),
        "raw": True,  # scene-linear already: no sRGB decoding
        "filter_type": "bilinear",
        "wrap_mode": "clamp",
    }


def mitsuba_mesh(
    mesh: trimesh.Trimesh, name: str, bsdf: dict[str, Any], emitter: dict[str, Any] | None = None,
):
    """A ``mi.Mesh`` filled from the trimesh (positions, faces, UVs), with its BSDF and emitter."""
    import mitsuba as mi

    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    if emitter is not None:
        props["emitter"] = mi.load_dict(emitter)
    vertices = np.asarray(mesh.vertices, dtype=np.float32)
    faces = np.asarray(mesh.faces, dtype=np.uint32)
    if len(faces) == 0:
        raise InputError("the mesh has no triangles left after cutting discontinuities")
    uv = np.asarray(mesh.visual.uv, dtype=np.float32).copy()
    uv[:, 1] = 1.0 - uv[:, 1]  # trimesh's v points up; Mitsuba's bitmap has v = 0 at the top row
    m = mi.Mesh(name, len(vertices), len(faces), has_vertex_normals=False, has_vertex_texcoords=True, props=props)
    params = mi.traverse(m)
    params["vertex_positions"] = np.ravel(vertices)
    params["faces"] = np.ravel(faces)
    params["vertex_texcoords"] = np.ravel(uv)
    params.update()
    return m


def surface_y(mesh: trimesh.Trimesh, depth_m: float) -> float:
    """y of the sea surface, ``depth_m`` above the cameras (y down); refuses a scene that rises above it."""
    top = float(np.min(mesh.vertices[:, 1])) if len(mesh.vertices) else 0.0
    y = -max(float(depth_m), MIN_SURFACE_DEPTH_M)
    if top < y:
        raise InputError(
            f"--veil volumetric: the scene rises {-top:.2f} m above the cameras but the sea surface is only "
            f"{depth_m:g} m above them: give --depth-m of at least {-top + 0.05:.2f}, or use the table veil"
        )
    return y


def build_view_scenes(
    mesh: trimesh.Trimesh,
    texture: np.ndarray,
    calib: Calibration,
    height: int,
    width: int,
    optics: WaterOptics,
    view: str,
    lights: str = "sun",
    sun_zenith_deg: float = 30.0,
    spot_power: float = 1.0,
    spp: int = 16,
    seed: int = 0,
    max_depth: int = 16,
    aov_spp: int = 16,
    depth_m: float = 5.0,
    veil: str = "table",
    light: InWaterLight | None = None,
    sun_shading: np.ndarray | None = None,
) -> dict[str, dict[str, Any]]:
    """Plain scene dicts for one view: the radiance passes ``lights`` and ``veil`` need, and ``"aov"``.

    Args:
        mesh: from :func:`disparity_to_mesh` (left camera frame).
        texture: H x W x 3 scene-linear clean LEFT image (the mesh's UVs map into it), or H x 2W x 3,
            the left and right images side by side, for a mesh with the right-view patch.
        calib: intrinsics, baseline and ``doffs`` (the right principal point is ``cx + doffs``).
        height, width: image size.
        optics: the resolved water optics.
        view: "left" or "right".
        lights: "sun", "sun+spot" or "spot".
        sun_zenith_deg: in-water sun zenith (degrees, < 90).
        spot_power: scale of the spot lights.
        spp: samples per pixel of the radiance passes; ``aov_spp`` of the AOV pass.
        seed: sampler seed (each view and pass derives its own from it).
        max_depth: volpath's longest path (-1: unbounded).
        depth_m: the cameras' depth below the sea surface (m).
        veil: "table" (no veil pass: the light model gives it) or "volumetric" (path traced).
        light: the light model (:func:`aquastereo.media.light.light_for`); made from
            ``optics``, ``depth_m`` and ``sun_zenith_deg`` when omitted.
        sun_shading: per texel of ``texture`` (same shape), each surface's share of the sun's light at
            depth by its orientation (:func:`aquastereo.media.light.orientation.shading`); None: 1.

    Returns:
        ``{"surface": dict, "veil": dict, "spot": dict, "aov": dict}`` restricted
        to the passes needed ("surface" for the sun, "veil" for the sun with
        ``veil="volumetric"``, "spot" for the rig's lights); render each with
        ``mi.render(mi.load_dict(d))``; the view's radiance is the sum of the
        radiance passes (plus the table veil), the "aov" image holds range
        (1 channel), coverage (1) and uv (2).
    """
    if lights not in LIGHTS:
        raise InputError(f"lights must be one of {', '.join(LIGHTS)}, got {lights!r}")
    if veil not in VEILS:
        raise InputError(f"veil must be one of {', '.join(VEILS)}, got {veil!r}")
    if not 0.0 <= sun_zenith_deg < 90.0:
        raise InputError(f"sun zenith must be in [0, 90) degrees, got {sun_zenith_deg}")
    texture = np.asarray(texture, dtype=np.float32)
    if texture.shape not in ((height, width, 3), (height, 2 * width, 3)):  # the left image, or left | right
        raise InputError(f"texture has shape {texture.shape}, expected {(height, width, 3)}")
    select_variant()
    view_index = 0 if view == "left" else 1
    # The sea surface is drawn only where the sun's light is path traced; with the table veil it lives
    # in the light model alone (and a scene reaching above it is rendered as if under water).
    sea_y = surface_y(mesh, depth_m) if veil == "volumetric" and "sun" in lights else None
    texture = np.clip(np.nan_to_num(texture, nan=0.0, posinf=0.0, neginf=0.0), 0.0, None)

    def base(pass_index: int) -> dict[str, Any]:
        scene = {
            "type": "scene",
            "integrator": {"type": "volpath", "max_depth": int(max_depth)},
            "water": medium_dict(optics),
            "sensor": sensor_dict(calib, height, width, view, spp, seed * 16 + view_index * 4 + pass_index),
        }
        if sea_y is not None:
            scene["water_surface"] = surface_dict(sea_y)
        return scene

    scenes: dict[str, dict[str, Any]] = {}
    if "sun" in lights:
        lit = texture if sun_shading is None else texture * np.asarray(sun_shading, dtype=np.float32)
        scenes.update(_sun_scenes(base, mesh, lit, optics, veil, light, depth_m, sun_zenith_deg))
    if "spot" in lights:
        scene = base(1)
        reflectance = np.clip(texture, 0.0, MAX_REFLECTANCE)
        scene["surface_mesh"] = mitsuba_mesh(
            mesh, "surface_mesh", {"type": "diffuse", "reflectance": _bitmap_texture(reflectance)}
        )
        scene.update(spot_dicts(calib, spot_power))
        scenes["spot"] = scene
    scenes["aov"] = {
        "type": "scene",
        "integrator": {"type": "aov", "aovs": "dd.y:depth,cov:shape_index,tex:uv"},
        "sensor": sensor_dict(calib, height, width, view, aov_spp, seed * 16 + view_index * 4 + 2, medium_id=None),
        "surface_mesh": mitsuba_mesh(mesh, "surface_mesh", {"type": "diffuse"}),
    }
    return scenes


_BLACK = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}}


def _sun_scenes(base, mesh, texture: np.ndarray, optics: WaterOptics, veil: str, light: InWaterLight | None,
                depth_m: float, sun_zenith_deg: float) -> dict[str, dict[str, Any]]:
    """The sun's passes of one view: the surfaces' own light ("surface"), and a path-traced veil ("veil")."""
    scene = base(0)  # the surface's own (emitted) light through the water; the veil is apart (table or pass)
    emission = texture * np.asarray(optics.sun_at_depth, dtype=np.float32)[None, None, :]
    scene["surface_mesh"] = mitsuba_mesh(mesh, "surface_mesh", _BLACK,
                                         {"type": "area", "radiance": _bitmap_texture(emission)})
    scenes = {"surface": scene}
    if veil == "volumetric":
        light = light if light is not None else light_for(optics, depth_m, sun_zenith_deg)
        scene = base(3)
        scene["surface_mesh"] = mitsuba_mesh(mesh, "surface_mesh", _BLACK)
        scene["sun"] = {
            "type": "directional",
            "direction": [float(v) for v in light.sun_direction],
            "irradiance": {"type": "rgb", "value": [float(v) for v in light.beam_irradiance]},
        }
        scenes["veil"] = scene
    return scenes


def surface_estimator() -> str:
    """Which estimator the surface pass uses in the active variant (recorded per sample)."""
    return "surface-light" if vectorised_variant() else "volpath"


#: The last scene :func:`render_surface_pass` rendered, kept alive until the next one replaces it. Freeing a
#: scene right after rendering it from Python made later ``volpath`` renders in the process segfault
#: (Mitsuba 3.9.1 / drjit 1.5, llvm_ad_rgb: 6 of 6 stress runs of 32 pairs crashed; 0 of 8 with this slot).
_LAST_SURFACE_SCENE: list = []


def render_surface_pass(scene: dict[str, Any] | Any, calib: Calibration, view: str, height: int, width: int,
                        optics: WaterOptics, spp: int, seed: int, max_depth: int,
                        timings: dict[str, float] | None = None, first_hits: bool = False,
                        split_u: bool = False) -> SurfaceLight:
    """The surface pass of one view: :mod:`.surface_light` in vectorised variants, else volpath.

    Both solve the transfer of the surface's emitted light through the medium
    :func:`medium_dict` describes (sigma_t = c, albedo clipped to [0, 1], HG g);
    ``seed`` is the pass's sampler seed as :func:`build_view_scenes` set it.
    ``scene``: the pass's scene dict, or the scene :func:`load_surface_scene`
    loaded from either view's dict (the estimator makes its own camera rays,
    so both views of a pair can share one). ``first_hits``: also the range,
    coverage and texture coordinates of the camera rays' first hits
    (vectorised variants only; elsewhere they stay None and the AOV pass
    gives them).
    """
    if not vectorised_variant():
        scene_dict = scene if isinstance(scene, dict) else None
        if scene_dict is None:
            raise InputError("scalar variants render the surface pass from its scene dict")
        return SurfaceLight(_render(scene_dict, spp, timings)[..., :3])
    if isinstance(scene, dict):
        scene = load_surface_scene(scene)
    cam = view_calibration(calib, view)
    c = [float(v) for v in optics.c]
    b = [ci * a for ci, a in zip(c, _albedo(optics))]  # the medium medium_dict describes
    t0 = time.perf_counter()
    out = render_surface_light(scene, 0.0 if view == "left" else float(calib.baseline), cam.fx, cam.fy, cam.cx,
                               cam.cy, height, width, spp, seed, c, b, float(optics.g), max_depth,
                               first_hits=first_hits, split_u=split_u)
    if timings is not None:
        timings["mi_render"] = timings.get("mi_render", 0.0) + time.perf_counter() - t0
    out.radiance = _fill_non_finite(out.radiance)
    return out


def load_surface_scene(scene_dict: dict[str, Any]):
    """Load a surface pass's scene dict, kept alive until the next one replaces it (:data:`_LAST_SURFACE_SCENE`)."""
    import mitsuba as mi

    scene = mi.load_dict(scene_dict)
    _LAST_SURFACE_SCENE[:] = [scene]
    return scene


def _render(scene_dict: dict[str, Any], spp: int, timings: dict[str, float] | None = None,
            shape_index: int | None = None) -> np.ndarray:
    """Load and render one scene dict; adds the bare ``mi.render`` seconds to ``timings["mi_render"]``.

    ``shape_index``: the channel holding a ``shape_index`` AOV of a one-shape
    scene, scaled here to 0 (miss) .. 1 (hit). In the vectorised variants
    Mitsuba writes the shape's id in Dr.Jit's instance registry there, which
    grows with every scene a process loads (2, 3, ... for the same mesh), not
    its index in the scene; in ``scalar_rgb`` it writes 1. Taken as 1
    everywhere, partly covered pixels came out covered and their mean range
    was divided by the wrong coverage.
    """
    import drjit as dr
    import mitsuba as mi

    scene = mi.load_dict(scene_dict)
    shape_id = 1
    if shape_index is not None:
        try:
            shape_id = max(1, int(dr.reinterpret_array(mi.UInt32, scene.shapes_dr())[0]))
        except (TypeError, RuntimeError):  # scalar variants: no pointer array (and the AOV is 1 on a hit)
            shape_id = 1
    t0 = time.perf_counter()
    image = np.array(mi.render(scene, spp=int(spp)), dtype=np.float32)
    if timings is not None:
        timings["mi_render"] = timings.get("mi_render", 0.0) + time.perf_counter() - t0
    if shape_index is not None:
        image[..., shape_index] /= shape_id
    return _fill_non_finite(image)


def _fill_non_finite(image: np.ndarray) -> np.ndarray:
    """Replace the rare NaN/inf pixel of a Monte Carlo render by the mean of its finite 3 x 3 neighbours."""
    bad = ~np.isfinite(image)
    if not bad.any():
        return image
    h, w = image.shape[:2]
    padded = np.pad(np.where(bad, 0.0, image), ((1, 1), (1, 1), (0, 0)))
    count = np.pad((~bad).astype(np.float32), ((1, 1), (1, 1), (0, 0)))
    total = sum(padded[dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3))
    n = sum(count[dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3))
    with np.errstate(invalid="ignore", divide="ignore"):
        fill = np.where(n > 0, total / np.maximum(n, 1), 0.0)
    return np.where(bad, fill, image).astype(np.float32)


def _decode_aov(aov: np.ndarray, calib: Calibration) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(range with NaN where no surface, coverage in [0, 1], uv H x W x 2) from the AOV image."""
    h, w = aov.shape[:2]
    coverage = np.clip(aov[..., 1], 0.0, 1.0)  # the (only) mesh's share of samples (scaled by _render)
    hit = coverage > 1e-6
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_t = np.where(hit, aov[..., 0] / np.where(hit, coverage, 1.0), np.nan)
        uv = np.where(hit[..., None], aov[..., 2:4] / np.where(hit, coverage, 1.0)[..., None], np.nan)
    range_m = mean_t + NEAR_CLIP * ray_norm(h, w, calib)
    return range_m.astype(np.float32), coverage.astype(np.float32), uv.astype(np.float32)


def _sample_texture(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup of an H x W x 3 texture at Mitsuba UVs (v = 0 at the top row)."""
    from scipy.ndimage import map_coordinates

    h, w = texture.shape[:2]
    ok = np.isfinite(uv).all(axis=2)
    x = np.where(ok, uv[..., 0] * w - 0.5, 0.0)
    y = np.where(ok, uv[..., 1] * h - 0.5, 0.0)
    out = np.stack(
        [map_coordinates(texture[..., k], [y, x], order=1, mode="nearest") for k in range(3)], axis=2
    )
    return np.where(ok[..., None], out, 0.0).astype(np.float32)


def right_view_consistency(left_disparity: np.ndarray, right_disparity: np.ndarray) -> np.ndarray:
    """|d_right - d_left(x_r + d_right)| per right pixel (linear interpolation along the row).

    NaN where either is unknown or the mapped position leaves the image.
    """
    dl = np.asarray(left_disparity, dtype=np.float64)
    dr = np.asarray(right_disparity, dtype=np.float64)
    h, w = dr.shape
    xs = np.arange(w, dtype=np.float64)[None, :] + dr
    x0 = np.floor(xs)
    frac = xs - x0
    out = np.full((h, w), np.nan)
    ok = np.isfinite(xs) & (x0 >= 0) & (x0 <= w - 1)
    rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
    i0 = np.clip(np.where(ok, x0, 0).astype(np.int64), 0, w - 1)
    i1 = np.clip(i0 + 1, 0, w - 1)
    a = dl[rows, i0]
    b = dl[rows, i1]
    # Interpolate only between known neighbours; next to a hole use the nearer known one.
    interp = np.where(np.isfinite(a) & np.isfinite(b), a * (1 - frac) + b * frac, np.where(frac < 0.5, a, b))
    interp = np.where(np.isfinite(interp), interp, np.where(np.isfinite(a), a, b))
    out[ok] = np.abs(dr[ok] - interp[ok])
    return out


def table_veil(light: InWaterLight, calib: Calibration, view: str, range_m: np.ndarray, coverage: np.ndarray,
               margin: float = 0.0) -> np.ndarray:
    """The light model's veil for one view's pixels, H x W x 3 (mixed pixels: by coverage, open water beyond);
    ``margin > 0``: the scene goes on past the view, as the mesh's strip has it."""
    h, w = range_m.shape
    dirs = ray_directions(h, w, view_calibration(calib, view))
    r = np.where(np.isfinite(range_m), range_m, np.inf)
    near = light.veil(dirs, r, blocker_range(r), margin=margin)
    cov = np.clip(np.nan_to_num(coverage, nan=0.0), 0.0, 1.0)
    mixed = cov < 1.0
    out = near.astype(np.float32)
    if mixed.any():  # the open water beyond, where some of the pixel sees past the scene
        # read from the whole view's table (its block of directions is also the scene's extent)
        ss, ms = light.veil_parts(dirs[mixed], np.full(int(mixed.sum()), np.inf), table=light.table_for(dirs, margin))
        far = ss + ms
        c = cov[mixed][:, None]
        out[mixed] = (c * near[mixed] + (1.0 - c) * far).astype(np.float32)
    return out


def render_pair(
    left_linear: np.ndarray,
    disparity: np.ndarray,
    calib: Calibration,
    optics: WaterOptics,
    lights: str = "sun",
    sun_zenith_deg: float = 30.0,
    spot_power: float = 1.0,
    spp: int = 16,
    seed: int = 0,
    denoise: bool = True,
    aov_spp: int = 16,
    max_depth: int = 16,
    mesh_ratio: float = 1.1,
    mesh_grazing_deg: float = 85.0,
    mesh_skirt: bool = True,
    depth_m: float = 5.0,
    veil: str = "table",
    light: InWaterLight | None = None,
    keep_passes: bool = False,
    denoiser: str = "auto",
    right_linear: np.ndarray | None = None,
    shading: str = "flat",
    margin: float = 0.0,
) -> PairRender:
    """Render the left and right views of the lifted left disparity through the water.

    Args:
        left_linear: H x W x 3 float32 scene-linear clean left image.
        disparity: H x W left disparity (pixels), NaN unknown.
        calib: the source calibration (see the module docstring for ``doffs``).
        optics: resolved :class:`~aquastereo.media.optics.WaterOptics`.
        lights: "sun", "sun+spot" or "spot".
        sun_zenith_deg: in-water sun zenith, degrees.
        spot_power: spot light scale.
        spp: samples per pixel of each radiance pass.
        seed: base seed of the samplers.
        denoise: denoise the path-traced passes (``denoiser``; the surface and spot passes with the
            view's texture as guide, a path-traced veil without).
        aov_spp: samples per pixel of the range/coverage pass; in vectorised variants with the sun
            and ``spp >= aov_spp`` the surface pass's own ``spp`` camera rays give them instead
            (:func:`first_hits_give_aov`).
        max_depth: volpath's longest path.
        mesh_ratio, mesh_grazing_deg: the mesh cuts (see :func:`disparity_to_mesh`).
        mesh_skirt: put the cut faces back behind their gaps, at the background's depth (no open water
            seen through the cracks at depth edges; see :func:`disparity_to_mesh`).
        depth_m: the cameras' depth below the sea surface (m).
        veil: "table" (the light model's veil, noise-free) or "volumetric" (path traced).
        light: the light model; made from ``optics``, ``depth_m``, ``sun_zenith_deg`` when omitted.
        keep_passes: keep each pass's image per view in ``settings["passes"]`` (benchmarks).
        denoiser: "auto" (OIDN when installed), "oidn" or "bilateral" (see :mod:`.denoise`).
        right_linear: the source's H x W x 3 scene-linear clean right image. When given, what the right
            camera sees and the left does not (disocclusions, the border beyond the left view) is a
            surface textured from it (:func:`~aquastereo.render.mesh.right_view_patch`), not open water.
        shading: "flat" (the sun's light at depth on every surface as on a horizontal plate) or
            "orientation" (by each surface's normal: the left mesh's from the left disparity, the
            right patch's from the right view's; see :func:`aquastereo.render.analytic.render_pair_analytic`).
        margin: how far the scene goes on past each border, as a share of that side
            (:func:`~aquastereo.render.mesh.with_margin`: the border carried outwards, as the analytic
            renderer's spread has it; 0 ends the mesh with the picture).

    Returns:
        :class:`PairRender`.
    """
    t_start = time.perf_counter()
    if shading not in SHADINGS:
        raise InputError(f"shading must be one of {', '.join(SHADINGS)}, got {shading!r}")
    disparity, left_linear = _checked_pair(left_linear, disparity, calib, lights, veil, spp)
    h, w = disparity.shape
    info = select_variant()
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    mesh = disparity_to_mesh(disparity, calib, ratio=mesh_ratio, grazing_deg=mesh_grazing_deg, skirt=mesh_skirt)
    sea = veil == "volumetric" and "sun" in lights
    mesh = with_margin(mesh, disparity, calib, margin,
                       above_y=-max(depth_m, MIN_SURFACE_DEPTH_M) + 0.01 if sea else None)
    texture = left_linear
    if right_linear is not None:
        right_linear = np.asarray(right_linear, dtype=np.float32)
        if right_linear.shape != left_linear.shape:
            raise InputError(f"right image has shape {right_linear.shape}, the left {left_linear.shape}")
        patch = right_view_patch(disparity, calib, ratio=mesh_ratio, grazing_deg=mesh_grazing_deg)
        if patch is not None:  # one mesh over a two-image atlas: the left image, then the right
            mesh = with_right_patch(mesh, patch)
            texture = np.concatenate([left_linear, right_linear], axis=1)
    if sea:
        surface_y(mesh, depth_m)  # refuses a scene that rises above the sea surface
    top = float(-np.min(mesh.vertices[:, 1])) if len(mesh.vertices) else 0.0
    points, valid = disparity_to_points(disparity, calib)
    fb = calib.fx * calib.baseline
    with np.errstate(divide="ignore", invalid="ignore"):
        rendered_disp = np.where(valid, fb / points[..., 2] - calib.doffs, np.nan).astype(np.float32)
    timings["mesh"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if "sun" in lights and light is None:
        report("light model")
        light = light_for(optics, depth_m, sun_zenith_deg)
    timings["light"] = time.perf_counter() - t0

    sun_shading = None
    if shading == "orientation" and "sun" in lights:
        from ..media.light.orientation import pair_shading, shading as orientation_shading

        if texture.shape[1] == 2 * w:  # the right patch's texels: the right view's own normals
            sun_shading = np.concatenate(pair_shading(light, disparity, calib), axis=1)
        else:
            sun_shading = orientation_shading(light, disparity, calib)
    scene_args = dict(lights=lights, sun_zenith_deg=sun_zenith_deg, spot_power=spot_power, spp=spp, seed=seed,
                      max_depth=max_depth, aov_spp=aov_spp, depth_m=depth_m, veil=veil, light=light,
                      sun_shading=sun_shading)
    shared: dict[str, Any] = {}  # the surface scene, loaded once for both views
    views = {view: _render_view(mesh, texture, (h, w), calib, optics, view, scene_args, timings, shared)
             for view in ("left", "right")}
    del shared
    right_disp, right_valid = _right_view_check(views["right"], calib, rendered_disp)

    t0 = time.perf_counter()
    report("denoise and veil" if denoise else "veil")
    textures = {"left": left_linear, "right": _sample_texture(texture, views["right"]["uv"])}
    shades = ({"left": sun_shading[:, :w], "right": _sample_texture(sun_shading, views["right"]["uv"])}
              if sun_shading is not None else {"left": None, "right": None})
    images, unscattered = {}, {}
    for view in views:  # the first view resolves an "auto" denoiser for the second and the record
        parts = unscattered_parts(textures[view], views[view]["range"], calib, view, optics, lights, spot_power,
                                  shades[view])
        factors = _spectral_factors(views[view]["range"], optics)
        images[view], denoiser = _assemble_view(views[view], textures[view], light, calib, view, lights, veil,
                                                denoise, denoiser, keep_passes, parts, factors, margin)
        total = sum(parts.values()) if parts else np.zeros(textures[view].shape)
        unscattered[view] = (total * factors["direct"] if factors else total).astype(np.float32)
    timings["denoise"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start

    settings = _pair_settings(info.variant, mesh, light, calib, lights=lights, spp=spp, aov_spp=aov_spp,
                              max_depth=max_depth, seed=seed, sun_zenith_deg=sun_zenith_deg, spot_power=spot_power,
                              denoise=denoise, denoiser=denoiser, veil=veil, depth_m=depth_m, top=top,
                              mesh_ratio=mesh_ratio, mesh_grazing_deg=mesh_grazing_deg, mesh_skirt=mesh_skirt)
    settings["margin"] = float(margin)
    settings["margin_faces"] = int(mesh.metadata.get("margin_faces", 0))
    settings["shading"] = shading if "sun" in lights else None
    settings["spectral"] = (("band factors by range on the surface and spot passes' unscattered light, the surface "
                             "pass's scattered light and the table veil; a path-traced veil keeps one wavelength "
                             "per band") if optics.spectral is not None else "one wavelength per band")
    if keep_passes:
        settings["passes"] = {view: views[view]["passes"] for view in views}
    return PairRender(
        left_linear=images["left"],
        right_linear=images["right"],
        left_range=views["left"]["range"],
        right_range=views["right"]["range"],
        right_valid=right_valid,
        disparity=rendered_disp,
        right_disparity=right_disp,
        left_coverage=views["left"]["coverage"],
        right_coverage=views["right"]["coverage"],
        timings=timings,
        variant=info.variant,
        settings=settings,
        left_unscattered=unscattered["left"],
        right_unscattered=unscattered["right"],
    )


def unscattered_parts(texture: np.ndarray, range_m: np.ndarray, calib: Calibration, view: str,
                      optics: WaterOptics, lights: str, spot_power: float,
                      sun_shading: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per radiance pass ("surface" for the sun, "spot" for the rig's lights), the light the scene sends
    unscattered with one coefficient per band, ``J exp(-c r)``, H x W x 3 float64 (the medium's own).

    ``J`` is what the scene's emitters and BSDF give: the sun's ``texture * sun_at_depth`` (the surface
    pass's emission) and, under spots, :func:`aquastereo.render.analytic.spot_radiance` off the
    clamped reflectance. The surface estimator adds this part exactly; it is formed here from the
    render's own range, because the passes hold it mixed with the forward-scattered light (and the spot
    pass with the spots' backscatter). Pixels that see no surface get 0.
    """
    from .analytic import spot_radiance

    h, w = range_m.shape
    seen = np.isfinite(range_m) & (range_m > 0)
    r = np.where(seen, range_m, 0.0)
    beam = np.where(seen[..., None], np.exp(-np.asarray(optics.c) * r[..., None]), 0.0)
    parts = {}
    if "sun" in lights:
        sun = np.asarray(texture, dtype=np.float64) * np.asarray(optics.sun_at_depth)
        parts["surface"] = (sun if sun_shading is None else sun * sun_shading) * beam
    if "spot" in lights:
        origin = np.array([calib.baseline if view == "right" else 0.0, 0.0, 0.0])
        albedo = np.clip(np.asarray(texture, dtype=np.float64), 0.0, MAX_REFLECTANCE)
        parts["spot"] = spot_radiance(albedo, r, ray_directions(h, w, view_calibration(calib, view)), origin,
                                      calib.baseline, optics, spot_power) * beam
    return parts


def _spectral_factors(range_m: np.ndarray, optics: WaterOptics) -> dict[str, np.ndarray] | None:
    """The optics' spectral factors at each pixel's range, H x W x 3 ("direct", "scattered"; pixels
    without a surface: 1), read once per view; None without spectral tables."""
    if optics.spectral is None:
        return None
    r = np.where(np.isfinite(range_m), range_m, np.inf)
    return {kind: optics.spectral_factor(kind, r) for kind in ("direct", "scattered")}


def _spectral_pass(name: str, img: np.ndarray, parts: dict[str, np.ndarray],
                   factors: dict[str, np.ndarray] | None) -> np.ndarray:
    """A surface or spot pass, rendered with one coefficient per band, with the spectral integral's
    factors: its unscattered part (``parts[name]``) times the direct factor at the pixel's range and, for
    the sun's surface pass, the rest (the forward-scattered light) times the scattered factor. The spot
    pass's rest also holds the spots' backscatter and keeps one coefficient per band."""
    if factors is None or name not in parts:
        return img
    u = parts[name]
    out = img + u * (factors["direct"] - 1.0)
    if name == "surface":
        out = out + (img - u) * (factors["scattered"] - 1.0)
    return out.astype(np.float32)


def _pair_settings(variant: str, mesh, light: InWaterLight | None, calib: Calibration, *, lights: str, spp: int,
                   aov_spp: int, max_depth: int, seed: int, sun_zenith_deg: float, spot_power: float,
                   denoise: bool, denoiser: str | None, veil: str, depth_m: float, top: float, mesh_ratio: float,
                   mesh_grazing_deg: float, mesh_skirt: bool) -> dict:
    """What :func:`render_pair` records of how the pair was made."""
    from_surface = first_hits_give_aov(lights, spp, aov_spp)
    return {
        "renderer": "mitsuba",
        "variant": variant,
        "spp": int(spp),
        "aov_spp": int(spp if from_surface else aov_spp),
        "aov": "surface pass camera rays" if from_surface else "aov pass",
        "max_depth": int(max_depth),
        "seed": int(seed),
        "lights": lights,
        "sun_zenith_deg": float(sun_zenith_deg),
        "spot_power": float(spot_power),
        "denoise": bool(denoise),
        "denoiser": denoiser if denoise else None,
        "veil": veil if "sun" in lights else None,
        "surface_estimator": surface_estimator() if "sun" in lights else None,
        "surface_depth_m": float(max(depth_m, MIN_SURFACE_DEPTH_M)),
        "scene_above_surface_m": float(max(0.0, top - depth_m)),
        "light": light.to_record() if light is not None else None,
        "mesh_vertices": int(len(mesh.vertices)),
        "mesh_faces": int(len(mesh.faces)),
        "mesh_ratio": float(mesh_ratio),
        "mesh_grazing_deg": float(mesh_grazing_deg),
        "mesh_skirt_faces": int(mesh.metadata.get("skirt_faces", 0)) if mesh_skirt else None,
        "right_patch": ({"faces": int(mesh.metadata["right_patch_faces"]),
                         "disoccluded_pixels": int(mesh.metadata["right_patch_pixels"]),
                         "what": "the right view's disocclusions and border, textured from the source right image "
                                 "at the background continued (render.mesh.right_view_patch)"}
                        if "right_patch_faces" in mesh.metadata else None),
        "doffs": float(calib.doffs),
    }


def _checked_pair(left_linear, disparity, calib: Calibration, lights: str, veil: str, spp: int):
    """``render_pair``'s inputs as float32 arrays, or one clear error."""
    disparity = np.asarray(disparity, dtype=np.float32)
    if disparity.ndim != 2:
        raise InputError(f"disparity must be H x W, got shape {disparity.shape}")
    h, w = disparity.shape
    left_linear = np.asarray(left_linear, dtype=np.float32)
    if left_linear.shape != (h, w, 3):
        raise InputError(f"left image has shape {left_linear.shape}, expected {(h, w, 3)} (the disparity's size)")
    if lights not in LIGHTS:
        raise InputError(f"lights must be one of {', '.join(LIGHTS)}, got {lights!r}")
    if veil not in VEILS:
        raise InputError(f"veil must be one of {', '.join(VEILS)}, got {veil!r}")
    if spp < 1:
        raise InputError(f"spp must be >= 1, got {spp}")
    _check_square_pixels(calib)
    return disparity, left_linear


def _render_view(mesh, texture: np.ndarray, size: tuple[int, int], calib: Calibration, optics: WaterOptics,
                 view: str, scene_args: dict[str, Any], timings: dict[str, float],
                 shared: dict[str, Any]) -> dict[str, Any]:
    """One view's radiance passes (raw) and its range / coverage / texture coordinates.

    In vectorised variants the surface pass's camera rays give the range,
    coverage and texture coordinates (:func:`first_hits_give_aov`), and the
    surface scene loaded for the first view is used for the second
    (``shared``); otherwise the AOV pass renders them.
    """
    h, w = size
    atlas = texture.shape[1] == 2 * w  # the left image beside the right: the mesh carries the right-view patch
    spp, aov_spp, max_depth = scene_args["spp"], scene_args["aov_spp"], scene_args["max_depth"]
    t0 = time.perf_counter()
    scenes = build_view_scenes(mesh, texture, calib, h, w, optics, view, **scene_args)
    timings["scene_build"] = timings.get("scene_build", 0.0) + time.perf_counter() - t0
    t0 = time.perf_counter()
    report(f"{view} view: Mitsuba {', '.join(n for n in scenes if n != 'aov')} ({spp} spp)")
    from_surface = first_hits_give_aov(scene_args["lights"], spp, aov_spp)
    passes, surface = {}, None
    for name, scene in scenes.items():
        if name == "surface":
            seed = scene["sensor"]["sampler"]["seed"]
            if vectorised_variant():
                if "surface" not in shared:
                    shared["surface"] = load_surface_scene(scene)
                scene = shared["surface"]
            surface = render_surface_pass(scene, calib, view, h, w, optics, spp, seed, max_depth, timings,
                                          first_hits=from_surface, split_u=atlas)
            passes[name] = surface.radiance
        elif name != "aov":
            passes[name] = _render(scene, spp, timings)[..., :3]
    timings[f"render_{view}"] = time.perf_counter() - t0
    if from_surface:
        return {"passes": passes, "range": surface.range_m, "coverage": surface.coverage, "uv": surface.uv,
                "patch_share": surface.second_share if atlas else None,
                "mesh_range": surface.first_range_m if atlas else None}
    t0 = time.perf_counter()
    aov = _render(scenes["aov"], aov_spp, timings, shape_index=1)
    range_m, coverage, uv = _decode_aov(aov, view_calibration(calib, view))
    timings["aov"] = timings.get("aov", 0.0) + time.perf_counter() - t0
    share = mesh_range = None
    if atlas:  # the AOV averages its samples: the left mesh alone once more, for what the left mesh covers
        t0 = time.perf_counter()
        alone = dict(scenes["aov"], surface_mesh=mitsuba_mesh(without_right_patch(mesh), "surface_mesh",
                                                              {"type": "diffuse"}))
        mesh_range, mesh_coverage, _ = _decode_aov(_render(alone, aov_spp, timings, shape_index=1),
                                                   view_calibration(calib, view))
        share = np.clip(coverage - mesh_coverage, 0.0, 1.0).astype(np.float32)
        timings["aov"] = timings.get("aov", 0.0) + time.perf_counter() - t0
    return {"passes": passes, "range": range_m, "coverage": coverage, "uv": uv, "patch_share": share,
            "mesh_range": mesh_range}


def first_hits_give_aov(lights: str, spp: int, aov_spp: int) -> bool:
    """Whether the surface pass's camera rays stand in for the AOV pass (recorded per sample).

    They do in vectorised variants, with the sun (there is a surface pass),
    when the pass has at least ``aov_spp`` samples per pixel: its ``spp``
    box-filtered rays then estimate range, coverage and texture coordinates
    as the AOV pass would, from more samples, and the AOV pass is not rendered.
    """
    return vectorised_variant() and "sun" in lights and spp >= aov_spp


def _right_view_check(right: dict[str, Any], calib: Calibration, rendered_disp: np.ndarray):
    """The right view's rendered disparity, and where it is covered and agrees with the left's (``right_valid``)."""
    h, w = rendered_disp.shape
    norm = ray_norm(h, w, view_calibration(calib, "right"))
    with np.errstate(divide="ignore", invalid="ignore"):  # the left mesh's range, without the patch's samples
        right_z = (right["mesh_range"] if right.get("mesh_range") is not None else right["range"]) / norm
        right_disp = np.where(np.isfinite(right_z) & (right_z > 0),
                              calib.fx * calib.baseline / right_z - calib.doffs, np.nan)
    right_disp = right_disp.astype(np.float32)
    mismatch = right_view_consistency(rendered_disp, right_disp)
    # the right-view patch shows the source's right image, not a surface the left view lifted: not valid
    covered = right["coverage"] - (right["patch_share"] if right.get("patch_share") is not None else 0.0)
    right_valid = (covered >= 0.5) & np.isfinite(mismatch) & (mismatch <= VALID_TOLERANCE_PX)
    return right_disp, right_valid


def _assemble_view(view_out: dict[str, Any], texture: np.ndarray, light, calib: Calibration, view: str, lights: str,
                   veil: str, denoise: bool, denoiser: str, keep_passes: bool, parts: dict[str, np.ndarray],
                   factors: dict[str, np.ndarray] | None, margin: float) -> tuple[np.ndarray, str]:
    """One view's image: its passes (denoised, texture-guided but for a path-traced veil; the surface and
    spot passes with the spectral ``factors``, :func:`_spectral_pass`, from the :func:`unscattered_parts`)
    plus the table veil (whose light model carries its own factor).

    Returns the image and the denoiser used (``denoiser`` resolved when it was "auto").
    """
    passes = view_out["passes"]
    total = np.zeros(texture.shape, dtype=np.float32)
    for name, img in list(passes.items()):
        if denoise:
            guide = None if name == "veil" else texture  # the veil has no texture
            img, denoiser = denoise_pass(img, view_out["range"], guide, denoiser)
            if keep_passes:
                passes[name + "_denoised"] = img
        img = _spectral_pass(name, img, parts, factors)
        total += img
    if "sun" in lights and veil == "table":
        veil_img = table_veil(light, calib, view, view_out["range"], view_out["coverage"], margin)
        passes["veil"] = veil_img
        total += veil_img
    return total.astype(np.float32), denoiser
