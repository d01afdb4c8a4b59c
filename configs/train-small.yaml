# A CPU-sized run: the small preset on seeded procedural pairs, validated on the Motorcycle pair.
# aquastereo train configs/train-small.yaml        (add --resume to continue from runs/small/last)
# Swap `train` for your generated sets, e.g. [aquastereo:ds-ib, aquastereo:ds-3c], and raise steps.
out: runs/small
model:
  preset: small
train: ["procedural:96x128:64"]
val: [middlebury-motorcycle]
val_every: 200
val_limit: 1
steps: 400
batch_size: 4
lr: 4.0e-4
crop: [96, 128]
log_every: 20
save_every: 100
workers: 0
