# Paper Table 3 (tab:muti_datasets): IGEV++ trained on five training sets, evaluated zero-shot on
# FLSea (Canyon, Rock), SQUID and TartanAir's underwater sequences.
name: table3-underwater-benchmarks
title: IGEV++ by training set on FLSea, SQUID and TartanAir (paper Table 3)
paper: {table: "Table 3 (tab:muti_datasets)"}
inputs:
  flsea: FLSea stereo root (canyon1 ..., rock_garden1 ..., calibration/)
  squid: SQUID root (the four sites)
  tartanair: TartanAir root holding the underwater (ocean) environment
  sceneflow: SceneFlow root
  kitti15: KITTI 2015 training root
  kitti12: KITTI 2012 training root
  uwstereo: UWStereo root (its all_train.txt split is the training set)
  stereoadapter: StereoAdapter's training data, as a loader spec this project reads (e.g. aquastereo:DIR)
  uw_sources: folder of terrestrial pairs with disparity to render from
  sd15: Stable Diffusion 1.5 (diffusers folder)
  controlnet_depth: ControlNet control_v11f1p_sd15_depth (diffusers folder)
scales:
  paper: {}
datasets:
  flsea: {spec: "flsea:${flsea}"}
  squid: {spec: "squid:${squid}"}
  tartanair: {spec: "tartanair:${tartanair}"}
  stereoadapter: {spec: "${stereoadapter}"}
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
  igev-sceneflow-kitti: {train: {<<: *paper_schedule, train: ["sceneflow:${sceneflow}", "kitti15:${kitti15}", "kitti12:${kitti12}"]}}
  igev-uwstereo: {train: {<<: *paper_schedule, train: ["uwstereo:${uwstereo}?split_list=train"]}}
  igev-stereoadapter: {train: {<<: *paper_schedule, train: ["@stereoadapter"]}}
  igev-uw-dataset: {train: {<<: *paper_schedule, train: ["@uw-dataset"]}}
table:
  protocol: paper
  digits: 2
  columns:
    - {name: FL-Canyon, dataset: flsea, split: Canyon}
    - {name: FL-Rock, dataset: flsea, split: Rock}
    - {name: Squid, dataset: squid, split: Total}
    - {name: TartanAir, dataset: tartanair, split: Total}
  rows:
    - {label: SceneFlow, model: igev-sceneflow,
       paper: {FL-Canyon: [5.41, 35.82], FL-Rock: [5.09, 22.62], Squid: [2.18, 12.28], TartanAir: [0.62, 7.81]}}
    - {label: SF+KITTI, model: igev-sceneflow-kitti,
       paper: {FL-Canyon: [5.10, 22.76], FL-Rock: [5.20, 21.82], Squid: [2.02, 11.55], TartanAir: [0.60, 7.43]}}
    - {label: UWStereo, model: igev-uwstereo,
       paper: {FL-Canyon: [5.01, 21.45], FL-Rock: [4.96, 20.73], Squid: [2.08, 12.64], TartanAir: [0.63, 7.85]}}
    - {label: StereoAdapter, model: igev-stereoadapter,
       paper: {FL-Canyon: [4.05, 20.51], FL-Rock: [4.15, 19.58], Squid: [1.86, 10.98], TartanAir: [0.52, 6.81]}}
    - {label: UW-Dataset, model: igev-uw-dataset,
       paper: {FL-Canyon: [3.05, 18.31], FL-Rock: [3.13, 17.44], Squid: [1.80, 10.52], TartanAir: [0.55, 6.92]}}
