"""Training: the loss, augmentation, configs, a short run with resume, and (slow) overfitting."""

import time

import pytest
import torch
import yaml

from aquastereo.cli import main
from aquastereo.errors import InputError
from aquastereo.stereo.augment import AugmentConfig, augment
from aquastereo.stereo.train import TrainConfig, loss_limits, sequence_loss, train


def test_sequence_loss_weights():
    gt = torch.full((1, 1, 4, 4), 10.0)
    valid = torch.ones_like(gt, dtype=torch.bool)
    limits = torch.full((1, 4), 1000.0)
    initial = [gt + 1.0, gt + 1.0, gt + 1.0]  # smooth-L1 of an error of 1 is 0.5
    preds = [gt + 2.0, gt + 1.0]
    loss, metrics = sequence_loss(initial, preds, gt, valid, limits, gamma=0.9)
    assert loss.item() == pytest.approx(0.5 * (1.0 + 0.5 + 0.2) + 0.9 * 2.0 + 1.0)
    assert metrics["epe"] == pytest.approx(1.0)
    # limits mask pixels per term: the GRU term sees nothing above its limit
    loss2, _ = sequence_loss(initial, preds, gt, valid, torch.tensor([[1000.0, 1000.0, 1000.0, 5.0]]))
    assert loss2.item() == pytest.approx(0.5 * 1.7)
    adjusted, _ = sequence_loss(initial, preds, gt, valid, limits, gamma=0.9, adjusted=True)
    assert adjusted.item() == pytest.approx(0.85 + 0.9 ** 15 * 2.0 + 1.0)


def _cfg(tmp_path, **extra):
    return TrainConfig.from_dict({"out": str(tmp_path / "run"), "train": ["procedural:64x96:2"],
                                  "model": {"preset": "small", "hidden_dim": 32, "train_iters": 2, "test_iters": 2,
                                            "context_channels": [16, 24, 32]},
                                  "steps": 2, "batch_size": 2, "crop": [64, 96], "workers": 0,
                                  "log_every": 1, "save_every": 1, **extra})


def test_train_config_rejects_unknown_fields(tmp_path):
    with pytest.raises(InputError, match="unknown fields: learning_rate"):
        TrainConfig.from_dict({"train": ["procedural:64x96:2"], "learning_rate": 1.0})
    with pytest.raises(InputError, match="model: unknown fields: depth"):
        TrainConfig.from_dict({"train": ["procedural:64x96:2"], "model": {"depth": 3}})
    with pytest.raises(InputError, match="augment: unknown fields: blur"):
        TrainConfig.from_dict({"train": ["procedural:64x96:2"], "augment": {"blur": 1}})
    with pytest.raises(InputError, match="multiples of 32"):
        TrainConfig.from_dict({"train": ["procedural:64x96:2"], "crop": [100, 100]})
    cfg = TrainConfig(train=["procedural:64x96:2"])
    assert (cfg.lr, cfg.weight_decay, cfg.pct_start, cfg.clip, cfg.crop) == (1e-4, 1e-5, 0.01, 1.0, (384, 736))
    assert loss_limits(cfg, "kitti15") == (192.0,) * 4 and loss_limits(cfg, "sceneflow") == (192, 384, 700, 700)


def test_a_field_of_the_wrong_kind_is_named():
    """issue 27: 'steps: many' names the field, not Python's comparison; a distill key misspelt comes first."""
    from aquastereo.distill.trainer import DistillConfig

    with pytest.raises(InputError, match="steps must be a whole number, got 'many'"):
        TrainConfig.from_dict({"train": ["procedural:64x96:2"], "steps": "many"})
    with pytest.raises(InputError, match="lr must be a number, got 'fast'"):
        TrainConfig.from_dict({"train": ["procedural:64x96:2"], "lr": "fast"})
    assert TrainConfig.from_dict({"train": ["procedural:64x96:2"], "lr": 1}).lr == 1
    with pytest.raises(InputError, match="unknown fields: techer"):
        DistillConfig.from_dict({"techer": "teacher.safetensors", "train": ["procedural:64x96:2"]})


def test_augment_keeps_geometry_consistent():
    g = torch.Generator().manual_seed(0)
    left, right = torch.rand(3, 80, 120), torch.rand(3, 80, 120)
    disp = torch.full((1, 80, 120), 4.0)
    disp[:, :5] = float("nan")
    cfg = AugmentConfig(min_scale=0.3, max_scale=0.3, stretch_prob=0.0)
    l2, r2, d2 = augment(cfg, left, right, disp, (64, 96), g)
    assert l2.shape == r2.shape == (3, 64, 96) and d2.shape == (1, 64, 96)
    finite = d2[torch.isfinite(d2)]
    assert torch.allclose(finite, torch.full_like(finite, 4.0 * 2 ** 0.3), atol=1e-4)  # scaled with x
    assert 0.0 <= l2.min() and l2.max() <= 1.0


