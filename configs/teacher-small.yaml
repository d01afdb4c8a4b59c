# The teacher for self-distillation: the small preset trained on the *clean* source pairs of a store.
#   aquastereo generate --out runs/uw-small --source procedural:96x128 --renderer analytic --num 16 --sweep water=II,1C,3C
#   aquastereo train configs/teacher-small.yaml
#   aquastereo distill configs/distill-small.yaml
out: runs/teacher-small
model:
  preset: small
train: ["aquastereo-clean:runs/uw-small"]
steps: 300
batch_size: 4
lr: 4.0e-4
crop: [64, 96]
log_every: 25
save_every: 100
workers: 0
