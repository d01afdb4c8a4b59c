# Paper Table 1 (tab:underwater_benchmark): stereo methods on UWStereo's four splits.
# External methods enter as folders of their predictions (aquastereo evaluate --method predictions:DIR);
# ours as a checkpoint. Every path is an input: rows whose input is absent are reported "not run".
name: table1-methods
title: Stereo methods on UWStereo (paper Table 1)
paper: {table: "Table 1 (tab:underwater_benchmark)"}
inputs:
  uwstereo: UWStereo root, as released (all_test.txt selects the paper's split)
  pred_psmnet: folder of PSMNet predictions on UWStereo (PFM per pair, named by sample id)
  pred_cfnet: folder of CFNet predictions
  pred_gwcnet: folder of GwcNet predictions
  pred_igev: folder of IGEV predictions
  pred_lightstereo: folder of LightStereo predictions
  pred_stereoanything: folder of StereoAnything predictions
  pred_nmrf: folder of NMRF predictions
  pred_monster: folder of MonSter predictions
  pred_foundationstereo: folder of FoundationStereo predictions
  aquastereo_checkpoint: >-
    an AquaStereo matcher checkpoint (.safetensors with its YAML). For the paper's own row use the authors'
    release, converted once with `aquastereo import-weights aquastereo-reference-vitb AquaStereo_vitb_best.pth
    aquastereo_vitb.safetensors` (or aquastereo-reference for the ViT-S file); the release .pth also loads as it is
scales:
  paper: {}
datasets:
  uwstereo: {spec: "uwstereo:${uwstereo}"}
models:
  ours: {checkpoint: "${aquastereo_checkpoint}"}
table:
  protocol: paper
  columns: [Coral, Default, Industry, Ship, Total]
  rows:
    - {label: PSMNet, method: "predictions:${pred_psmnet}", dataset: uwstereo,
       paper: {Coral: [2.680, 13.170], Default: [2.360, 7.210], Industry: [2.850, 10.580], Ship: [4.950, 15.700], Total: [3.540, 12.360]}}
    - {label: CFNet, method: "predictions:${pred_cfnet}", dataset: uwstereo,
       paper: {Coral: [2.503, 10.043], Default: [2.060, 7.615], Industry: [2.605, 10.518], Ship: [4.903, 16.123], Total: [3.368, 12.092]}}
    - {label: GwcNet, method: "predictions:${pred_gwcnet}", dataset: uwstereo,
       paper: {Coral: [2.600, 10.668], Default: [4.162, 9.750], Industry: [4.101, 13.367], Ship: [7.438, 20.295], Total: [5.138, 14.986]}}
    - {label: IGEV, method: "predictions:${pred_igev}", dataset: uwstereo,
       paper: {Coral: [2.262, 12.310], Default: [1.088, 5.580], Industry: [1.990, 7.590], Ship: [2.654, 12.300], Total: [2.138, 9.758]}}
    - {label: LightStereo, method: "predictions:${pred_lightstereo}", dataset: uwstereo,
       paper: {Coral: [2.503, 11.209], Default: [1.776, 7.542], Industry: [2.551, 10.598], Ship: [3.966, 16.668], Total: [2.952, 12.487]}}
    - {label: StereoAnything, method: "predictions:${pred_stereoanything}", dataset: uwstereo,
       paper: {Coral: [2.117, 8.518], Default: [1.118, 5.539], Industry: [1.527, 8.058], Ship: [3.087, 13.187], Total: [2.138, 9.655]}}
    - {label: NMRF, method: "predictions:${pred_nmrf}", dataset: uwstereo,
       paper: {Coral: [3.036, 14.580], Default: [2.734, 10.570], Industry: [2.676, 12.610], Ship: [5.353, 18.390], Total: [3.747, 14.758]}}
    - {label: MonSter, method: "predictions:${pred_monster}", dataset: uwstereo,
       paper: {Coral: [1.882, 9.010], Default: [0.664, 2.940], Industry: [1.061, 4.870], Ship: [1.254, 6.340], Total: [1.195, 5.744]}}
    - {label: FoundationStereo, method: "predictions:${pred_foundationstereo}", dataset: uwstereo,
       paper: {Coral: [1.811, 7.590], Default: [0.844, 3.090], Industry: [0.718, 2.490], Ship: [2.750, 8.890], Total: [1.669, 5.768]}}
    - {label: AquaStereo, model: ours, dataset: uwstereo,
       paper: {Coral: [1.528, 7.180], Default: [0.338, 1.320], Industry: [0.373, 1.510], Ship: [0.500, 2.240], Total: [0.590, 2.616]}}
