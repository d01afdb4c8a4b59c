"""Rendering: depth to mesh, the stereo rig, Mitsuba scenes and rendering, denoising.

- :mod:`.mesh`: :func:`disparity_to_mesh` (trimesh, left camera frame).
- :mod:`.variant`: :func:`select_variant` (LLVM if a usable libLLVM is found, else ``scalar_rgb``).
- :mod:`.mitsuba_render`: :func:`render_pair`, :func:`build_view_scenes` (plain dicts).
- :mod:`.denoise`: :func:`denoise` (range-guided joint bilateral).

Mitsuba is imported only when a scene is built or a variant chosen.
"""

from .denoise import denoise
from .mesh import disparity_to_mesh
from .mitsuba_render import PairRender, build_view_scenes, render_pair
from .variant import VariantInfo, select_variant

__all__ = [
    "PairRender",
    "VariantInfo",
    "build_view_scenes",
    "denoise",
    "disparity_to_mesh",
    "render_pair",
    "select_variant",
]
