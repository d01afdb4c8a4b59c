"""The IGEV++ matcher and its feature extractors (MobileNetV2, ResNet/VGG + DINOv2, AquaStereo).

``build_model(config)`` builds any variant; ``load_method(path)`` is the hook
the evaluation harness uses for checkpoint files; ``load_for_inference(path)``
gives a numpy ``f(left, right) -> disparity``.
"""

from .build import build_model, count_parameters, resolve
from .config import PRESETS, VARIANTS, ModelConfig, preset
from .igev import IGEVStereo
from .inference import CheckpointMethod, Matcher, load_for_inference, load_method

__all__ = ["build_model", "count_parameters", "resolve", "ModelConfig", "PRESETS", "VARIANTS", "preset",
           "IGEVStereo", "Matcher", "CheckpointMethod", "load_method", "load_for_inference"]
