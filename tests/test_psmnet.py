"""PSMNet (a baseline the paper's tables name): size, shapes, regression, training and checkpoints."""

import pytest
import torch

from aquastereo.cli import main
from aquastereo.stereo.checkpoint import load_checkpoint, save_checkpoint
from aquastereo.stereo.models.build import build_model, count_parameters
from aquastereo.stereo.train import TrainConfig, loss_limits, sequence_loss


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_model("psmnet", pretrained=False)


def test_parameter_count_is_the_published_one(model):
    # Chang & Chen (2018) report 5.22 M parameters for the stacked-hourglass PSMNet
    assert round(count_parameters(model) / 1e6, 2) == 5.22


def test_shapes_and_range(model):
    x = torch.rand(1, 3, 50, 70)  # not a multiple of 32: padded inside, cropped back
    model.eval()
    with torch.no_grad():
        d = model(x, x.roll(3, -1))
    assert d.shape == (1, 1, 50, 70) and d.min() >= 0 and d.max() <= 191
    model.train()
    outputs, iterations = model(x, x)
    assert len(outputs) == 3 and iterations == [] and all(o.shape == (1, 1, 50, 70) for o in outputs)
    fl, fr = model.features(x, x)
    assert len(fl) == 1 and fl[0].shape == (1, 32, 16, 24)


def test_soft_argmin_of_a_peaked_cost(model):
    # a cost peaked at quarter-resolution plane k lands at full-resolution disparity 4k + 1.5
    # (align_corners=False maps full index i to quarter index (i + 0.5) / 4 - 0.5)
    planes = torch.arange(48, dtype=torch.float32).view(1, 1, 48, 1, 1)
    for k in (5, 20):
        cost = (-50.0 * (planes - k) ** 2).expand(1, 1, 48, 4, 6)
        d = model._regress(cost, (16, 24))
        assert torch.allclose(d, torch.full_like(d, 4 * k + 1.5), atol=0.05)


def test_loss_uses_the_papers_weights_and_limits():
    gt = torch.full((1, 1, 4, 4), 100.0)
    valid = torch.ones_like(gt, dtype=torch.bool)
    outs = [gt + 1.0, gt + 1.0, gt + 1.0]  # smooth-L1 of 1 is 0.5
    cfg = TrainConfig.from_dict({"train": ["procedural:64x96:1"], "model": {"preset": "psmnet"}})
    limits = torch.tensor([loss_limits(cfg, "sceneflow")])
    assert limits.tolist() == [[192.0] * 4]
    loss, metrics = sequence_loss(outs, [], gt, valid, limits, weights=(0.5, 0.7, 1.0))
    assert loss.item() == pytest.approx(0.5 * (0.5 + 0.7 + 1.0)) and metrics["epe"] == pytest.approx(1.0)


def test_trains_saves_and_loads(tmp_path, model, capsys):
    cfg = tmp_path / "t.yaml"
    cfg.write_text(f"out: {tmp_path / 'run'}\nmodel: {{preset: psmnet}}\ntrain: ['procedural:64x96:2']\n"
                   "steps: 2\nbatch_size: 1\ncrop: [64, 96]\nworkers: 0\nlog_every: 1\nsave_every: 100\n")
    assert main(["train", str(cfg), "--no-progress"]) == 0
    assert "trained 2 steps" in capsys.readouterr().out
    loaded, doc = load_checkpoint(tmp_path / "run" / "final.safetensors")
    assert doc["model"]["variant"] == "psmnet"
    path, _ = save_checkpoint(tmp_path / "m", model)
    again, _ = load_checkpoint(path)
    x = torch.rand(1, 3, 64, 96)
    model.eval()
    with torch.no_grad():
        assert torch.equal(again(x, x), model(x, x))
    assert main(["info", "--model", "psmnet"]) == 0
    assert "5,224,768" in capsys.readouterr().out
