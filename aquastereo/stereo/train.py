"""``aquastereo train CONFIG.yaml``: the IGEV++ training recipe, single process or DDP under torchrun.

Recipe (IGEV++'s reference): AdamW (lr 1e-4, weight decay 1e-5), OneCycle
(warm-up 1 %, linear annealing, over ``steps + 100``), gradient clipping at
1.0, frozen BatchNorm, crops of 384 x 736, optional bf16 autocast. The loss
is smooth-L1 on the three initial disparities (weights 1.0 / 0.5 / 0.2) plus
L1 on every GRU prediction weighted ``gamma^(N - i - 1)`` (``loss_gamma_adjusted``
uses the reference code's ``gamma^(15 / (N - 1))`` instead). Pixels count when
their ground truth is known and below a per-dataset limit (the reference's:
192 px for all terms on KITTI and ETH3D; 192 / 384 / 700 px for the three
initial disparities and 700 px for the GRU terms elsewhere), scaled by
``max_disp / 768`` for smaller models, or ``loss_max_disp`` when given.

Outputs in ``out``: ``config.yaml`` (the resolved config), ``last.safetensors``
+ ``last.yaml`` + ``last.state.pt`` (optimiser, schedule and step, for
``--resume``), ``step_N.safetensors`` every ``save_every`` steps,
``final.safetensors``, ``log.jsonl`` and TensorBoard events (rank 0).

Training data: dataset specs as ``aquastereo evaluate`` takes them
(``aquastereo:DIR``, ``sceneflow:ROOT``, ...), or ``procedural:HxW:N`` (N
procedural pairs with exact disparity, for smoke tests and overfitting).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
import yaml

from ..errors import InputError
from .augment import AugmentConfig, augment
from .interface import Method, Prediction
from .models.config import ModelConfig

_SHORT_RANGE_DATASETS = ("kitti12", "kitti15", "kitti", "eth3d")


@dataclass
class TrainConfig:
    """A training run. ``model`` is a :class:`ModelConfig` mapping (``preset: NAME`` allowed)."""

    kind: ClassVar[str] = "train config"  # how messages name a file of this config

    out: str = "runs/train"
    model: ModelConfig = field(default_factory=ModelConfig)
    train: list[str] = field(default_factory=list)
    dataset_config: str | None = None
    val: list[str] = field(default_factory=list)
    val_every: int = 10000
    val_limit: int | None = 50
    val_protocol: str | None = None
    steps: int = 200000
    batch_size: int = 8
    lr: float = 1e-4
    weight_decay: float = 1e-5
    pct_start: float = 0.01
    clip: float = 1.0
    crop: tuple[int, int] = (384, 736)
    bf16: bool = False
    freeze_bn: bool = True
    loss_gamma: float = 0.9
    loss_gamma_adjusted: bool = False
    loss_max_disp: tuple[float, float, float, float] | None = None
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    workers: int = 2
    seed: int = 0
    device: str = "auto"
    log_every: int = 100
    save_every: int = 5000
    init_checkpoint: str | None = None

    def __post_init__(self) -> None:
        self.crop = tuple(self.crop)
        if self.loss_max_disp is not None:
            self.loss_max_disp = tuple(self.loss_max_disp)
            if len(self.loss_max_disp) != 4:
                raise InputError("train config: loss_max_disp has 4 entries (three initial disparities, GRU)")
        if len(self.crop) != 2 or self.crop[0] % 32 or self.crop[1] % 32 or min(self.crop) <= 0:
            raise InputError(f"train config: crop must be [H, W], multiples of 32, got {list(self.crop)}")
        for name in ("steps", "batch_size", "log_every", "save_every", "val_every"):
            if getattr(self, name) < 1:
                raise InputError(f"train config: {name} must be positive, got {getattr(self, name)}")
        if not self.train:
            raise InputError("train config: 'train' lists no dataset (e.g. [aquastereo:DIR] or [procedural:96x128:4])")

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["model"] = self.model.to_dict()

        def lists(v):
            return [lists(x) for x in v] if isinstance(v, (list, tuple)) else ({k: lists(x) for k, x in v.items()} if isinstance(v, dict) else v)
        return lists(d)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "train config") -> "TrainConfig":
        if not isinstance(data, dict):
            raise InputError(f"{where}: expected a mapping of fields")
        data = dict(data)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(f"{where}: unknown fields: {', '.join(unknown)} (known: {', '.join(sorted(known))})")
        model = data.pop("model", None)
        data["model"] = model if isinstance(model, ModelConfig) else ModelConfig.from_dict(model, f"{where}: model")
        aug = data.pop("augment", None) or {}
        if isinstance(aug, dict):
            aknown = {f.name for f in dataclasses.fields(AugmentConfig)}
            bad = sorted(set(aug) - aknown)
            if bad:
                raise InputError(f"{where}: augment: unknown fields: {', '.join(bad)} (known: {', '.join(sorted(aknown))})")
            aug = AugmentConfig(**aug)
        data["augment"] = aug
        for key in ("train", "val"):
            if isinstance(data.get(key), str):
                data[key] = [data[key]]
        for f in dataclasses.fields(cls):  # a number given as something else is named, field and value
            default, value = f.default, data.get(f.name)
            if (f.name not in data or value is None or isinstance(default, bool)
                    or not isinstance(default, (int, float))):
                continue
            whole = isinstance(default, int)
            if isinstance(value, bool) or not isinstance(value, int if whole else (int, float)):
                raise InputError(f"{where}: {f.name} must be a {'whole ' if whole else ''}number, got {value!r}")
        try:
            return cls(**data)
        except TypeError as exc:
            raise InputError(f"{where}: {exc}") from None

    @classmethod
    def from_yaml(cls, path: str | Path) -> "TrainConfig":
        path = Path(path)
        if not path.is_file():
            raise InputError(f"{cls.kind} not found: {path}")
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as exc:
            raise InputError(f"{path}: not valid YAML: {str(exc).splitlines()[0]}") from None
        return cls.from_dict(data, where=str(path))


# --- data ---------------------------------------------------------------------------------


class _ProceduralSet:
    def __init__(self, spec: str, seed: int) -> None:
        from ..sources.procedural import ProceduralSource

        try:
            _, size, *rest = spec.split(":")
            h, w = (int(v) for v in size.lower().split("x"))
            self.n = int(rest[0]) if rest else 8
        except ValueError:
            raise InputError(f"bad training spec {spec!r}: use procedural:HxW:N") from None
        self.source, self.name = ProceduralSource(h, w, seed), "procedural"

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int):
        return self.source.get(i)


def open_training_set(spec: str, dataset_config: str | None, seed: int):
    """A dataset for a spec (see the module docstring): ``len()`` and ``[i] -> StereoSample``."""
    if spec.startswith("procedural:"):
        return _ProceduralSet(spec, seed)
    from .datasets import open_dataset

    return open_dataset(spec, config=dataset_config)


def loss_limits(config: TrainConfig, family: str) -> tuple[float, float, float, float]:
    """Largest ground-truth disparity counted by each loss term (3 initial, GRU) for a dataset family."""
    if config.loss_max_disp is not None:
        return config.loss_max_disp
    if config.model.variant in ("psmnet", "stereobase"):  # their papers': every output counts pixels below max_disp
        return (float(config.model.max_disp),) * 4
    scale = config.model.max_disp / 768.0
    base = (192.0,) * 4 if family in _SHORT_RANGE_DATASETS else (192.0, 384.0, 700.0, 700.0)
    return tuple(v * scale for v in base)


class PairDataset(torch.utils.data.Dataset):
    """Training samples: augmented crops as tensors, with per-sample loss limits."""

    def __init__(self, config: TrainConfig) -> None:
        self.config = config
        self.sets, self.items, self.records = [], [], []
        for spec in config.train:
            ds = open_training_set(spec, config.dataset_config, config.seed)
            if len(ds) == 0:
                raise InputError(f"training dataset {spec} is empty")
            # what was trained on, with which pixels counted (a store's "mask": valid and observable, or valid)
            self.records.append(ds.to_dict() if hasattr(ds, "to_dict") else {"spec": spec, "size": len(ds)})
            family = spec.split(":", 1)[0]
            self.sets.append((ds, loss_limits(config, family)))
            self.items += [(len(self.sets) - 1, i) for i in range(len(ds))]
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        s, i = self.items[k]
        ds, limits = self.sets[s]
        sample = ds[i]
        g = torch.Generator().manual_seed(int(np.random.SeedSequence([self.config.seed, self.epoch, k]).generate_state(1)[0]))
        to_t = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32)).permute(2, 0, 1)
        disp = torch.from_numpy(np.asarray(sample.disparity, dtype=np.float32))[None]
        if sample.valid is not None:
            disp = torch.where(torch.from_numpy(sample.valid)[None], disp, torch.tensor(float("nan")))
        left, right, disp = augment(self.config.augment, to_t(sample.left), to_t(sample.right), disp,
                                    self.config.crop, g)
        valid = torch.isfinite(disp)
        return {"left": left, "right": right, "disp": torch.nan_to_num(disp, nan=0.0), "valid": valid,
                "limits": torch.tensor(limits, dtype=torch.float32)}


# --- loss ---------------------------------------------------------------------------------


def sequence_loss(initial: list[torch.Tensor], predictions: list[torch.Tensor], gt: torch.Tensor,
                  valid: torch.Tensor, limits: torch.Tensor, gamma: float = 0.9, adjusted: bool = False,
                  weights: tuple[float, ...] = (1.0, 0.5, 0.2)) -> tuple[torch.Tensor, dict[str, float]]:
    """The IGEV++ loss. Shapes: predictions and ``gt``/``valid`` ``B x 1 x H x W``, ``limits: B x 4``."""
    lim = limits.view(-1, 4, 1, 1)
    masks = [valid & (gt < lim[:, k:k + 1]) for k in range(4)]
    loss = gt.new_zeros(())
    for k, (pred, w) in enumerate(zip(initial, weights)):
        m = masks[min(k, 2)]
        if m.any():
            loss = loss + w * F.smooth_l1_loss(pred.float()[m], gt[m], reduction="mean")
    n = len(predictions)
    g = gamma ** (15 / (n - 1)) if adjusted and n > 1 else gamma
    m = masks[3]
    for i, pred in enumerate(predictions):
        if m.any():
            loss = loss + g ** (n - i - 1) * (pred.float() - gt).abs()[m].mean()
    with torch.no_grad():
        final = predictions[-1] if predictions else initial[-1]  # PSMNet has no iterations
        err = (final.float() - gt).abs()[m]
        metrics = {"loss": float(loss), "epe": float(err.mean()) if err.numel() else float("nan"),
                   "1px": float((err < 1).float().mean()) if err.numel() else float("nan"),
                   "3px": float((err < 3).float().mean()) if err.numel() else float("nan")}
    return loss, metrics


# --- what a step minimises ---------------------------------------------------------------


class SupervisedObjective:
    """Plain supervised training: the IGEV++ sequence loss on augmented pairs.

    The trainer (:func:`train`) owns the optimiser, schedule, DDP, logging and
    checkpoints; an objective says what data it reads, which module the
    trainer wraps (for DDP) and calls, and what one batch's loss is. Other
    objectives (e.g. :class:`aquastereo.distill.trainer.DistillObjective`)
    reuse the same loop.
    """

    find_unused_parameters = False

    def __init__(self, config: TrainConfig) -> None:
        self.config = config

    def prepare(self, model: torch.nn.Module) -> None:
        """Called on the freshly built model, before any weights are loaded into it."""

    def dataset(self) -> torch.utils.data.Dataset:
        return PairDataset(self.config)

    def network(self, model: torch.nn.Module, device: torch.device) -> torch.nn.Module:
        self.model = model
        return model

    def loss(self, net: torch.nn.Module, batch: dict[str, torch.Tensor], step: int):
        config = self.config
        with torch.autocast(batch["left"].device.type, dtype=torch.bfloat16, enabled=config.bf16):
            initial, predictions = net(batch["left"], batch["right"], all_predictions=True)
        return sequence_loss(initial, predictions, batch["disp"], batch["valid"], batch["limits"],
                             config.loss_gamma, config.loss_gamma_adjusted, self.model.loss_weights)


# --- the loop -----------------------------------------------------------------------------


class _LiveMethod(Method):
    """The model being trained, as an evaluation method."""

    name = "training"

    def __init__(self, model, device) -> None:
        from .models.inference import Matcher

        self.matcher = Matcher(model, device)

    def predict(self, sample) -> Prediction:
        return Prediction(self.matcher(sample.left, sample.right))


def _distributed() -> tuple[int, int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return world, int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0"))


class _Logger:
    def __init__(self, out: Path, enabled: bool) -> None:
        self.enabled, self.writer = enabled, None
        self.path = out / "log.jsonl"
        if enabled:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.writer = SummaryWriter(str(out / "tensorboard"))
            except ImportError:  # tensorboard not installed: log.jsonl only
                self.writer = None

    def log(self, step: int, values: dict[str, float]) -> None:
        if not self.enabled:
            return
        with self.path.open("a") as f:
            f.write(json.dumps({"step": step, **values}) + "\n")
        if self.writer is not None:
            for k, v in values.items():
                if isinstance(v, (int, float)) and math.isfinite(v):
                    self.writer.add_scalar(k, v, step)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def train(config: TrainConfig, resume: bool = False, progress: bool = True,
          objective: Any = None) -> dict[str, Any]:
    """Run the training ``config`` describes; returns a summary (steps, final metrics, paths).

    ``objective`` (default :class:`SupervisedObjective`) supplies the data and
    the loss; it is built with the resolved config.
    """
    from tqdm import tqdm

    run = _Run(config, resume, objective)
    bar = tqdm(total=run.config.steps, initial=run.step, desc="train", unit="step",
               disable=not (progress and run.main), dynamic_ncols=True)
    try:
        while run.step < run.config.steps:
            run.epoch_of_steps(bar)
    finally:
        bar.close()  # the bar's line ends before any message that follows
    return run.finish()


class _Run:
    """One training run: the model, its data, optimiser and schedule, the step count, and the writing of
    checkpoints and logs (rank 0 only)."""

    def __init__(self, config: TrainConfig, resume: bool, objective: Any) -> None:
        from .checkpoint import load_weights_into
        from .models.build import build_model

        self.world, self.rank, self.device = _start(config)
        self.out = out = Path(config.out)
        self.main = self.rank == 0
        self.state_path = out / "last.state.pt"
        if resume and not self.state_path.is_file():
            raise InputError(f"--resume: no previous run in {out} (expected {self.state_path} and last.safetensors)")
        torch.manual_seed(config.seed + self.rank)

        self.model = model = build_model(config.model, pretrained=not resume)
        self.config = config = dataclasses.replace(config, model=model.config)  # resolved (dino registers, backbones)
        self.objective = objective = (objective or SupervisedObjective)(config)
        objective.prepare(model)
        if config.init_checkpoint and not resume:
            load_weights_into(model, config.init_checkpoint)
        if resume:
            load_weights_into(model, out / "last.safetensors")
        model.to(self.device)
        self.data = objective.dataset()  # a missing or empty dataset is refused before anything is written
        step_net = objective.network(model, self.device)
        if self.main:
            out.mkdir(parents=True, exist_ok=True)
            (out / "config.yaml").write_text(yaml.safe_dump(config.to_dict(), sort_keys=False))
        self.loader, self.sampler = _loader(self.data, config, self.world, self.device)
        self.params, self.optimizer, self.scheduler = _optimiser(model, config)
        self.step, self.epoch = 0, 0
        if resume:
            try:
                state = torch.load(self.state_path, map_location="cpu", weights_only=True)
                if not isinstance(state, dict) or not {"optimizer", "scheduler", "step", "epoch"} <= set(state):
                    raise ValueError("not a training state written by aquastereo train")
            except Exception as exc:  # noqa: BLE001 - torch raises many types for a damaged or foreign file
                why = ("it holds Python objects besides tensors, which are not unpickled here (loading them could run "
                       "code)" if "Weights only load failed" in str(exc) else (str(exc).splitlines() or ["damaged"])[0])
                raise InputError(f"cannot resume from {self.state_path}: {why}; start again without --resume "
                                 "into another --out") from None
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
            self.step, self.epoch = int(state["step"]), int(state["epoch"])
        self.net = step_net
        if self.world > 1:
            self.net = torch.nn.parallel.DistributedDataParallel(
                step_net, device_ids=[self.device.index] if self.device.type == "cuda" else None,
                find_unused_parameters=objective.find_unused_parameters)
        self.logger = _Logger(out, self.main)
        self.meter: dict[str, list[float]] = {}
        self.last_metrics: dict[str, float] = {}
        self.t0 = time.perf_counter()

    def epoch_of_steps(self, bar) -> None:
        """One pass over the loader, or fewer batches if the run's steps end within it."""
        self.data.epoch = self.epoch
        if self.sampler is not None:
            self.sampler.set_epoch(self.epoch)
        for batch in self.loader:
            metrics = self._update(batch)
            bar.update(1)
            bar.set_postfix(loss=f"{metrics['loss']:.3f}", epe=f"{metrics.get('epe', float('nan')):.3f}")
            self._after_step()
            if self.step >= self.config.steps:
                break
        self.epoch += 1

    def _update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """One optimiser step on a batch; its metrics are kept for the next log line."""
        config = self.config
        self.net.train()
        if config.freeze_bn:
            self.model.freeze_bn()
        batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        loss, metrics = self.objective.loss(self.net, batch, self.step)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.params, config.clip)
        self.optimizer.step()
        self.scheduler.step()
        self.step += 1
        for k, v in metrics.items():
            self.meter.setdefault(k, []).append(v)
        return metrics

    def _after_step(self) -> None:
        """Log, validate and save on their schedules."""
        config, step = self.config, self.step
        if step % config.log_every == 0 or step == config.steps:
            self.last_metrics = {k: float(np.nanmean(v)) for k, v in self.meter.items()}
            self.logger.log(step, {**{f"train/{k}": v for k, v in self.last_metrics.items()},
                                   "lr": self.scheduler.get_last_lr()[0], "time_s": time.perf_counter() - self.t0})
            self.meter = {}
        if config.val and step % config.val_every == 0 and self.main:
            self.logger.log(step, validate(self.model, config, self.device))
        if step % config.save_every == 0 or step == config.steps:
            self.save_state()
            if step % config.save_every == 0:
                self.save(f"step_{step}")

    def save(self, name: str) -> None:
        from .checkpoint import save_checkpoint

        if not self.main:
            return
        meta = {"step": self.step, "epoch": self.epoch, "metrics": self.last_metrics,
                "train_sets": getattr(self.data, "records", None)}
        save_checkpoint(self.out / name, self.model, train=self.config.to_dict(), meta=meta)

    def save_state(self) -> None:
        """``last`` and the optimiser, schedule and step beside it (written aside, then moved in)."""
        if self.main:
            self.save("last")
            tmp = self.out / "last.state.pt.tmp"
            torch.save({"optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(),
                        "step": self.step, "epoch": self.epoch}, tmp)
            os.replace(tmp, self.state_path)

    def finish(self) -> dict[str, Any]:
        self.save("final")
        self.logger.close()
        if self.world > 1:
            import torch.distributed as dist

            dist.destroy_process_group()
        return {"steps": self.step, "rank": self.rank, "metrics": self.last_metrics,
                "seconds": time.perf_counter() - self.t0, "out": str(self.out),
                "final": str(self.out / "final.safetensors")}


