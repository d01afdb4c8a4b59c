"""Rendering: depth to mesh, the stereo rig, Mitsuba scenes and rendering, the analytic renderer, denoising.

- :mod:`.mesh`: :func:`disparity_to_mesh` (trimesh, left camera frame).
- :mod:`.variant`: :func:`select_variant` (LLVM if a usable libLLVM is found, else ``scalar_rgb``).
- :mod:`.mitsuba_render`: :func:`render_pair`, :func:`build_view_scenes` (plain dicts).
- :mod:`.analytic`: :func:`render_pair_analytic` (the revised model, in torch).
- :mod:`.denoise`: :func:`denoise` (range-guided joint bilateral).
- :mod:`.choices`: the renderers' choice lists (no heavy imports: the command line reads them).

The names below are loaded when first used, so that importing :mod:`.choices` stays light.
"""

from importlib import import_module

_EXPORTS = {
    "PairRender": ".mitsuba_render", "build_view_scenes": ".mitsuba_render", "render_pair": ".mitsuba_render",
    "denoise": ".denoise", "disparity_to_mesh": ".mesh", "VariantInfo": ".variant", "select_variant": ".variant",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
