"""Cross-domain self-distillation: perturbations (kornia), the teacher-student losses and trainer.

``aquastereo distill CONFIG.yaml`` (see :mod:`.trainer`); the perturbation
suite is :mod:`.perturb`, the losses :mod:`.losses`, the geometry-sharing
data :mod:`.data`. Imports torch; nothing here is imported by the generator.
"""
