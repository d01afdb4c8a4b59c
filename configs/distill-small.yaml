# Cross-domain self-distillation, CPU-sized (see aquastereo/distill/trainer.py for every field).
# The teacher comes from configs/teacher-small.yaml; the student starts from it and sees the
# underwater pairs of the same store (each sample links its clean source pair).
out: runs/distill-small
teacher: runs/teacher-small/final.safetensors
train: ["aquastereo:runs/uw-small"]
variant: supervised        # none | disjoint | share_extractor | share_aggregation | share_iterative | l2 | supervised
k: 2                       # perturbed counterparts per geometry-sharing pair
lambda_sup: 0.2            # weight of the supervised term on the unperturbed underwater pair
lambda_feat: 1.0
stage_weights: [1.0, 1.0, 1.0, 1.0]   # feature scales 1/4, 1/8, 1/16, 1/32
supervise: underwater      # or: perturbed (the K counterparts, patch-affected pixels masked)
student_init: teacher      # teacher | random | PATH.safetensors
perturb:                   # each op: p (chance per sample) and its ranges; false switches it off
  turbidity: {p: 0.5, beta: [0.05, 0.4], veil_gain: [1.0, 1.5]}
  colour: {p: 0.8, gains: [0.8, 1.2], attenuation: [0.0, 0.15], hue: 0.05}
  blur: {p: 0.3, sigma: [0.3, 1.5]}
  patch: {p: 0.3, size: [0.1, 0.25], modes: [mismatch, mix]}
  noise: {p: 0.5, sigma: [0.0, 0.02], shot: [0.0, 0.01]}
  jpeg: {p: 0.5, quality: [30, 90]}
steps: 150
batch_size: 4
lr: 2.0e-4
crop: [64, 96]
log_every: 25
save_every: 50
workers: 0
val: ["aquastereo:runs/uw-small"]
val_every: 50
val_limit: 4
