"""The matcher and its extractors: shapes, parameter counts, strict loading of user-supplied weights."""

import math

import pytest
import torch

from aquastereo.errors import InputError
from aquastereo.stereo.models import ModelConfig, build_model, count_parameters, preset
from aquastereo.stereo.models.encoders import resize_perception
from aquastereo.stereo.models.x3d import X3D

# A small head, so that every extractor variant runs in well under a second on 64 x 96 images.
SMALL_HEAD = dict(max_disp=192, planes=16, intervals=[1, 2, 3], hidden_dim=32, gru_layers=2, train_iters=2,
                  test_iters=2, stem_channels=[16, 24], context_channels=[16, 24, 32],
                  feature_channels=[24, 32, 48, 64])
TINY = {
    "igev": dict(variant="igev", backbone="mobilenetv2_050"),
    "resnet+dinov2": dict(variant="resnet+dinov2", backbone="resnet10t", dino="tiny"),
    "vgg19+dinov2": dict(variant="vgg19+dinov2", backbone="vgg11", dino="tiny"),
    "aquastereo": dict(variant="aquastereo", dino="tiny", x3d_width=1.0, x3d_depth=1.0, perception_size=[16, 16]),
}


def tiny(variant, **extra):
    return ModelConfig.from_dict({**SMALL_HEAD, **TINY[variant], **extra})


def test_igev_default_matches_published_size():
    model = build_model("igev", pretrained=False)
    n = count_parameters(model)
    assert abs(n - 14.5e6) / 14.5e6 < 0.02, n
    cfg = model.config
    assert (cfg.max_disp, cfg.planes, tuple(cfg.intervals), cfg.groups) == (768, 48, (1, 2, 4), 8)
    assert (cfg.hidden_dim, cfg.gru_layers, cfg.corr_radius, cfg.train_iters, cfg.test_iters) == (128, 3, 4, 22, 32)
    assert model.encoder.channels == (48, 64, 192, 160)  # IGEV++'s MobileNetV2 layout


@pytest.mark.parametrize("variant", list(TINY))
def test_variant_shapes(variant):
    torch.manual_seed(0)
    model = build_model(tiny(variant), pretrained=False)
    left, right = torch.rand(2, 3, 60, 90), torch.rand(2, 3, 60, 90)  # not multiples of 32: padded, cropped back
    model.eval()
    with torch.no_grad():
        disp = model(left, right)
    assert disp.shape == (2, 1, 60, 90) and torch.isfinite(disp).all()
    model.train()
    initial, preds = model(left, right, iters=3)
    assert len(initial) == 3 and len(preds) == 3
    assert all(p.shape == (2, 1, 60, 90) for p in initial + preds)
    n, trainable = count_parameters(model), count_parameters(model, trainable_only=True)
    if model.encoder.__class__.__name__ == "FusedEncoder" and model.encoder.dino is not None:
        assert n - trainable == count_parameters(model.encoder.dino)  # DINOv2 is frozen
    else:
        assert n == trainable


def test_fused_variants_share_the_matcher_head():
    heads = {}
    for variant in TINY:
        model = build_model(tiny(variant), pretrained=False)
        heads[variant] = count_parameters(model) - count_parameters(model.encoder)
    fused = {heads[v] for v in ("resnet+dinov2", "vgg19+dinov2", "aquastereo")}
    assert len(fused) == 1  # same matcher, only the extractor differs


def test_frame_orders_differ_and_perception_frames_are_learnt():
    cfg = tiny("aquastereo")
    torch.manual_seed(0)
    paper = build_model(cfg, pretrained=False).eval()
    ref = build_model(tiny("aquastereo", frame_order="reference"), pretrained=False).eval()
    ref.load_state_dict(paper.state_dict())
    x, y = torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        fp, _ = paper.encoder.backbone(x, y)
        fr, _ = ref.encoder.backbone(x, y)
    assert not torch.allclose(fp[0], fr[0])
    frames = paper.encoder.backbone.perception_frames
    assert frames.requires_grad and frames.shape == (1, 3, 2, 16, 16) and frames.abs().max() < 0.2
    assert resize_perception(frames, 2, (64, 96)).shape == (2, 3, 2, 64, 96)


