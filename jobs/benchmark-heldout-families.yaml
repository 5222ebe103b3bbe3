# Held-out families for `factory benchmark`: the dexnet2 job's settings (camera, noise, gripper, quality) with another
# seed and only the families a GQ-CNN trained with `exclude_families: [mug, toy]` never saw (jobs/gqcnn-heldout.yaml).
name: benchmark-heldout-families
seed: 20261215
description: "Benchmark objects of families left out of training (mug, toy): dexnet2's settings, another seed."
objects:
  source: procedural
  count: 15
  families: [mug, toy]
  target_scale_m: 0.04
  scaling_mode: min
grasps:
  sampler: dexnet
  contact_model: sdf
  friction_coef: 0.75
quality:
  friction_coef: 0.5
  num_quality_samples: 25
  object_perturbation: dexnet
  obj_prealloc_samples: 10
  label_threshold: 0.002
camera:
  radius_m: [0.65, 0.75]
  polar_rad: [0.057, 0.17]
  focal_px: [520, 530]
  width_px: 600
  height_px: 600
patch:
  crop_px: 96
  final_px: 32
storage:
  uri: out/{name}
