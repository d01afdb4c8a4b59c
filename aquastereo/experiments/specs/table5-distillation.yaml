# Paper Table 5 (tab:ablation-distill-total): self-distillation variants, IGEV++ on UWStereo.
# The teacher trains on the clean source pairs of the rendered set; each variant distils a student
# on its underwater pairs (aquastereo distill; see aquastereo/distill/trainer.py for what each does).
# --scale cpu runs the same graph on procedural pairs with the small preset, evaluated on held-out
# underwater pairs of other geometry and other water (not UWStereo), in about 20 minutes on 2 cores.
name: table5-distillation
title: Self-distillation variants (paper Table 5)
paper: {table: "Table 5 (tab:ablation-distill-total)"}
inputs:
  uwstereo: UWStereo root, as released
  uw_sources: folder of terrestrial pairs with disparity to render from
  sd15: Stable Diffusion 1.5 (diffusers folder)
  controlnet_depth: ControlNet control_v11f1p_sd15_depth (diffusers folder)
scales:
  paper: {}
  cpu:
    datasets:
      uwstereo:
        spec: null
        generate: {source: "procedural:96x128", num: 6, seed: 97, renderer: analytic, water: IB, depth-m: 5,
                   sweep: ["water=IB,5C"]}
      uw-dataset:
        generate: {source: "procedural:96x128", num: 24, seed: 11, renderer: analytic, water: II, depth-m: 5,
                   sweep: ["water=II,1C,3C"], prompt: null, refine: null, mode: null, sd: null, controlnet: null,
                   device: null, workers: null}
    models:
      teacher: {train: {model: {preset: small}, steps: 300, batch_size: 4, lr: 4.0e-4, crop: [64, 96], workers: 0}}
      baseline: {distill: &cpu_student {steps: 100, batch_size: 4, lr: 2.0e-4, crop: [64, 96], workers: 0}}
      disjoint: {distill: *cpu_student}
      share-extractor: {distill: *cpu_student}
      share-iterative: {distill: *cpu_student}
      share-aggregation: {distill: *cpu_student}
      l2: {distill: *cpu_student}
      supervised: {distill: *cpu_student}
datasets:
  uwstereo: {spec: "uwstereo:${uwstereo}"}
  uw-dataset:
    generate: {source: "folder:${uw_sources}", num: 40000, prompt: random, refine: diffusion, mode: diffusion,
               sd: "${sd15}", controlnet: "${controlnet_depth}", device: cuda, workers: 1}
  uw-clean: {clean_of: uw-dataset}
models:
  teacher:
    train: {model: {preset: igev}, train: ["@uw-clean"], steps: 200000, batch_size: 8, lr: 1.0e-4, crop: [384, 736]}
  baseline: {distill: &student {teacher: "@teacher", train: ["@uw-dataset"], variant: none, k: 2,
                                steps: 100000, batch_size: 8, lr: 1.0e-4, crop: [384, 736]}}
  disjoint: {distill: {<<: *student, variant: disjoint}}
  share-extractor: {distill: {<<: *student, variant: share_extractor}}
  share-iterative: {distill: {<<: *student, variant: share_iterative}}
  share-aggregation: {distill: {<<: *student, variant: share_aggregation}}
  l2: {distill: {<<: *student, variant: l2}}
  supervised: {distill: {<<: *student, variant: supervised}}
table:
  protocol: paper
  columns: [Total]
  rows:
    - {label: "Teacher (clean pairs only)", model: teacher, dataset: uwstereo,
       note: "not a row of the paper's table: where every student starts"}
    - {label: "Baseline without self-distill", model: baseline, dataset: uwstereo, paper: {Total: [2.9530, 12.144]}}
    - {label: "Self-distill without weight sharing", model: disjoint, dataset: uwstereo, paper: {Total: [2.7510, 11.195]}}
    - {label: "Self-distill + Share extractor", model: share-extractor, dataset: uwstereo, paper: {Total: [2.7740, 11.262]}}
    - {label: "Self-distill + Share iterative", model: share-iterative, dataset: uwstereo, paper: {Total: [2.8030, 11.265]}}
    - {label: "Self-distill + Share aggregation", model: share-aggregation, dataset: uwstereo, paper: {Total: [2.7200, 11.120]}}
    - {label: "Self-distill + L2 regularization", model: l2, dataset: uwstereo, paper: {Total: [3.0510, 13.838]}}
    - {label: "Self-distill + supervised", model: supervised, dataset: uwstereo, paper: {Total: [2.6350, 10.549]}}
conclusions:
  - {says: "distillation + supervised beats the baseline without self-distillation",
     better: "Self-distill + supervised", than: "Baseline without self-distill"}