def test_x3d_l_layout_follows_pytorchvideo():
    x3d = X3D(2.0, 5.0)
    keys = set(x3d.state_dict())
    assert x3d.channels == (24, 48, 96, 192)
    assert [len(s.res_blocks) for s in x3d.blocks[1:]] == [5, 10, 25, 15]
    for key in ("blocks.0.conv.conv_t.weight", "blocks.0.conv.conv_xy.weight", "blocks.0.norm.running_var",
                "blocks.1.res_blocks.0.branch1_conv.weight", "blocks.2.res_blocks.0.branch1_norm.weight",
                "blocks.1.res_blocks.0.branch2.norm_b.1.block.0.weight", "blocks.4.res_blocks.14.branch2.conv_c.weight"):
        assert key in keys, key
    assert "blocks.1.res_blocks.0.branch1_norm.weight" not in keys  # 24 -> 24: PyTorchVideo has no norm there
    assert "blocks.1.res_blocks.1.branch2.norm_b.1.block.0.weight" not in keys  # SE on every other block
    assert x3d.blocks[0].conv.conv_t.weight.shape == (24, 3, 1, 3, 3)
    assert x3d.blocks[0].conv.conv_xy.weight.shape == (24, 1, 5, 1, 1)
    assert x3d.blocks[4].res_blocks[0].branch2.norm_b[1].block[0].weight.shape == (32, 432, 1, 1, 1)
    # with PyTorchVideo's Kinetics head (1,788,144 parameters) X3D-L has its published 6.15 M
    assert round((count_parameters(x3d) + 1_788_144) / 1e4) == 615


def _x3d_checkpoint(x3d, path):
    state = {k: v.clone() for k, v in x3d.state_dict().items()}
    state["blocks.5.pool.pre_conv.weight"] = torch.zeros(4, 4, 1, 1, 1)  # the classification head, set aside
    state["blocks.5.proj.weight"] = torch.zeros(400, 4)
    torch.save({"model_state": state, "epoch": 196}, path)


def test_x3d_weights_load_strictly(tmp_path):
    torch.manual_seed(1)
    source = X3D(1.0, 1.0)
    for m in source.modules():
        if isinstance(m, torch.nn.BatchNorm3d):
            m.running_mean.uniform_()
    _x3d_checkpoint(source, tmp_path / "X3D_tiny.pyth")
    model = build_model(tiny("aquastereo", x3d_weights=str(tmp_path / "X3D_tiny.pyth")))
    got = model.encoder.backbone.x3d.state_dict()
    assert all(torch.equal(got[k], v) for k, v in source.state_dict().items())
    # a checkpoint of another width names the mismatching keys
    _x3d_checkpoint(X3D(2.0, 1.0), tmp_path / "wide.pyth")
    with pytest.raises(InputError, match="shape mismatch"):
        build_model(tiny("aquastereo", x3d_weights=str(tmp_path / "wide.pyth")))
    with pytest.raises(InputError, match="not found: .*missing.pyth"):
        build_model(tiny("aquastereo", x3d_weights=str(tmp_path / "missing.pyth")))


def _meta_dinov2(vit, registers=0):
    """A state dict with the keys of Meta's DINOv2 release (mask_token, register_tokens, class-token position)."""
    state = {k: v.clone() for k, v in vit.state_dict().items()}
    state["mask_token"] = torch.zeros(1, vit.embed_dim)
    if registers:
        state["register_tokens"] = state.pop("reg_token")
        # Meta's pos_embed always has the class token's position first; timm drops it for register models
        state["pos_embed"] = torch.cat([torch.zeros(1, 1, vit.embed_dim), state["pos_embed"]], 1)
        state["cls_token"] = state["cls_token"]
    return state


@pytest.mark.parametrize("registers", [0, 4])
def test_dinov2_meta_weights_load_strictly(tmp_path, registers):
    from aquastereo.stereo.models.dinov2 import create_vit

    torch.manual_seed(2)
    vit = create_vit("tiny", registers)
    path = tmp_path / "dinov2_tiny_pretrain.pth"
    torch.save(_meta_dinov2(vit, registers), path)
    model = build_model(tiny("resnet+dinov2", dino_weights=str(path)))
    assert model.config.dino_registers == registers  # read from the file
    got = model.encoder.dino.vit.state_dict()
    assert torch.equal(got["blocks.1.attn.qkv.weight"], vit.state_dict()["blocks.1.attn.qkv.weight"])
    assert torch.equal(got["patch_embed.proj.weight"], vit.state_dict()["patch_embed.proj.weight"])
    assert not any(p.requires_grad for p in model.encoder.dino.parameters())


