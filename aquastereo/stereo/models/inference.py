"""Running a matcher on numpy pairs, and the checkpoint hook of the evaluation harness."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch
from torch import nn

from ...errors import InputError
from ..interface import Method, Prediction
from .build import count_parameters


def pick_device(name: str = "auto") -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise InputError(f"device {name} requested but no CUDA device is available")
    try:
        return torch.device(name)
    except RuntimeError:
        raise InputError(f"unknown device {name!r}: use auto, cpu or cuda[:N]") from None


AMP = {"bf16": torch.bfloat16, "fp16": torch.float16}


class Matcher:
    """A model in eval mode with numpy in and out.

    ``matcher(left, right)``: H x W x 3 display sRGB float in [0, 1] each ->
    H x W float32 left disparity. :meth:`batch` runs same-sized pairs together.
    ``amp``: None (float32), "bf16" or "fp16": autocast the forward to that type
    (bf16 on a CPU with AMX / AVX512-BF16: IGEV++ at 384 x 736 runs ~1.7x
    faster; the disparity then differs from float32's by a few hundredths of a
    pixel on average). fp16 needs CUDA.
    ``compile``: compile the GRU update (where the time goes, one graph run every
    iteration) with ``torch.compile`` (Inductor, weights frozen in; on the CPU
    it needs a C++ compiler). The first pair of each size pays the compile.
    """

    def __init__(self, model: nn.Module, device: str | torch.device = "cpu", iters: int | None = None,
                 amp: str | None = None, compile: bool = False) -> None:
        self.device = torch.device(device)
        if amp is not None and amp not in AMP:
            raise InputError(f"unknown amp {amp!r}: use bf16 or fp16 (or leave it out for float32)")
        if amp == "fp16" and self.device.type != "cuda":
            raise InputError("--amp fp16 needs a CUDA device (on the CPU use --amp bf16)")
        self.amp = amp
        self.model = model.to(self.device).eval()
        self.iters = iters or model.config.test_iters
        if compile:
            compile_update(self.model, self.device)

    @staticmethod
    def _tensor(images: Sequence[np.ndarray]) -> torch.Tensor:
        arr = np.stack([np.asarray(im, dtype=np.float32) for im in images])
        if arr.ndim != 4 or arr.shape[-1] != 3:
            raise InputError(f"expected H x W x 3 images, got shape {arr.shape[1:]}")
        return torch.from_numpy(np.clip(arr, 0.0, 1.0)).permute(0, 3, 1, 2).contiguous()

    def batch(self, lefts: Sequence[np.ndarray], rights: Sequence[np.ndarray]) -> list[np.ndarray]:
        shapes = {np.shape(im) for im in list(lefts) + list(rights)}
        if len(shapes) != 1:
            raise InputError(f"images in a batch differ in size: {sorted(shapes)}")
        with torch.no_grad():
            left = self._tensor(lefts).to(self.device)
            right = self._tensor(rights).to(self.device)
            with torch.autocast(self.device.type, dtype=AMP.get(self.amp, torch.bfloat16), enabled=self.amp is not None):
                disp = self.model(left, right, iters=self.iters, all_predictions=False)
        return [d[0].float().cpu().numpy().astype(np.float32) for d in disp]

    def __call__(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        if np.shape(left) != np.shape(right):
            raise InputError(f"left and right images differ in size: {np.shape(left)} vs {np.shape(right)}")
        return self.batch([left], [right])[0]


def compile_update(model: nn.Module, device: torch.device) -> None:
    """Put a compiled ``model.update`` (the iterative update block) in place, for inference.

    Inductor with ``freezing`` (the weights become constants, so its CPU
    convolutions run on prepacked weights); one graph per input size and per
    update kind (with or without the upsampling mask), no dynamic shapes.
    """
    import shutil

    update = getattr(model, "update", None)
    if not isinstance(update, nn.Module):
        raise InputError(f"--compile: {type(model).__name__} has no iterative update block to compile")
    if device.type == "cpu" and not any(shutil.which(c) for c in ("g++", "c++", "clang++")):
        raise InputError("--compile on the CPU needs a C++ compiler (g++: apt-get install g++), or drop --compile")
    model.update = torch.compile(update, dynamic=False, options={"freezing": True})


class CheckpointMethod(Method):
    """A matcher checkpoint as an evaluation method (``aquastereo evaluate --method CKPT``)."""

    def __init__(self, path: str | Path, device: str = "auto", iters: int | None = None) -> None:
        from ..checkpoint import load_checkpoint

        self.path = Path(path)
        model, self.doc = load_checkpoint(self.path, pick_device(device))
        self.matcher = Matcher(model, model_device(model), iters)
        self.name = f"checkpoint:{self.path.stem}"

    def predict(self, sample) -> Prediction:
        return Prediction(self.matcher(sample.left, sample.right), {"iters": self.matcher.iters})

    def to_dict(self) -> dict[str, Any]:
        model = self.matcher.model
        return {"name": self.name, "checkpoint": str(self.path), "variant": model.config.variant,
                "iters": self.matcher.iters, "parameters": count_parameters(model),
                "device": str(self.matcher.device), "meta": self.doc.get("meta", {})}


def model_device(model: nn.Module) -> torch.device:
    return next(model.parameters()).device


def load_method(path: str | Path) -> Method:
    """The hook :func:`aquastereo.stereo.methods.open_method` calls for a checkpoint file."""
    return CheckpointMethod(path)


def load_for_inference(path: str | Path, device: str = "auto", iters: int | None = None,
                       amp: str | None = None, compile: bool = False) -> Callable:
    """``f(left, right) -> disparity`` (numpy, H x W x 3 sRGB floats -> H x W float32) from a checkpoint."""
    from ..checkpoint import load_checkpoint

    model, _ = load_checkpoint(path, pick_device(device))
    return Matcher(model, model_device(model), iters, amp, compile)
