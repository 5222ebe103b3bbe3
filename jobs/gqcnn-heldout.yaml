# The Dex-Net 2.0 GQ-CNN (as gqcnn-2017) trained without two object families, so that `factory benchmark` with
# jobs/benchmark-heldout-families.yaml tests it on families it has never seen (our addition, not Dex-Net's).
# `factory train DATASET --out RUN --config gqcnn-heldout` on a merge of the dexnet2 job.
kind: train
name: gqcnn-heldout
seed: 24098
split: image_wise
exclude_families: [mug, toy]   # 22 % positive each in the dexnet2 job, as the whole (39 %) is not
epochs: 5
batch_size: 128
model:
  variant: "2017"
optimizer:
  base_lr: 0.01
  momentum: 0.9
  decay_rate: 0.95
  decay_epochs: 0.2
  l2_regularizer: 0.0005
augment:
  noise: true
  symmetry: gqcnn
eval_every_epochs: 0.02          # ~68,000 steps of datapoints: progress is visible on a CPU, where an epoch is hours
eval_max_datapoints: 20000       # during training; the final evaluation uses all
normalization_max_datapoints: 100000   # GQ-2017: 100 files of 1,000
checkpoint_every_steps: 200
