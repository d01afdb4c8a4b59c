"""``aquastereo distill CONFIG.yaml``: cross-domain self-distillation on the matcher's own trainer.

A frozen teacher (a matcher checkpoint trained on clean terrestrial pairs)
sees the clean pair; the student sees the rendered underwater pair of the
same geometry and K perturbed copies of it (:mod:`.perturb`). Per step:

    L = lambda_feat * L_feat + lambda_sup * K * L_sup [+ lambda_l2 * L_l2]

(:mod:`.losses`). The teacher's features are computed once per clean pair
(not once per counterpart); the student's features of the K counterparts
come from one batched pass of its extractor, and its full forward runs
once, on the unperturbed underwater pair (``supervise: underwater``, the
paper's choice) or on the K counterparts with the patch-affected pixels
left out (``supervise: perturbed``).

Variants (the paper's Table 5), each a preset of the terms and the sharing:

=====================  ==========================================================
``none``               no teacher term: the student is trained with the supervised
                       term alone (the same budget, the baseline)
``disjoint``           L_feat only; teacher and student share no parameters
``share_extractor``    L_feat; the extractor is one module in both networks
``share_aggregation``  L_feat; the cost volume and aggregation are shared
``share_iterative``    L_feat; the context net and GRU refinement are shared
``l2``                 L_feat plus an L2 pull of the student's weights to the teacher's
``supervised``         L_feat + 0.2 L_sup (the default; the paper's method)
=====================  ==========================================================

A shared stage is one set of parameters used by both networks: it is
trained by the student's losses and the teacher uses its current values
(without gradient). Everything the teacher does not share stays frozen.
L_feat reaches only the extractor, so with ``lambda_sup: 0`` a shared later
stage receives no gradient and trains exactly as ``disjoint`` does; set
``lambda_sup`` to train it. ``lambda_sup`` left out takes the variant's value.

The student starts from the teacher's weights (``student_init: teacher``),
from scratch (``random``) or from another checkpoint (a path); its
architecture is the teacher's unless ``model`` says otherwise, and then its
feature shapes must still match the teacher's.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from ..errors import InputError
from ..stereo.train import SupervisedObjective, TrainConfig, loss_limits, sequence_loss, train
from .losses import feature_loss, l2_to_teacher
from .perturb import PerturbConfig, perturb

#: The matcher's top-level modules by pipeline stage (every module of IGEVStereo is in exactly one).
STAGES: dict[str, tuple[str, ...]] = {
    "extractor": ("encoder", "stem_2", "stem_4"),
    "aggregation": ("conv", "desc", "patch", "cost_agg", "classifier", "disp_conv", "selective_conv",
                    "spx_4", "spx_2", "spx"),
    "iterative": ("cnet", "context_zqr", "update", "spx_2_gru", "spx_gru"),
}


@dataclass(frozen=True)
class Variant:
    feature: bool = True
    share: tuple[str, ...] = ()
    l2: bool = False
    lambda_sup: float = 0.0


VARIANTS: dict[str, Variant] = {
    "none": Variant(feature=False, lambda_sup=0.2),
    "disjoint": Variant(),
    "share_extractor": Variant(share=("extractor",)),
    "share_aggregation": Variant(share=("aggregation",)),
    "share_iterative": Variant(share=("iterative",)),
    "l2": Variant(l2=True),
    "supervised": Variant(lambda_sup=0.2),
}


@dataclass
class DistillConfig(TrainConfig):
    """A distillation run: the training fields (optimiser, schedule, crops, logging) plus these."""

    kind: ClassVar[str] = "distill config"

    teacher: str = ""
    variant: str = "supervised"
    k: int = 2
    lambda_feat: float = 1.0
    lambda_sup: float | None = None
    lambda_l2: float = 0.01
    stage_weights: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)  # feature scales 1/4, 1/8, 1/16, 1/32
    supervise: str = "underwater"
    student_init: str = "teacher"
    perturb: PerturbConfig = field(default_factory=PerturbConfig)

    def __post_init__(self) -> None:
        super().__post_init__()
        self.stage_weights = tuple(float(w) for w in self.stage_weights)
        if not self.teacher:
            raise InputError("distill config: 'teacher' names no checkpoint (a matcher trained on clean pairs)")
        if self.variant not in VARIANTS:
            raise InputError(f"distill config: unknown variant {self.variant!r} (known: {', '.join(VARIANTS)})")
        if not isinstance(self.k, int) or isinstance(self.k, bool) or self.k < 1:
            raise InputError(f"distill config: k must be an integer of at least 1, got {self.k!r}")
        for name in ("lambda_feat", "lambda_sup", "lambda_l2"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise InputError(f"distill config: {name} must be a finite number >= 0, got {value!r}")
        if any(w < 0 for w in self.stage_weights):
            raise InputError(f"distill config: stage_weights must be >= 0, got {list(self.stage_weights)}")
        if self.supervise not in ("underwater", "perturbed"):
            raise InputError(f"distill config: supervise is 'underwater' or 'perturbed', got {self.supervise!r}")
        if not isinstance(self.perturb, PerturbConfig):
            self.perturb = PerturbConfig.from_dict(self.perturb, "distill config: perturb")
        if self.effective_lambda_sup == 0 and not VARIANTS[self.variant].feature:
            raise InputError("distill config: variant 'none' trains with the supervised term alone; lambda_sup must be > 0")

    @property
    def effective_lambda_sup(self) -> float:
        return float(VARIANTS[self.variant].lambda_sup if self.lambda_sup is None else self.lambda_sup)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "distill config") -> "DistillConfig":
        if not isinstance(data, dict):
            raise InputError(f"{where}: expected a mapping of fields")
        data = dict(data)
        import dataclasses

        known = {f.name for f in dataclasses.fields(cls)} | {"student_init"}
        unknown = sorted(set(data) - known)
        if unknown:  # before the teacher is looked for: a misspelt key is the first thing to say
            raise InputError(f"{where}: unknown fields: {', '.join(unknown)} (known: {', '.join(sorted(known))})")
        data["perturb"] = PerturbConfig.from_dict(data.get("perturb"), f"{where}: perturb")
        teacher = data.get("teacher")
        if not teacher:
            raise InputError(f"{where}: 'teacher' names no checkpoint (a matcher trained on clean pairs)")
        if not Path(teacher).is_file():
            raise InputError(f"{where}: teacher checkpoint not found: {teacher}")
        if data.get("model") is None:  # the student's architecture is the teacher's
            from ..stereo.checkpoint import read_checkpoint_config
            from ..stereo.models.config import ModelConfig

            data["model"] = ModelConfig.from_dict(read_checkpoint_config(teacher)["model"], f"{teacher}: model")
        init = data.get("student_init", "teacher")
        if "init_checkpoint" in data:
            raise InputError(f"{where}: use student_init (teacher, random or a checkpoint path), not init_checkpoint")
        data["init_checkpoint"] = {"teacher": teacher, "random": None}.get(init, init)
        if data["init_checkpoint"] and not Path(data["init_checkpoint"]).is_file():
            raise InputError(f"{where}: student_init checkpoint not found: {init}")
        return super().from_dict(data, where)

    def to_dict(self) -> dict[str, Any]:
        d = super().to_dict()
        d["perturb"] = self.perturb.to_dict()
        d.pop("init_checkpoint", None)  # implied by student_init
        return d


def _feature_shapes(model: nn.Module) -> tuple[list[int], list[tuple[int, int]]]:
    probe = torch.full((1, 3, 64, 64), 0.5)
    was = model.training
    model.eval()
    with torch.no_grad():
        fl, _ = model.features(probe, probe)
    model.train(was)
    return [int(f.shape[1]) for f in fl], [tuple(f.shape[-2:]) for f in fl]


class _StudentStep(nn.Module):
    """What the trainer wraps (DDP) and calls: the student's forward(s) of one distillation step."""

    def __init__(self, student: nn.Module) -> None:
        super().__init__()
        self.student = student

    def forward(self, left, right, perturbed_left, perturbed_right, full: str | None):
        """``full``: None (features of the counterparts only), 'underwater' or 'perturbed' (which pair
        gets the whole matcher). ``perturbed_*`` None: no counterparts (no feature term)."""
        if full == "perturbed":
            return self.student(perturbed_left, perturbed_right, all_predictions=True, return_features=True)
        feats = None if perturbed_left is None else self.student.features(perturbed_left, perturbed_right)
        if full is None:
            return None, None, feats
        initial, predictions = self.student(left, right, all_predictions=True)
        return initial, predictions, feats


