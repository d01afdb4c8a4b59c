"""Water optics: conditions, IOPs, RGB coefficients, Sea-thru coefficients, the prompt pool."""

from aquastereo.media.condition import (
    LIGHTS,
    SWEEPABLE,
    WATER_TYPES,
    WaterCondition,
    apply_sweep,
    parse_sweep,
)
from aquastereo.media.optics import WaterOptics
from aquastereo.media.prompts import Prompt, get_prompt, load_pool, random_prompt, sample_condition
from aquastereo.media.resolve import (
    REFERENCE_RANGE_M,
    beta_b_at,
    beta_d_at,
    resolve_optics,
    spectral_iops,
)

__all__ = [
    "WaterCondition", "WATER_TYPES", "LIGHTS", "SWEEPABLE", "parse_sweep", "apply_sweep",
    "Prompt", "load_pool", "get_prompt", "sample_condition", "random_prompt",
    "resolve_optics", "WaterOptics", "spectral_iops", "beta_d_at", "beta_b_at",
    "REFERENCE_RANGE_M",
]
