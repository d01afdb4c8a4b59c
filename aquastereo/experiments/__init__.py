"""Experiments as data: specs (:mod:`.spec`), the cached runner (:mod:`.runner`), reports (:mod:`.report`).

``aquastereo experiment list | run SPEC [--scale S] [--resume] | report RUN_DIR``;
the shipped specs live in ``experiments/`` at the repository root, one per
table of the paper plus the CPU comparison of training data.
"""
