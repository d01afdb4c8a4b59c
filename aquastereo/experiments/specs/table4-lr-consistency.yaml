# Paper Table 4 (tab:r3_lr_consistency): the LR-consistency module on and off during generation,
# IGEV++ trained on each set and evaluated on UWStereo, with Break px and the generation time.
#
# The paper's pipeline has one consistency mechanism, the LR module. This project adds two more
# (docs/refiner.md): the right view's initial noise warped from the left's, and cross-view
# attention along the epipolar line. The paper's "off" is its pipeline without the module, so its
# two rows here switch the other two mechanisms off as well (independent noise, no cross-view
# attention) and differ only in the module. A third row, with no paper numbers, is this project's
# default, all three on.
name: table4-lr-consistency
title: LR-consistency module on / off (paper Table 4)
paper: {table: "Table 4 (tab:r3_lr_consistency)"}
inputs:
  uwstereo: UWStereo root, as released
  uw_sources: folder of terrestrial pairs with disparity to render from
  sd15: Stable Diffusion 1.5 (diffusers folder)
  controlnet_depth: ControlNet control_v11f1p_sd15_depth (diffusers folder)
scales:
  paper: {}
datasets:
  uwstereo: {spec: "uwstereo:${uwstereo}"}
  lr-on:
    generate: &generate {source: "folder:${uw_sources}", num: 40000, prompt: random, refine: diffusion, mode: diffusion,
                         sd: "${sd15}", controlnet: "${controlnet_depth}", device: cuda, workers: 1, lr-module: "on",
                         noise: independent, cross-view: "off"}
  lr-off: {generate: {<<: *generate, lr-module: "off"}}
  all-on: {generate: {<<: *generate, noise: shared, cross-view: epipolar}}
models:
  igev-lr-on:
    train: &paper_schedule
      model: {preset: igev}
      train: ["@lr-on"]
      steps: 200000
      batch_size: 8
      lr: 1.0e-4
      crop: [384, 736]
  igev-lr-off: {train: {<<: *paper_schedule, train: ["@lr-off"]}}
  igev-all-on: {train: {<<: *paper_schedule, train: ["@all-on"]}}
table:
  protocol: paper
  columns: [Total]
  extra: [break_px, gen_s]
  rows:
    - {label: "LR module off", model: igev-lr-off, dataset: uwstereo, built_from: lr-off,
       paper: {Total: [3.237, 14.82], gen_s: 8.4, break_px: 15}}
    - {label: "LR module on", model: igev-lr-on, dataset: uwstereo, built_from: lr-on,
       paper: {Total: [2.953, 12.14], gen_s: 8.1, break_px: 5}}
    - {label: "All three on (this project's default)", model: igev-all-on, dataset: uwstereo, built_from: all-on}
conclusions:
  - {says: "the LR-consistency module improves the downstream EPE", better: "LR module on", than: "LR module off"}
