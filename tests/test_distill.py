"""Self-distillation: the perturbation suite, the losses, the teacher-student step and the distill verb."""

import json
import math
import shutil

import numpy as np
import pytest
import torch
import yaml

from aquastereo.cli import main
from aquastereo.distill.data import GeometryPairs
from aquastereo.distill.losses import feature_loss, l2_to_teacher
from aquastereo.distill.perturb import OPS, PerturbConfig, hue_matrix, perturb, veil_colour
from aquastereo.distill.trainer import STAGES, DistillConfig, DistillObjective
from aquastereo.errors import InputError
from aquastereo.sample import Calibration
from aquastereo.stereo.checkpoint import load_checkpoint, save_checkpoint
from aquastereo.stereo.models.build import build_model

TINY = {"preset": "small", "hidden_dim": 32, "train_iters": 2, "test_iters": 2, "context_channels": [16, 24, 32]}


def only(name, **params):
    """A config with one op on (p = 1 unless given)."""
    return PerturbConfig.from_dict({n: ({"p": 1.0, **params} if n == name else False) for n in OPS})


def batch(b=2, h=32, w=48, seed=0, d=4.0):
    g = torch.Generator().manual_seed(seed)
    left, right = torch.rand(b, 3, h, w, generator=g), torch.rand(b, 3, h, w, generator=g)
    disp = torch.full((b, 1, h, w), d)
    depth = 1.0 + 4.0 * torch.rand(b, 1, h, w, generator=g)
    return left, right, disp, depth, depth.clone()


def run(config, seed=0, **kw):
    left, right, disp, dl, dr = batch(**kw)
    return perturb(config, left, right, disp, dl, dr, torch.Generator().manual_seed(seed)), (left, right, disp)


# --- perturbations ---------------------------------------------------------------------------


def test_all_ops_off_is_the_identity_and_each_op_on_changes_the_pair():
    out, (left, right, disp) = run(PerturbConfig.from_dict({n: False for n in OPS}))
    assert torch.equal(out.left, left) and torch.equal(out.right, right) and out.params == {}
    assert out.valid.all() and out.keep_left.all() and out.keep_right.all()
    for name in OPS:
        out, (left, right, _) = run(only(name))
        assert (out.left - left).abs().max() > 1e-3 or (out.right - right).abs().max() > 1e-3, name
        assert out.params[name]["applied"] == [True, True]


def test_geometry_preserving_ops_leave_disparity_and_validity_untouched(device):
    cfg = PerturbConfig.from_dict({"patch": False, **{n: {"p": 1.0} for n in OPS if n != "patch"}})
    left, right, disp, dl, dr = (t.to(device) for t in batch())
    disp[0, 0, :3] = float("nan")
    before = disp.clone()
    out = perturb(cfg, left, right, disp, dl, dr, torch.Generator().manual_seed(3))
    assert torch.equal(out.valid, torch.isfinite(before)) and out.keep_left.all() and out.keep_right.all()
    assert torch.equal(disp.isnan(), before.isnan()) and torch.equal(disp[~disp.isnan()], before[~before.isnan()])


def test_seeded_runs_repeat_stay_in_range_and_record_parameters_in_range():
    cfg = PerturbConfig.from_dict({n: {"p": 0.7} for n in OPS})
    a, _ = run(cfg, seed=5, b=4)
    b, _ = run(cfg, seed=5, b=4)
    c, _ = run(cfg, seed=6, b=4)
    assert torch.equal(a.left, b.left) and torch.equal(a.right, b.right) and a.params == b.params
    assert not torch.equal(a.left, c.left)
    for out in (a, c):
        for v in (out.left, out.right):
            assert v.min() >= 0 and v.max() <= 1
    defaults = PerturbConfig()
    for name, rec in a.params.items():
        op = getattr(defaults, name)
        for i, applied in enumerate(rec["applied"]):
            if name == "turbidity" and applied:
                assert op.beta[0] <= rec["beta"][i] <= op.beta[1] and op.veil_gain[0] <= rec["veil_gain"][i] <= op.veil_gain[1]
            if name == "turbidity" and not applied:
                assert rec["beta"][i] == 0.0 and rec["veil_gain"][i] == 1.0
            if name == "colour" and applied:
                assert all(op.gains[0] <= x <= op.gains[1] for x in rec["gains"][i])
                assert abs(rec["hue"][i]) <= op.hue
            if name == "jpeg":
                assert (op.quality[0] <= rec["quality"][i] <= op.quality[1]) if applied else rec["quality"][i] == 100
            if name == "blur" and applied:
                assert op.sigma[0] <= rec["sigma"][i] <= op.sigma[1]


