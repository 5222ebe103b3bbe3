# The full Dex-Net 2.0 scale: 1,500 objects, 50 images per stable pose. Dex-Net 2.0 had 6.7 M datapoints
# (4,470 per object); this set makes fewer (bench/bench_fidelity.py counts them): poses that differ only by a turn
# about the table normal are merged (stable_poses.merge_tolerance; unmerged, as Dex-Net, most of the extra
# datapoints would be near-copies of round objects). Every value below is the default; they are written out so
# the file reads as the paper's setup.
name: dexnet2
seed: 20170712
description: Dex-Net 2.0 at full scale on the 1,500-object procedural set.
objects:
  source: procedural
  count: 1500
  target_scale_m: 0.04
  scaling_mode: min
  mass_kg: 1.0
stable_poses:
  min_probability: 0.01
grasps:
  sampler: dexnet        # Dex-Net's AntipodalGraspSampler on its distance grid (bench/peer/README.md §6)
  contact_model: sdf
  target_num_grasps: 100
  per: object
  friction_coef: 0.75    # DN-rel sampling_friction_coef
quality:
  friction_coef: 0.5
  num_quality_samples: 25
  object_perturbation: dexnet  # the object draw as Dex-Net's code applies it (bench/peer/README.md §6.3)
  obj_prealloc_samples: 10     # DN-rel num_prealloc_samples: 10 object draws shared by an object's grasps
  label_threshold: 0.002
camera:
  images_per_stable_pose: 50
  radius_m: [0.65, 0.75]
  polar_rad: [0.057, 0.17]
  focal_px: [520, 530]
  width_px: 600
  height_px: 600
patch:
  crop_px: 96
  final_px: 32
storage:
  format: zarr
  compression: zstd  # the Zarr default, written out
  datapoints_per_chunk: 1000
  uri: out/{name}
