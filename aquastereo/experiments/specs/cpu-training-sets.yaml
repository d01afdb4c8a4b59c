# Which training data helps underwater? One source geometry (seeded procedural scenes), four ways:
# the clean pairs, rendered underwater by the analytic renderer, by Mitsuba, and refined by the
# diffusion refiner (hybrid; needs SD 1.5 + ControlNet-depth weights, else "not run").
# The small preset trains on each with one budget, three times (seeds 0, 1, 2: a cell is their mean
# ± spread, and a claim holds only when the difference exceeds the spreads combined), and is evaluated
# on underwater pairs held out twice: other geometry (procedural seed 97, training uses 11) and other
# water (Jerlov IB and 5C; training uses II and 3C), rendered by each renderer, and on real water
# when given (--input real=squid:ROOT, or any loader spec with ground truth; "not run" without).
# The rendered tests come from the training data's own light model: only the real column is an
# independent test of whether the training data helps.
#   aquastereo experiment run cpu-training-sets               (about 85 minutes on 2 cores)
#   aquastereo experiment run cpu-training-sets --scale smoke (a minute: checks the pipeline)
name: cpu-training-sets
title: Clean vs rendered underwater training data, small preset on CPU
seeds: 3
inputs:
  sd15: Stable Diffusion 1.5 (diffusers folder) for the hybrid set
  controlnet_depth: ControlNet control_v11f1p_sd15_depth (diffusers folder)
  real: "real underwater pairs with ground truth, as a loader spec LOADER:ROOT (e.g. squid:/data/SQUID)"
scales:
  cpu: {}
  smoke:
    seeds: 2
    datasets:
      analytic: {generate: {source: "procedural:64x96", num: 2, sweep: ["water=II"]}}
      mitsuba: {generate: {source: "procedural:64x96", num: 2, spp: 2, sweep: ["water=II"]}}
      hybrid: {generate: {source: "procedural:64x96", num: 2, sweep: ["water=II"]}}
      test-analytic: {generate: {source: "procedural:64x96", num: 1, sweep: ["water=IB"]}}
      test-mitsuba: {generate: {source: "procedural:64x96", num: 1, spp: 2, sweep: ["water=IB"]}}
    models:
      on-clean: {train: &smoke_train {steps: 2, crop: [64, 96], batch_size: 2,
                                      model: {preset: small, hidden_dim: 32, train_iters: 2, test_iters: 2, context_channels: [16, 24, 32]}}}
      on-analytic: {train: *smoke_train}
      on-mitsuba: {train: *smoke_train}
      on-hybrid: {train: *smoke_train}
datasets:
  analytic:
    generate: &train_set {source: "procedural:96x128", num: 16, seed: 11, renderer: analytic, water: II, depth-m: 5,
                          sweep: ["water=II,3C"], hold: visibility}
  clean: {clean_of: analytic}
  mitsuba: {generate: {<<: *train_set, renderer: mitsuba, spp: 16}}
  hybrid: {generate: {<<: *train_set, refine: diffusion, mode: hybrid, sd: "${sd15}", controlnet: "${controlnet_depth}"}}
  test-analytic:
    generate: &test_set {source: "procedural:96x128", num: 6, seed: 97, renderer: analytic, water: IB, depth-m: 5,
                         sweep: ["water=IB,5C"], hold: visibility}
  test-mitsuba: {generate: {<<: *test_set, renderer: mitsuba, spp: 64}}
  real: {spec: "${real}"}
models:
  on-clean:
    train: &train {model: {preset: small}, train: ["@clean"], steps: 300, batch_size: 4, lr: 4.0e-4, crop: [64, 96],
                   workers: 0, log_every: 50, save_every: 100000}
  on-analytic: {train: {<<: *train, train: ["@analytic"]}}
  on-mitsuba: {train: {<<: *train, train: ["@mitsuba"]}}
  on-hybrid: {train: {<<: *train, train: ["@hybrid"]}}
table:
  protocol: paper
  columns:
    - {name: "Test (analytic)", dataset: test-analytic}
    - {name: "Test (Mitsuba)", dataset: test-mitsuba}
    - {name: "Real water", dataset: real}
  rows:
    - {label: Clean, model: on-clean}
    - {label: Analytic underwater, model: on-analytic}
    - {label: Mitsuba underwater, model: on-mitsuba}
    - {label: Hybrid (refined analytic render), model: on-hybrid}
conclusions:
  - {says: "analytic-rendered underwater training beats clean training on real water",
     better: Analytic underwater, than: Clean, column: "Real water"}
  - {says: "Mitsuba-rendered underwater training beats clean training on real water",
     better: Mitsuba underwater, than: Clean, column: "Real water"}
  - {says: "analytic-rendered underwater training beats clean training on the Mitsuba-rendered test",
     better: Analytic underwater, than: Clean, column: "Test (Mitsuba)"}
  - {says: "Mitsuba-rendered underwater training beats clean training on the analytic-rendered test",
     better: Mitsuba underwater, than: Clean, column: "Test (analytic)"}
  - {says: "Mitsuba-rendered underwater training beats clean training on the Mitsuba-rendered test",
     better: Mitsuba underwater, than: Clean, column: "Test (Mitsuba)"}
report:
  stats: [clean, analytic, mitsuba, hybrid, test-analytic, test-mitsuba]