def test_turbidity_is_the_revised_model_with_more_water():
    # Near half (range 1 m) grey J, far half (range 50 m) the veil colour A: the veil
    # estimate is A, A stays A (gain 1), and J goes to J t + A (1 - t), t = exp(-beta s r), in linear RGB.
    from kornia.color import linear_rgb_to_rgb, rgb_to_linear_rgb

    h, w = 8, 20
    A = torch.tensor([0.05, 0.3, 0.4]).view(1, 3, 1, 1)
    J = torch.tensor([0.6, 0.5, 0.4]).view(1, 3, 1, 1)
    lin = torch.cat([J.expand(1, 3, h, w // 2), A.expand(1, 3, h, w // 2)], 3)
    srgb = linear_rgb_to_rgb(lin)
    depth = torch.cat([torch.ones(1, 1, h, w // 2), torch.full((1, 1, h, w // 2), 50.0)], 3)
    assert torch.allclose(veil_colour(rgb_to_linear_rgb(srgb), depth, share=0.5), A, atol=1e-5)
    cfg = only("turbidity", beta=[0.2, 0.2], veil_gain=[1.0, 1.0], spectral=[1.5, 1.0, 0.5])
    out = perturb(cfg, srgb, srgb, torch.zeros(1, 1, h, w), depth, depth, torch.Generator().manual_seed(0))
    got = rgb_to_linear_rgb(out.left)
    t = torch.exp(-0.2 * torch.tensor([1.5, 1.0, 0.5]) * 1.0).view(1, 3, 1, 1)
    # the veil estimate takes the farthest tenth: all of it is A
    assert torch.allclose(got[..., :w // 2], (J * t + A * (1 - t)).expand(1, 3, h, w // 2), atol=2e-3)
    t_far = torch.exp(-0.2 * torch.tensor([1.5, 1.0, 0.5]) * 50.0).view(1, 3, 1, 1)
    assert torch.allclose(got[..., w // 2:], (A * t_far + A * (1 - t_far)).expand(1, 3, h, w // 2), atol=2e-3)


def test_colour_attenuation_never_brings_back_what_the_water_hid():
    from kornia.color import rgb_to_linear_rgb

    cfg = only("colour", gains=[1.0, 1.0], hue=0.0, attenuation=[0.3, 0.3])
    left, right, disp, dl, dr = batch(b=2)
    out = perturb(cfg, left, right, disp, dl, dr, torch.Generator().manual_seed(0))
    lin, got = rgb_to_linear_rgb(left), rgb_to_linear_rgb(out.left)
    veil = veil_colour(lin, dl)
    assert ((got - veil).abs() <= (lin - veil).abs() + 1e-4).all()  # every pixel moves towards the veil
    assert ((got - veil).abs() < (lin - veil).abs() - 1e-4).float().mean() > 0.5


def test_hue_turn_keeps_grey_and_luma_and_undoes_itself():
    a = torch.tensor([0.0, 0.3, -0.3])
    m = hue_matrix(a)
    assert torch.allclose(m[0], torch.eye(3, dtype=m.dtype), atol=1e-12)
    grey = torch.tensor([0.4, 0.4, 0.4], dtype=m.dtype)
    assert torch.allclose(m[1] @ grey, grey, atol=1e-12)
    luma = torch.tensor([0.299, 0.587, 0.114], dtype=m.dtype)
    colour = torch.tensor([0.7, 0.2, 0.1], dtype=m.dtype)
    assert float(luma @ (m[1] @ colour)) == pytest.approx(float(luma @ colour), abs=1e-12)
    assert torch.allclose(m[2] @ m[1], torch.eye(3, dtype=m.dtype), atol=1e-12)
    assert not torch.allclose(m[1] @ colour, colour, atol=1e-3)


def test_patches_mask_what_they_replace_and_the_left_pixels_that_see_it():
    d = 5.0
    cfg = only("patch", size=[0.25, 0.25], modes=["mismatch"])
    out, (left, right, _) = run(cfg, seed=1, b=2, h=32, w=48, d=d)
    for i in range(2):
        y0, x0, ph, pw = out.params["patch"]["box_yxhw"][i]
        box = torch.zeros(32, 48, dtype=torch.bool)
        box[y0:y0 + ph, x0:x0 + pw] = True
        assert torch.equal(~out.keep_right[i, 0], box) and out.keep_left[i].all()
        assert torch.equal(out.left[i], left[i])  # mismatch leaves the left view
        assert torch.equal(out.right[i][:, ~box], right[i][:, ~box])
        assert torch.equal(out.right[i][:, box], right[(i + 1) % 2][:, box])  # from the other sample
        cols = torch.arange(48)
        sees_box = box[:, (cols - int(d)).clamp(0, 47)] & ((cols - d) >= 0)
        assert torch.equal(~out.valid[i, 0], sees_box)
    mixed, (left, right, _) = run(only("patch", size=[0.25, 0.25], modes=["mix"]), seed=1)
    y0, x0, ph, pw = mixed.params["patch"]["box_yxhw"][0]
    assert not mixed.keep_left[0, 0, y0:y0 + ph, x0:x0 + pw].any()
    assert not mixed.valid[0, 0, y0:y0 + ph, x0:x0 + pw].any()
    assert torch.equal(mixed.left[0, :, y0:y0 + ph, x0:x0 + pw], left[1, :, y0:y0 + ph, x0:x0 + pw])


def test_bad_perturbation_configs_are_refused_in_one_line():
    with pytest.raises(InputError, match="unknown perturbation 'fog'"):
        PerturbConfig.from_dict({"fog": {}})
    with pytest.raises(InputError, match="unknown parameters strength"):
        PerturbConfig.from_dict({"jpeg": {"strength": 3}})
    with pytest.raises(InputError, match=r"p must lie in \[0, 1\]"):
        PerturbConfig.from_dict({"noise": {"p": 2}})
    with pytest.raises(InputError, match="quality must be"):
        PerturbConfig.from_dict({"jpeg": {"quality": [90, 30]}})
    with pytest.raises(InputError, match="modes"):
        PerturbConfig.from_dict({"patch": {"modes": ["swap"]}})


# --- losses ----------------------------------------------------------------------------------


def _feats(b, seed=0):
    g = torch.Generator().manual_seed(seed)
    return tuple([torch.rand(b, 4, 8 // s, 12 // s, generator=g) for s in (1, 2)] for _ in range(2))


def test_feature_loss_hand_values_k_scaling_and_masks():
    teacher = _feats(2)
    same = tuple([f.repeat(3, 1, 1, 1) for f in view] for view in teacher)
    assert feature_loss(same, teacher, 3, (1.0, 1.0)).item() == 0.0
    shifted = tuple([f + 1.0 for f in view] for view in same)
    # |diff| = 1 everywhere: per view and scale 1, summed over K = 3, 2 views, weights 1 + 0.5
    assert feature_loss(shifted, teacher, 3, (1.0, 0.5)).item() == pytest.approx(3 * 2 * 1.5)
    one = tuple([f[:2] + 1.0 for f in view] for view in same)
    assert feature_loss(one, teacher, 1, (1.0, 0.5)).item() == pytest.approx(2 * 1.5)
    # a difference only where the mask drops the cells counts for nothing
    part = tuple([f.clone() for f in view] for view in same)
    for view in part:
        view[0][:, :, :, :6] += 5.0
        view[1][:, :, :, :3] += 5.0
    keep = torch.ones(6, 1, 32, 48, dtype=torch.bool)
    keep[..., :24] = False  # input columns 0..23 -> 1/4 cells 0..5 and 1/8 cells 0..2
    assert feature_loss(part, teacher, 3, (1.0, 1.0), keep=(keep, keep)).item() == pytest.approx(0.0, abs=1e-6)
    assert feature_loss(part, teacher, 3, (1.0, 1.0)).item() > 1.0


def test_l2_to_teacher_by_hand():
    teacher = torch.nn.Linear(3, 2)
    student = torch.nn.Linear(3, 2)
    student.load_state_dict({k: v + 0.5 for k, v in teacher.state_dict().items()})
    assert l2_to_teacher(student, teacher).item() == pytest.approx(0.25 * (6 + 2))


# --- data, step and verb ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("distill") / "uw"
    rc = main(["generate", "--out", str(root), "--source", "procedural:64x96", "--renderer", "analytic",
               "--num", "2", "--seed", "3", "--water", "3C"])
    assert rc == 0
    return root


@pytest.fixture(scope="module")
def teacher(tmp_path_factory):
    torch.manual_seed(0)
    path, _ = save_checkpoint(tmp_path_factory.mktemp("teacher") / "teacher", build_model(TINY, pretrained=False))
    return path


def test_geometry_pairs_link_clean_and_underwater_and_give_ranges(store):
    data = GeometryPairs([f"aquastereo:{store}"], (64, 96))
    assert len(data) == 2
    whole = data.load(0)
    item = data[0]  # the crop is the whole image here
    assert torch.equal(item["clean_left"], torch.from_numpy(whole["clean_left"]).permute(2, 0, 1))
    assert torch.equal(item["left"], torch.from_numpy(whole["left"]).permute(2, 0, 1))
    assert not torch.equal(item["left"], item["clean_left"])
    line = json.loads((store / "manifest.jsonl").read_text().splitlines()[0])
    cal = Calibration.from_dict(line["calibration"])
    disp = whole["disp"]
    y, x = 20, 40
    z = cal.fx * cal.baseline / (disp[y, x] + cal.doffs)
    r = z * math.sqrt(1 + ((x - cal.cx) / cal.fx) ** 2 + ((y - cal.cy) / cal.fy) ** 2)
    assert whole["range_left"][y, x] == pytest.approx(r, rel=1e-5)
    assert np.isfinite(whole["range_right"]).all() and whole["range_right"].shape == disp.shape


def test_missing_clean_link_and_foreign_specs_are_refused(store, tmp_path):
    copy = tmp_path / "noclean"
    shutil.copytree(store, copy)
    lines = [json.loads(l) for l in (copy / "manifest.jsonl").read_text().splitlines()]
    for line in lines:
        line["files"] = {k: v for k, v in line["files"].items() if not k.startswith("clean_")}
    (copy / "manifest.jsonl").write_text("".join(json.dumps(l) + "\n" for l in lines))
    with pytest.raises(InputError, match="no clean source pair"):
        GeometryPairs([f"aquastereo:{copy}"], (64, 96))
    with pytest.raises(InputError, match="dataset stores from generate"):
        GeometryPairs(["sceneflow:/data"], (64, 96))


def _config(tmp_path, store, teacher, **extra):
    return DistillConfig.from_dict({"out": str(tmp_path / "run"), "teacher": str(teacher),
                                    "train": [f"aquastereo:{store}"], "steps": 2, "batch_size": 2, "k": 2,
                                    "crop": [64, 96], "workers": 0, "log_every": 1, "save_every": 1, **extra})


def _step(config):
    objective = DistillObjective(config)
    student = build_model(config.model, pretrained=False)
    objective.prepare(student)
    from aquastereo.stereo.checkpoint import load_weights_into

    load_weights_into(student, config.teacher)
    net = objective.network(student, torch.device("cpu"))
    data = objective.dataset()
    b = torch.utils.data.default_collate([data[0], data[1]])
    net.train()
    student.freeze_bn()
    loss, metrics = objective.loss(net, b, 0)
    opt = torch.optim.SGD([p for p in student.parameters() if p.requires_grad], lr=1e-2)
    opt.zero_grad()
    loss.backward()
    opt.step()
    return objective, student, metrics


def test_a_step_moves_the_student_and_never_the_frozen_teacher(tmp_path, store, teacher):
    reference, _ = load_checkpoint(teacher)
    objective, student, metrics = _step(_config(tmp_path, store, teacher))
    assert metrics["feat"] > 0 and metrics["sup"] > 0 and math.isfinite(metrics["loss"])
    t_state, r_state = objective.teacher.state_dict(), reference.state_dict()
    assert all(torch.equal(t_state[k], r_state[k]) for k in r_state)
    assert all(p.grad is None and not p.requires_grad for p in objective.teacher.parameters())
    moved = sum(not torch.equal(v, r_state[k]) for k, v in student.state_dict().items() if v.is_floating_point())
    assert moved > 10
    assert objective.teacher.encoder is not student.encoder


def test_variants_share_stages_and_set_their_terms(tmp_path, store, teacher):
    objective, student, metrics = _step(_config(tmp_path, store, teacher, variant="share_extractor"))
    assert objective.teacher.encoder is student.encoder and objective.teacher.update is not student.update
    assert "sup" not in metrics and "feat" in metrics
    _, _, metrics = _step(_config(tmp_path, store, teacher, variant="none"))
    assert "feat" not in metrics and metrics["sup"] > 0
    objective, student, metrics = _step(_config(tmp_path, store, teacher, variant="l2"))
    assert metrics["l2"] == 0.0  # the student starts as the teacher ...
    assert l2_to_teacher(student, objective.teacher).item() > 0  # ... and has moved after the step
    modules = {name for name, _ in build_model(TINY, pretrained=False).named_children()}
    staged = [n for names in STAGES.values() for n in names]
    assert sorted(staged) == sorted(modules)  # every module in exactly one stage


def test_distill_verb_runs_resumes_and_saves_its_config(tmp_path, store, teacher, capsys):
    cfg = {"out": str(tmp_path / "run"), "teacher": str(teacher), "train": [f"aquastereo:{store}"],
           "steps": 1, "batch_size": 2, "k": 2, "crop": [64, 96], "workers": 0, "log_every": 1, "save_every": 1,
           "perturb": {"jpeg": False, "patch": {"p": 1.0}}}
    path = tmp_path / "d.yaml"
    path.write_text(yaml.safe_dump(cfg))
    assert main(["distill", str(path), "--no-progress"]) == 0
    saved = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())
    assert saved["perturb"]["jpeg"] is False and saved["perturb"]["patch"]["p"] == 1.0 and saved["k"] == 2
    assert "distilled 1 steps" in capsys.readouterr().out
    cfg["steps"] = 2
    path.write_text(yaml.safe_dump(cfg))
    assert main(["distill", str(path), "--resume", "--no-progress"]) == 0
    log = [json.loads(l) for l in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert [l["step"] for l in log] == [1, 2]
    model, doc = load_checkpoint(tmp_path / "run" / "final.safetensors")
    assert doc["meta"]["step"] == 2


@pytest.mark.parametrize("change, message", [
    ({"k": 0}, "k must be an integer of at least 1"),
    ({"lambda_sup": -0.1}, "lambda_sup must be a finite number >= 0"),
    ({"perturb": {"haze": {}}}, "unknown perturbation 'haze'"),
    ({"variant": "share_everything"}, "unknown variant"),
    ({"teacher": "missing.safetensors"}, "teacher checkpoint not found"),
    ({"model": {**TINY, "stem_channels": [16, 32]}}, "does not match the student's feature shapes"),
    ({"variant": "none", "lambda_sup": 0}, "lambda_sup must be > 0"),
])
def test_bad_distill_configs_exit_2_with_one_line(tmp_path, store, teacher, capsys, change, message):
    cfg = {"out": str(tmp_path / "run"), "teacher": str(teacher), "train": [f"aquastereo:{store}"], "steps": 1,
           "batch_size": 2, "crop": [64, 96], "workers": 0, **change}
    if "model" in change:
        cfg["student_init"] = "random"
    path = tmp_path / "d.yaml"
    path.write_text(yaml.safe_dump(cfg))
    assert main(["distill", str(path), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "run").exists()


def test_the_shipped_example_config_is_valid_and_spells_out_the_defaults(teacher):
    from pathlib import Path

    data = yaml.safe_load((Path(__file__).resolve().parents[1] / "configs" / "distill-small.yaml").read_text())
    data["teacher"] = str(teacher)
    cfg = DistillConfig.from_dict(data)
    assert cfg.perturb == PerturbConfig() and cfg.variant == "supervised" and cfg.effective_lambda_sup == 0.2