def test_dinov2_register_mismatch_says_what_the_file_holds(tmp_path):
    from aquastereo.stereo.models.dinov2 import create_vit

    path = tmp_path / "dinov2_tiny_reg4_pretrain.pth"
    torch.save(_meta_dinov2(create_vit("tiny", 4), 4), path)
    with pytest.raises(InputError, match=r"holds DINOv2 with 4 register tokens \(a \*_reg4_pretrain file\), but the "
                                         r"model config asks for dino_registers 0: set dino_registers: 4"):
        build_model(tiny("aquastereo", dino_weights=str(path), dino_registers=0))
    plain = tmp_path / "dinov2_tiny_pretrain.pth"
    torch.save(_meta_dinov2(create_vit("tiny")), plain)
    with pytest.raises(InputError, match="holds DINOv2 with no register tokens, but the model config asks for "
                                         "dino_registers 4"):
        build_model(tiny("aquastereo", dino_weights=str(plain), dino_registers=4))


def test_dinov2_timm_safetensors_and_bad_files(tmp_path):
    from safetensors.torch import save_file

    from aquastereo.stereo.models.dinov2 import create_vit

    vit = create_vit("tiny")
    save_file({k: v.contiguous() for k, v in vit.state_dict().items()}, str(tmp_path / "dino.safetensors"))
    model = build_model(tiny("aquastereo", dino_weights=str(tmp_path / "dino.safetensors")))
    assert torch.equal(model.encoder.dino.vit.state_dict()["norm.weight"], vit.state_dict()["norm.weight"])
    state = vit.state_dict()
    del state["blocks.0.norm1.weight"]
    state["extra.weight"] = torch.zeros(1)
    torch.save(state, tmp_path / "broken.pth")
    with pytest.raises(InputError, match="missing keys: blocks.0.norm1.weight; unexpected keys: extra.weight"):
        build_model(tiny("aquastereo", dino_weights=str(tmp_path / "broken.pth")))
    with pytest.raises(InputError, match="DINOv2 weights not found: .*nowhere.pth"):
        build_model(tiny("aquastereo", dino_weights=str(tmp_path / "nowhere.pth")))


def test_config_errors_name_the_problem():
    with pytest.raises(InputError, match="unknown fields: hiden_dim"):
        ModelConfig.from_dict({"hiden_dim": 64})
    with pytest.raises(InputError, match="unknown variant"):
        ModelConfig(variant="stereobasse")
    with pytest.raises(InputError, match="multiple of 8"):
        ModelConfig(planes=12)
    with pytest.raises(InputError, match="exceeds"):
        ModelConfig(max_disp=192)
    with pytest.raises(InputError, match="unknown model preset"):
        preset("huge")
    assert ModelConfig.from_dict({"preset": "small", "test_iters": 5}).max_disp == 192


@pytest.mark.slow
def test_real_variant_parameter_counts():
    counts = {name: (count_parameters(m := build_model(name, pretrained=False)), count_parameters(m, True))
              for name in ("igev", "small", "resnet+dinov2", "vgg19+dinov2", "aquastereo", "aquastereo-vitb")}
    assert counts["igev"] == (14_528_290, 14_528_290)
    assert counts["small"][0] == 4_977_434
    assert counts["aquastereo"] == (40_638_058, 18_581_866)  # ViT-S/14 (22.06 M) frozen
    assert counts["aquastereo-vitb"][1] == 18_760_042
    assert counts["resnet+dinov2"] == (56_073_586, 34_017_394)
    assert counts["vgg19+dinov2"] == (54_896_242, 32_840_050)
    assert math.isclose(counts["aquastereo"][0] - counts["aquastereo"][1], 22_056_192)


def test_fast_cpu_conv3d_equals_torchs():
    """layers.Conv3d takes oneDNN's path in CPU inference: the same numbers as nn.Conv3d, the same state dict."""
    from aquastereo.stereo.models.layers import Conv3d

    torch.manual_seed(0)
    for cin, cout, k, stride, pad, groups in ((16, 16, 3, 1, 1, 1), (8, 16, 3, 2, 1, 1), (8, 8, (4, 1, 1), (4, 1, 1), 0, 1),
                                              (12, 12, (5, 1, 1), 1, (2, 0, 0), 12)):
        fast = Conv3d(cin, cout, k, stride=stride, padding=pad, groups=groups, bias=True)
        ref = torch.nn.Conv3d(cin, cout, k, stride=stride, padding=pad, groups=groups, bias=True)
        ref.load_state_dict(fast.state_dict())
        x = torch.randn(1, cin, 8, 12, 20)
        with torch.no_grad():
            torch.testing.assert_close(fast(x), ref(x), rtol=1e-5, atol=1e-5)
        x.requires_grad_(True)  # with gradients it is nn.Conv3d itself
        fast(x).sum().backward()
        assert x.grad is not None and fast.weight.grad is not None