def test_short_run_writes_checkpoints_and_resumes(tmp_path, capsys):
    cfg = _cfg(tmp_path)
    summary = train(cfg, progress=False)
    run = tmp_path / "run"
    assert summary["steps"] == 2
    for name in ("config.yaml", "last.safetensors", "last.yaml", "last.state.pt", "final.safetensors", "log.jsonl"):
        assert (run / name).is_file(), name
    saved = yaml.safe_load((run / "config.yaml").read_text())
    assert saved["model"]["backbone"] == "mobilenetv2_050" and saved["steps"] == 2
    path = tmp_path / "train.yaml"
    path.write_text(yaml.safe_dump({**cfg.to_dict(), "steps": 3}))
    assert main(["train", str(path), "--resume", "--no-progress"]) == 0
    assert "trained 3 steps" in capsys.readouterr().out
    assert yaml.safe_load((run / "last.yaml").read_text())["meta"]["step"] == 3
    path.write_text(yaml.safe_dump({**cfg.to_dict(), "out": str(tmp_path / "empty")}))
    assert main(["train", str(path), "--resume"]) == 2


class _Payload:
    """Unpickling this would create a file: the proof that code in a state file was run."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_resume_from_a_state_that_holds_code_is_refused_without_running_it(tmp_path, capsys):
    """issue 27, T1: one line naming the file, exit 2, and the payload never runs."""
    cfg = _cfg(tmp_path)
    train(cfg, progress=False)
    state = tmp_path / "run" / "last.state.pt"
    marker = tmp_path / "payload-ran"
    torch.save({"optimizer": _Payload(str(marker)), "scheduler": {}, "step": 1, "epoch": 0}, state)
    path = tmp_path / "train.yaml"
    path.write_text(yaml.safe_dump({**cfg.to_dict(), "steps": 3}))
    capsys.readouterr()
    assert main(["train", str(path), "--resume", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "last.state.pt" in err[0] and "not unpickled" in err[0] and "weights_only" not in err[0]
    assert not marker.exists()


@pytest.mark.slow
def test_small_preset_overfits_four_procedural_pairs():
    """EPE below 1 px within 200 steps (about 50 on this CPU, about 4 s a step with one thread)."""
    from aquastereo.sources.procedural import ProceduralSource
    from aquastereo.stereo.models import build_model

    torch.manual_seed(0)
    src = ProceduralSource(64, 128, 0)
    samples = [src.get(i) for i in range(4)]
    left = torch.stack([torch.from_numpy(s.left).permute(2, 0, 1) for s in samples])
    right = torch.stack([torch.from_numpy(s.right).permute(2, 0, 1) for s in samples])
    gt = torch.stack([torch.from_numpy(s.disparity)[None] for s in samples])
    valid = torch.isfinite(gt)
    model = build_model("small", pretrained=False)
    steps, lr = 200, 4e-4
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-5)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, lr, steps + 100, pct_start=0.01, cycle_momentum=False,
                                                anneal_strategy="linear")
    limits = torch.full((4, 4), 1e9)
    epe, t0 = float("inf"), time.perf_counter()
    for step in range(1, steps + 1):
        model.train()
        model.freeze_bn()
        initial, preds = model(left, right, all_predictions=True)
        loss, _ = sequence_loss(initial, preds, gt, valid, limits)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        if step % 25 == 0:
            model.eval()
            with torch.no_grad():
                epe = (model(left, right) - gt).abs()[valid].mean().item()
            if epe < 1.0:
                break
    print(f"overfit: EPE {epe:.3f} px after {step} steps, {time.perf_counter() - t0:.0f} s")
    assert epe < 1.0


def test_missing_dataset_is_refused_before_anything_is_written(tmp_path):
    from aquastereo.stereo.train import train

    out = tmp_path / "run"
    cfg = TrainConfig.from_dict({"train": [f"aquastereo:{tmp_path / 'no-such-dataset'}"], "out": str(out),
                                 "model": {"preset": "small"}, "steps": 1, "crop": [64, 96]})
    with pytest.raises(InputError, match="no-such-dataset"):
        train(cfg, progress=False)
    assert not out.exists()
