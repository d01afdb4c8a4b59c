"""Experiments as data: specs (:mod:`.spec`), the cached runner (:mod:`.runner`), reports (:mod:`.report`).

``aquastereo experiment list | run SPEC [--scale S] [--resume] | report RUN_DIR``;
the shipped specs are package data in ``aquastereo/experiments/specs/`` (so a
wheel install has them), one per table of the paper plus the CPU comparison of
training data; a spec is found by name there or in ``./experiments/``.
"""

from pathlib import Path

SPECS = Path(__file__).resolve().parent / "specs"
