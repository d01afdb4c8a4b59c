"""Does self-distillation help on a CPU budget? Teacher, distilled student and a supervised-only student.

All in one process, on this machine:

1. ``generate`` two stores of procedural pairs rendered underwater (analytic renderer,
   several Jerlov types): a training store and a held-out store of other geometry
   (another seed);
2. a teacher (``small`` preset) trained on the training store's *clean* pairs
   (``aquastereo-clean:DIR``);
3. the student distilled from it (variant ``supervised``: L_feat + 0.2 K L_sup, K
   perturbed counterparts) and, with the same budget (steps, batch, lr, start from
   the teacher), a supervised-only student (variant ``none``);
4. all three evaluated with the evaluation harness (protocol ``all-pixels``, KITTI's D1) on the
   held-out underwater pairs, and on the held-out clean pairs.

Also timed, each against its baseline in the same process: perturbation throughput
at 384 x 736 (one batched call against a loop over single pairs), and one
distillation step against one plain supervised step of the same model and crop.

    python benchmarks/distill_small.py [--train-pairs 48] [--test-pairs 12] [--teacher-steps 300] [--steps 150]

Writes benchmarks/results/distill_small.{json,md,png} and a sheet of perturbed
examples (distill_perturb_examples.png); the last line printed is the JSON summary.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("PYTHONWARNINGS", "ignore")

import numpy as np
import torch

from aquastereo.cli import main as cli

RESULTS = Path(__file__).resolve().parent / "results"


def generate(out: Path, num: int, seed: int, size: str, waters: list[str]) -> None:
    per = max(1, num // len(waters))
    rc = cli(["generate", "--out", str(out), "--source", f"procedural:{size}", "--renderer", "analytic",
              "--num", str(per), "--seed", str(seed), "--sweep", f"water={','.join(waters)}"])
    if rc != 0:
        raise SystemExit(f"generate {out} failed (exit {rc})")


def evaluate_checkpoint(path: Path, spec: str) -> dict:
    from aquastereo.stereo.datasets import open_dataset
    from aquastereo.stereo.evaluate import evaluate
    from aquastereo.stereo.methods import open_method
    from aquastereo.stereo.protocols import get_protocol

    result, timing = evaluate(open_method(str(path)), open_dataset(spec), get_protocol("all-pixels"), progress=False)
    return {"epe": result["total"]["epe"], "d1": result["total"]["d1"], "pairs": result["total"]["n"]}


def perturb_throughput(reps: int = 3, b: int = 4, h: int = 384, w: int = 736) -> dict:
    from aquastereo.distill.perturb import PerturbConfig, perturb, OPS

    cfg = PerturbConfig.from_dict({n: {"p": 1.0} for n in OPS})
    g = torch.Generator().manual_seed(0)
    left, right = torch.rand(b, 3, h, w, generator=g), torch.rand(b, 3, h, w, generator=g)
    disp = torch.full((b, 1, h, w), 20.0)
    depth = 1 + 5 * torch.rand(b, 1, h, w, generator=g)

    def batched():
        perturb(cfg, left, right, disp, depth, depth, torch.Generator().manual_seed(1))

    def looped():
        for i in range(b):
            s = slice(i, i + 1)
            perturb(cfg, left[s], right[s], disp[s], depth[s], depth[s], torch.Generator().manual_seed(1))

    batched(), looped()  # warm-up
    times = {}
    for name, fn in (("batched", batched), ("loop", looped)):
        t0 = time.perf_counter()
        for _ in range(reps):
            fn()
        times[name] = (time.perf_counter() - t0) / reps
    return {"size": f"{h}x{w}", "batch": b, "batched_pairs_per_s": b / times["batched"],
            "loop_pairs_per_s": b / times["loop"], "speedup": times["loop"] / times["batched"]}


def step_times(train_root: Path, teacher: Path, crop: tuple[int, int], k: int, reps: int = 4) -> dict:
    """One distillation step against one plain supervised step, same model, crop and batch."""
    from aquastereo.distill.trainer import DistillConfig, DistillObjective
    from aquastereo.stereo.checkpoint import load_weights_into
    from aquastereo.stereo.models.build import build_model

    cfg = DistillConfig.from_dict({"out": "unused", "teacher": str(teacher), "train": [f"aquastereo:{train_root}"],
                                   "k": k, "crop": list(crop), "batch_size": 4, "steps": 1, "workers": 0})
    objective = DistillObjective(cfg)
    model = build_model(cfg.model, pretrained=False)
    objective.prepare(model)
    load_weights_into(model, teacher)
    net = objective.network(model, torch.device("cpu"))
    data = objective.dataset()
    batch = torch.utils.data.default_collate([data[i % len(data)] for i in range(4)])
    params = [p for p in model.parameters() if p.requires_grad]

    def distill_step(i):
        loss, _ = objective.loss(net, batch, i)
        model.zero_grad(set_to_none=True)
        loss.backward()

    def plain_step(i):
        initial, preds = model(batch["left"], batch["right"], all_predictions=True)
        from aquastereo.stereo.train import sequence_loss

        loss, _ = sequence_loss(initial, preds, batch["disp"], batch["valid"], batch["limits"])
        model.zero_grad(set_to_none=True)
        loss.backward()

    net.train()
    model.freeze_bn()
    out = {}
    for name, fn in (("plain", plain_step), ("distill", distill_step), ("plain2", plain_step)):
        fn(0)
        t0 = time.perf_counter()
        for i in range(reps):
            fn(i + 1)
        out[name] = (time.perf_counter() - t0) / reps
    plain = min(out["plain"], out["plain2"])
    return {"plain_step_s": plain, "distill_step_s": out["distill"], "ratio": out["distill"] / plain, "k": k,
            "crop": list(crop), "batch": 4, "params": sum(p.numel() for p in params)}


def examples_sheet(train_root: Path, path: Path, k: int = 4) -> None:
    from PIL import Image

    from aquastereo.distill.data import GeometryPairs
    from aquastereo.distill.perturb import PerturbConfig, perturb

    data = GeometryPairs([f"aquastereo:{train_root}"], (96, 128))
    rows = []
    for i in sorted({0, len(data) // 3, 2 * len(data) // 3}):  # spread over the store: other geometry, other water
        item = data[i]
        rep = lambda t: t[None].repeat(k, *([1] * t.dim()))
        disp = torch.where(item["valid"], item["disp"], torch.tensor(float("nan")))
        out = perturb(PerturbConfig(), rep(item["left"]), rep(item["right"]), rep(disp), rep(item["range_left"]),
                      rep(item["range_right"]), torch.Generator().manual_seed(i))
        tiles = [item["clean_left"], item["left"]] + [out.left[j] for j in range(k)]
        rows.append(torch.cat(tiles, 2))
    sheet = (torch.cat(rows, 1).permute(1, 2, 0).numpy() * 255).round().clip(0, 255).astype(np.uint8)
    Image.fromarray(sheet).save(path)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--train-pairs", type=int, default=48)
    p.add_argument("--test-pairs", type=int, default=12)
    p.add_argument("--size", default="96x128")
    p.add_argument("--crop", default="64x96")
    p.add_argument("--waters", default="II,1C,3C")
    p.add_argument("--teacher-steps", type=int, default=300)
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--k", type=int, default=2)
    p.add_argument("--lr", type=float, default=2e-4)
    p.add_argument("--work", default=None, help="keep the stores and runs here (default: a temporary folder)")
    args = p.parse_args()
    torch.set_num_threads(min(2, os.cpu_count() or 1))
    from aquastereo.distill.trainer import DistillConfig, distill
    from aquastereo.stereo.train import TrainConfig, train

    crop = [int(v) for v in args.crop.split("x")]
    waters = args.waters.split(",")
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="distill-small-"))
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    timings = {}
    if not (work / "train" / "manifest.jsonl").is_file():
        generate(work / "train", args.train_pairs, 11, args.size, waters)
    if not (work / "test" / "manifest.jsonl").is_file():
        generate(work / "test", args.test_pairs, 97, args.size, waters)
    timings["generate_s"] = time.perf_counter() - t0
    n_train = sum(1 for _ in open(work / "train" / "manifest.jsonl"))
    n_test = sum(1 for _ in open(work / "test" / "manifest.jsonl"))

    common = {"batch_size": 4, "crop": crop, "workers": 0, "log_every": 25, "save_every": 10 ** 6, "seed": 0}
    teacher = work / "teacher" / "final.safetensors"
    if not teacher.is_file():
        t = time.perf_counter()
        train(TrainConfig.from_dict({"out": str(work / "teacher"), "model": {"preset": "small"},
                                     "train": [f"aquastereo-clean:{work / 'train'}"], "steps": args.teacher_steps,
                                     "lr": 4e-4, **common}), progress=False)
        timings["teacher_s"] = time.perf_counter() - t
    runs = {}
    for name, variant in (("student", "supervised"), ("supervised_only", "none")):
        runs[name] = work / name / "final.safetensors"
        if runs[name].is_file():  # a --work folder keeps finished runs: rerun only what is missing
            continue
        t = time.perf_counter()
        cfg = DistillConfig.from_dict({"out": str(work / name), "teacher": str(teacher), "variant": variant,
                                       "train": [f"aquastereo:{work / 'train'}"], "steps": args.steps, "k": args.k,
                                       "lr": args.lr, **common})
        distill(cfg, progress=False)
        timings[f"{name}_s"] = time.perf_counter() - t
    evals = {}
    for name, path in (("teacher", teacher), *runs.items()):
        evals[name] = {"underwater": evaluate_checkpoint(path, f"aquastereo:{work / 'test'}"),
                       "clean": evaluate_checkpoint(path, f"aquastereo-clean:{work / 'test'}")}
    speed = {"perturb": perturb_throughput(), "step": step_times(work / "train", teacher, tuple(crop), args.k)}
    RESULTS.mkdir(exist_ok=True)
    examples_sheet(work / "train", RESULTS / "distill_perturb_examples.png")

    summary = {"teacher_epe": evals["teacher"]["underwater"]["epe"], "student_epe": evals["student"]["underwater"]["epe"],
               "supervised_only_epe": evals["supervised_only"]["underwater"]["epe"],
               "teacher_d1": evals["teacher"]["underwater"]["d1"], "student_d1": evals["student"]["underwater"]["d1"],
               "supervised_only_d1": evals["supervised_only"]["underwater"]["d1"],
               "clean_epe": {k: v["clean"]["epe"] for k, v in evals.items()},
               "steps": args.steps, "teacher_steps": args.teacher_steps, "k": args.k, "pairs": n_train,
               "test_pairs": n_test, "size": args.size, "crop": crop, "waters": waters,
               "perturb_pairs_per_s_384x736": speed["perturb"]["batched_pairs_per_s"],
               "perturb_batched_over_loop": speed["perturb"]["speedup"],
               "distill_step_over_plain_step": speed["step"]["ratio"], "timings_s": timings,
               "machine": {"cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(),
                           "platform": platform.platform(), "torch": torch.__version__}}
    (RESULTS / "distill_small.json").write_text(json.dumps({"summary": summary, "evals": evals, "speed": speed},
                                                           indent=2) + "\n")
    lines = ["# Self-distillation on a CPU budget (benchmarks/distill_small.py)", "",
             f"Procedural pairs {args.size}, analytic renderer, water {', '.join(waters)}; {n_train} training pairs, "
             f"{n_test} held-out pairs of other geometry. Teacher: small preset, {args.teacher_steps} steps on the clean "
             f"pairs. Students: {args.steps} steps from the teacher, K = {args.k}, crop {crop[0]} x {crop[1]}, batch 4.", "",
             "| model | underwater EPE | underwater D1 % | clean EPE | clean D1 % |", "|---|---|---|---|---|"]
    for name in ("teacher", "student", "supervised_only"):
        e = evals[name]
        lines.append(f"| {name} | {e['underwater']['epe']:.3f} | {e['underwater']['d1']:.2f} | "
                     f"{e['clean']['epe']:.3f} | {e['clean']['d1']:.2f} |")
    pt, st = speed["perturb"], speed["step"]
    lines += ["", f"Perturbation, all six ops, 384 x 736, batch {pt['batch']}: {pt['batched_pairs_per_s']:.2f} pairs/s "
              f"batched, {pt['loop_pairs_per_s']:.2f} pairs/s looping over single pairs ({pt['speedup']:.2f}x).",
              f"One distillation step (K = {st['k']}) / one plain supervised step, crop {st['crop']}, batch 4: "
              f"{st['distill_step_s']:.2f} s / {st['plain_step_s']:.2f} s = {st['ratio']:.2f}.", ""]
    (RESULTS / "distill_small.md").write_text("\n".join(lines))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.2))
        names = ["teacher", "student", "supervised_only"]
        x = np.arange(3)
        ax.bar(x - 0.2, [evals[n]["underwater"]["epe"] for n in names], 0.4, label="held-out underwater")
        ax.bar(x + 0.2, [evals[n]["clean"]["epe"] for n in names], 0.4, label="held-out clean")
        ax.set_xticks(x, names)
        ax.set_ylabel("EPE (px)")
        ax.legend()
        ax.set_title(f"small preset, {args.steps} student steps, K={args.k}")
        fig.tight_layout()
        fig.savefig(RESULTS / "distill_small.png", dpi=120)
    except ImportError:
        pass
    print("\n".join(lines))
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
