# Held-out objects for `factory benchmark`: the dexnet2-60 job's settings (camera, noise, gripper, quality) with
# another seed, so every object is new to a GQ-CNN trained on that job. For objects of unseen families, train on a
# job whose objects.families leaves some out and list those here instead.
name: benchmark-heldout
seed: 20260515
description: "Benchmark objects: dexnet2-60's settings, another seed (objects never trained on)."
objects:
  source: procedural
  count: 15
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
