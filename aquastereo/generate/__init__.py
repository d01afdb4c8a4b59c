"""The main job: plan samples, render them through water, write the dataset store.

A plan is ``source pairs x base conditions x sweep values``. Sample ``k``
comes from base index ``i`` (source pair ``i mod size``, condition drawn
from ``(seed, i)``) and one combination of sweep values, so every value of
a sweep sees the same geometry and the same other parameters. Render noise
is seeded from ``(seed, i)`` too: a sweep compares conditions, not noise.

The modules: :mod:`.config` (the run as data), :mod:`.plan` (which sample gets what),
:mod:`.sample` (render, refine, record one sample), :mod:`.executors` (this process, a local pool,
Ray), :mod:`.run` (the driver and the store).
"""

from .config import (  # noqa: F401
    CONDITION_FLAGS, DEFAULT_NUM, DEFAULT_SPP, DIFFUSION_FLAGS, EXECUTORS, REFINE_FLAGS, GenerateConfig,
)
from .executors import make_executor, make_labeler, open_config_source  # noqa: F401
from .plan import PlannedSample, _resolve_quietly, held_by_prompt, plan  # noqa: F401
from .run import run_generate  # noqa: F401
from .sample import placed_pair, render_sample  # noqa: F401
