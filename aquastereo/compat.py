"""Import timm where the installed torchvision does not match torch.

PyPI's torchvision wheel is built against torch's CUDA build. Beside the CPU
build of torch its compiled operators do not load, and its import then stops
at ``operator torchvision::nms does not exist``: torchvision registers a fake
kernel for ``nms``/``qnms`` whether or not its operators loaded. timm imports
torchvision at import time, so timm would not import at all.

When (and only when) that happens, the two operator *schemas* are declared
(no kernels: calling ``torchvision.ops.nms`` still fails, as it would have)
and the import is retried; everything else in torchvision that timm uses
(``FrozenBatchNorm2d``, transforms) is plain Python and works. The stereo
models never call a torchvision operator.
"""

from __future__ import annotations

import sys

import torch

_SCHEMAS = (
    "nms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor",
    "qnms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor",
)
_library = None  # kept alive: dropping the Library object would remove the schemas


def _drop(prefix: str) -> None:
    for name in [n for n in sys.modules if n == prefix or n.startswith(prefix + ".")]:
        del sys.modules[name]


def _declare_torchvision_schemas() -> None:
    global _library
    if _library is not None:
        return
    lib = torch.library.Library("torchvision", "FRAGMENT")
    for schema in _SCHEMAS:
        name = schema.split("(", 1)[0]
        if not hasattr(torch.ops.torchvision, name):
            lib.define(schema)
    _library = lib


def import_timm():
    """``import timm``, declaring torchvision's missing operator schemas first if its import fails."""
    if "timm" in sys.modules:
        return sys.modules["timm"]
    prepare_torchvision()
    import timm

    return timm


def prepare_torchvision() -> None:
    """Make ``import torchvision`` work (or fail cleanly) before timm, transformers or diffusers import it."""
    if "torchvision" in sys.modules:
        return
    try:
        import torchvision  # noqa: F401
    except RuntimeError as exc:
        if "torchvision::" not in str(exc):
            raise
        _drop("torchvision")
        _declare_torchvision_schemas()
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "Failed to load image Python extension": expected here
            import torchvision  # noqa: F401,F811
    except ImportError:
        pass  # no torchvision at all: let timm say what it needs
