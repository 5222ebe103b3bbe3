# Training the Dex-Net 2.0 GQ-CNN (RSS 2017) as the paper did; every value is the default, written out.
# `factory train DATASET --out RUN --config gqcnn-2017`; `factory schema --train` lists every field and its source.
kind: train
name: gqcnn-2017
seed: 24098              # gqcnn's training seed
split: image_wise        # RSS: image-wise 80/20
epochs: 5                # RSS: 5 epochs on Dex-Net-Large
batch_size: 128          # RSS and the seed overview (gqcnn's configs: 64)
model:
  variant: "2017"        # one max-pool, 18,025,826 parameters
optimizer:
  base_lr: 0.01
  momentum: 0.9
  decay_rate: 0.95
  decay_epochs: 0.2      # GQ-2017 decay_step_multiplier (gqcnn HEAD: 0.66)
  l2_regularizer: 0.0005
augment:
  noise: true            # Gamma multiplicative + correlated noise, the job's noise model
  symmetry: gqcnn        # gqcnn's 180° rotation and flips (the seed's d4 90° turns change what an image's label is of)
eval_every_epochs: 1.0
