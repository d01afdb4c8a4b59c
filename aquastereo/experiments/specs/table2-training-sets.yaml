# Paper Table 2 (tab:uwstereo-3datasets-total): PSMNet, StereoBase and IGEV++ trained on SceneFlow,
# KITTI or the rendered UW-Dataset, evaluated zero-shot on UWStereo. Every network trains on the same
# schedule here (the paper does not give per-network schedules).
name: table2-training-sets
title: Training sets x networks on UWStereo (paper Table 2)
paper: {table: "Table 2 (tab:uwstereo-3datasets-total)"}
inputs:
  uwstereo: UWStereo root, as released
  sceneflow: SceneFlow root (FlyingThings3D, Driving, Monkaa)
  kitti15: KITTI 2015 training root
  kitti12: KITTI 2012 training root
  uw_sources: folder of terrestrial pairs with disparity to render from (left/ right/ disparity/ and a calibration)
  sd15: Stable Diffusion 1.5 (diffusers folder)
  controlnet_depth: ControlNet control_v11f1p_sd15_depth (diffusers folder)
scales:
  paper: {}
datasets:
  uwstereo: {spec: "uwstereo:${uwstereo}"}
  uw-dataset:
    generate: {source: "folder:${uw_sources}", num: 40000, prompt: random, refine: diffusion, mode: diffusion,
               sd: "${sd15}", controlnet: "${controlnet_depth}", device: cuda, workers: 1}
models:
  igev-sceneflow:
    train: &paper_schedule
      model: {preset: igev}
      train: ["sceneflow:${sceneflow}"]
      steps: 200000
      batch_size: 8
      lr: 1.0e-4
      crop: [384, 736]
  igev-kitti: {train: {<<: *paper_schedule, train: ["kitti15:${kitti15}", "kitti12:${kitti12}"]}}
  igev-uw: {train: {<<: *paper_schedule, train: ["@uw-dataset"]}}
  psmnet-sceneflow: {train: {<<: *paper_schedule, model: {preset: psmnet}}}
  psmnet-kitti: {train: {<<: *paper_schedule, model: {preset: psmnet}, train: ["kitti15:${kitti15}", "kitti12:${kitti12}"]}}
  psmnet-uw: {train: {<<: *paper_schedule, model: {preset: psmnet}, train: ["@uw-dataset"]}}
  stereobase-sceneflow: {train: {<<: *paper_schedule, model: {preset: stereobase}}}
  stereobase-kitti: {train: {<<: *paper_schedule, model: {preset: stereobase}, train: ["kitti15:${kitti15}", "kitti12:${kitti12}"]}}
  stereobase-uw: {train: {<<: *paper_schedule, model: {preset: stereobase}, train: ["@uw-dataset"]}}
table:
  protocol: paper
  columns: [Total]
  rows:
    - {label: "PSMNet, SceneFlow", model: psmnet-sceneflow, dataset: uwstereo, paper: {Total: [3.5400, 12.360]}}
    - {label: "PSMNet, KITTI", model: psmnet-kitti, dataset: uwstereo, paper: {Total: [4.7630, 17.558]}}
    - {label: "PSMNet, UW-Dataset", model: psmnet-uw, dataset: uwstereo, paper: {Total: [1.1422, 10.16]}}
    - {label: "StereoBase, SceneFlow", model: stereobase-sceneflow, dataset: uwstereo, paper: {Total: [2.5930, 10.861]}}
    - {label: "StereoBase, KITTI", model: stereobase-kitti, dataset: uwstereo, paper: {Total: [3.8360, 14.755]}}
    - {label: "StereoBase, UW-Dataset", model: stereobase-uw, dataset: uwstereo, paper: {Total: [2.5070, 10.402]}}
    - {label: "IGEV++, SceneFlow", model: igev-sceneflow, dataset: uwstereo, paper: {Total: [2.1380, 9.758]}}
    - {label: "IGEV++, KITTI", model: igev-kitti, dataset: uwstereo, paper: {Total: [4.0100, 16.106]}}
    - {label: "IGEV++, UW-Dataset", model: igev-uw, dataset: uwstereo, paper: {Total: [1.7280, 8.418]}}
conclusions:
  - {says: "IGEV++ trained on UW-Dataset beats IGEV++ trained on SceneFlow on UWStereo", better: "IGEV++, UW-Dataset", than: "IGEV++, SceneFlow"}