class DistillObjective(SupervisedObjective):
    """The distillation step for :func:`aquastereo.stereo.train.train` (see the module docstring)."""

    def __init__(self, config: DistillConfig) -> None:
        super().__init__(config)
        from ..stereo.checkpoint import load_checkpoint

        self.variant = VARIANTS[config.variant]
        self.lambda_sup = config.effective_lambda_sup
        self.teacher, _ = load_checkpoint(config.teacher)
        self.find_unused_parameters = self.lambda_sup == 0  # only the extractor is used then

    def prepare(self, model: nn.Module) -> None:
        t_ch, t_size = _feature_shapes(self.teacher)
        s_ch, s_size = _feature_shapes(model)
        if len(t_ch) != len(s_ch) or t_ch != s_ch or t_size != s_size:
            scales = ", ".join(f"1/{4 * 2 ** i}: teacher {t} vs student {s}"
                               for i, (t, s) in enumerate(zip(t_ch, s_ch)) if t != s) or "their resolutions differ"
            raise InputError(f"teacher {self.config.teacher} does not match the student's feature shapes "
                             f"(channels at {scales}); give a student 'model' with the teacher's extractor")
        if len(self.config.stage_weights) != len(s_ch):
            raise InputError(f"distill config: stage_weights has {len(self.config.stage_weights)} entries "
                             f"for {len(s_ch)} feature scales")
        for stage in self.variant.share:
            for name in STAGES[stage]:
                t_state = getattr(self.teacher, name).state_dict()
                s_state = getattr(model, name).state_dict()
                if {k: v.shape for k, v in t_state.items()} != {k: v.shape for k, v in s_state.items()}:
                    raise InputError(f"variant {self.config.variant}: the teacher's {name} differs from the "
                                     "student's in shape; sharing needs one architecture")

    def dataset(self):
        from .data import GeometryPairs

        return GeometryPairs(self.config.train, self.config.crop, self.config.seed,
                             loss_limits(self.config, "aquastereo"))

    def network(self, model: nn.Module, device: torch.device) -> nn.Module:
        teacher = self.teacher
        for p in teacher.parameters():
            p.requires_grad_(False)
        teacher.eval()
        for stage in self.variant.share:  # one module in both networks, the student's (trainable)
            for name in STAGES[stage]:
                setattr(teacher, name, getattr(model, name))
        self.teacher = teacher.to(device)
        self.student = model
        return _StudentStep(model)

    def loss(self, net: nn.Module, batch: dict[str, torch.Tensor], step: int):
        config, k = self.config, self.config.k
        full = None if self.lambda_sup == 0 else config.supervise
        rep = lambda t: t.repeat(k, *([1] * (t.dim() - 1)))
        pert = None
        metrics: dict[str, float] = {}
        if self.variant.feature or full == "perturbed":  # the counterparts are used
            rank = int(torch.distributed.get_rank()) if torch.distributed.is_initialized() else 0
            g = torch.Generator().manual_seed(int(np.random.SeedSequence([config.seed, step, rank]).generate_state(1)[0]))
            disp = torch.where(batch["valid"], batch["disp"], torch.full_like(batch["disp"], float("nan")))
            pert = perturb(config.perturb, rep(batch["left"]), rep(batch["right"]), rep(disp),
                           rep(batch["range_left"]), rep(batch["range_right"]), g, valid=rep(batch["valid"]))
            metrics.update({f"perturb/{name}": float(np.mean(rec["applied"])) for name, rec in pert.params.items()})
        with torch.autocast(batch["left"].device.type, dtype=torch.bfloat16, enabled=config.bf16):
            initial, predictions, feats = net(batch["left"], batch["right"], pert and pert.left,
                                              pert and pert.right, full)
        loss = batch["left"].new_zeros(())
        if self.variant.feature:
            with torch.no_grad():  # the teacher runs once per clean pair, not once per counterpart
                teacher_feats = self.teacher.features(batch["clean_left"], batch["clean_right"])
            l_feat = feature_loss(feats, teacher_feats, k, config.stage_weights, (pert.keep_left, pert.keep_right))
            loss = loss + config.lambda_feat * l_feat
            metrics["feat"] = float(l_feat.detach())
        if full is not None:
            target = ((batch["disp"], batch["valid"], batch["limits"]) if full == "underwater" else
                      (rep(batch["disp"]), pert.valid, rep(batch["limits"])))
            l_sup, sup = sequence_loss(initial, predictions, *target, config.loss_gamma, config.loss_gamma_adjusted,
                                       self.student.loss_weights)
            # The paper sums over the K counterparts: K times the unperturbed pair's term, or K times
            # the mean that sequence_loss takes over the counterparts.
            l_sup = k * l_sup
            loss = loss + self.lambda_sup * l_sup
            metrics.update(sup=float(l_sup.detach()), epe=sup["epe"], **{"1px": sup["1px"], "3px": sup["3px"]})
        if self.variant.l2:
            l2 = l2_to_teacher(self.student, self.teacher).to(loss.device)
            loss = loss + config.lambda_l2 * l2
            metrics["l2"] = float(l2.detach())
        metrics["loss"] = float(loss.detach())
        return loss, metrics


def distill(config: DistillConfig, resume: bool = False, progress: bool = True) -> dict[str, Any]:
    """Run a distillation; returns the trainer's summary."""
    return train(config, resume=resume, progress=progress, objective=DistillObjective)


def load_config(path: str | Path) -> DistillConfig:
    return DistillConfig.from_yaml(path)


__all__ = ["DistillConfig", "DistillObjective", "STAGES", "VARIANTS", "distill", "load_config"]