def _start(config: TrainConfig):
    """(world size, rank, device): joins the process group when launched by torchrun."""
    from .models.inference import pick_device

    world, rank, local_rank = _distributed()
    if world == 1:
        return world, rank, pick_device(config.device)
    import torch.distributed as dist

    dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    device = torch.device(f"cuda:{local_rank}") if torch.cuda.is_available() else torch.device("cpu")
    if device.type == "cuda":
        torch.cuda.set_device(device)
    return world, rank, device


def _loader(data, config: TrainConfig, world: int, device):
    """The seeded data loader (sharded across ranks when distributed) and its sampler (None on one process)."""
    sampler = None
    if world > 1:
        sampler = torch.utils.data.distributed.DistributedSampler(data, shuffle=True, seed=config.seed)
    loader_gen = torch.Generator().manual_seed(config.seed)
    loader = torch.utils.data.DataLoader(data, batch_size=config.batch_size, shuffle=sampler is None,
                                         sampler=sampler, num_workers=config.workers,
                                         drop_last=len(data) >= config.batch_size,
                                         pin_memory=device.type == "cuda", generator=loader_gen,
                                         persistent_workers=False)
    return loader, sampler


def _optimiser(model, config: TrainConfig):
    """The trainable parameters, AdamW and IGEV++'s one-cycle linear schedule."""
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=config.lr, weight_decay=config.weight_decay, eps=1e-8)
    scheduler = torch.optim.lr_scheduler.OneCycleLR(optimizer, config.lr, config.steps + 100,
                                                    pct_start=config.pct_start, cycle_momentum=False,
                                                    anneal_strategy="linear")
    return params, optimizer, scheduler


def validate(model, config: TrainConfig, device) -> dict[str, float]:
    """EPE and the protocol's outlier rate (D1, bad-2.0, ...) on each validation dataset, through the harness."""
    from .evaluate import evaluate
    from .protocols import get_protocol

    results = {}
    was_training = model.training
    for spec in config.val:
        ds = open_training_set(spec, config.dataset_config, config.seed)
        if not hasattr(ds, "default_protocol"):
            raise InputError(f"validation needs a registered dataset, got {spec}")
        protocol = get_protocol(config.val_protocol or ds.default_protocol)
        result, _ = evaluate(_LiveMethod(model, device), ds, protocol, limit=config.val_limit, progress=False)
        name = spec.split(':')[0]
        results[f"val/{name}/epe"] = result["total"]["epe"]
        results[f"val/{name}/{protocol.outlier_key}"] = result["total"][protocol.outlier_key]  # d1, bad2.0, ...
    model.train(was_training)
    return results
