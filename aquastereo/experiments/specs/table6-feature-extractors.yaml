# Paper Table 6 (tab:ablation-backbones-total): IGEV++ with different feature extractors, trained on
# the rendered UW-Dataset, on UWStereo. Pretrained parts come from local files (inputs); the
# FoundationStereo features and the VGGT-style attention extractor are not part of this version.
name: table6-feature-extractors
title: Feature extractors (paper Table 6)
paper: {table: "Table 6 (tab:ablation-backbones-total)"}
inputs:
  uwstereo: UWStereo root, as released
  uw_sources: folder of terrestrial pairs with disparity to render from
  sd15: Stable Diffusion 1.5 (diffusers folder)
  controlnet_depth: ControlNet control_v11f1p_sd15_depth (diffusers folder)
  mobilenetv2_weights: timm MobileNetV2-100 weights (the IGEV++ backbone)
  vgg19_weights: timm VGG19-BN weights
  resnet_weights: timm ResNet weights (the resnet+dinov2 preset's backbone)
  dinov2_vits14: DINOv2 ViT-S/14 weights (Meta's .pth or timm's)
  x3d_l: PyTorchVideo X3D_L.pyth
scales:
  paper: {}
datasets:
  uwstereo: {spec: "uwstereo:${uwstereo}"}
  uw-dataset:
    generate: {source: "folder:${uw_sources}", num: 40000, prompt: random, refine: diffusion, mode: diffusion,
               sd: "${sd15}", controlnet: "${controlnet_depth}", device: cuda, workers: 1}
models:
  igev:
    train: &schedule
      model: {preset: igev, backbone_weights: "${mobilenetv2_weights}"}
      train: ["@uw-dataset"]
      steps: 200000
      batch_size: 8
      lr: 1.0e-4
      crop: [384, 736]
  vgg19-dinov2: {train: {<<: *schedule, model: {preset: vgg19+dinov2, backbone_weights: "${vgg19_weights}", dino_weights: "${dinov2_vits14}"}}}
  resnet-dinov2: {train: {<<: *schedule, model: {preset: resnet+dinov2, backbone_weights: "${resnet_weights}", dino_weights: "${dinov2_vits14}"}}}
  aquastereo: {train: {<<: *schedule, model: {preset: aquastereo, x3d_weights: "${x3d_l}", dino_weights: "${dinov2_vits14}"}}}
  foundationstereo-features: {network: foundationstereo-features}
  vggt-attention: {network: vggt-attention}
table:
  protocol: paper
  columns: [Total]
  rows:
    - {label: "IGEV++ backbone", model: igev, dataset: uwstereo, paper: {Total: [2.9530, 12.144]}}
    - {label: "VGG19 + DINOv2", model: vgg19-dinov2, dataset: uwstereo, paper: {Total: [3.0790, 12.955]}}
    - {label: "FoundationStereo features", model: foundationstereo-features, dataset: uwstereo, paper: {Total: [3.9290, 15.429]}}
    - {label: "VGGT-style attention", model: vggt-attention, dataset: uwstereo, paper: {Total: [3.4090, 15.462]}}
    - {label: "ResNet + DINOv2", model: resnet-dinov2, dataset: uwstereo, paper: {Total: [3.1410, 13.197]}}
    - {label: "AquaStereo (perception-enhanced)", model: aquastereo, dataset: uwstereo, paper: {Total: [2.4830, 10.824]}}
conclusions:
  - {says: "the perception-enhanced extractor beats the IGEV++ backbone", better: "AquaStereo (perception-enhanced)", than: "IGEV++ backbone"}
