# A trial of the CPU training recipe (docs/recipe.md), not kept: stage 11 with real KITTI frames mixed
# in, stacked like stage 11 (this file in place of stage11_more_types.yaml), from stage 11's weights.
# Result (2026-12-24, 512 steps, 40 min on 2 threads; docs/experiments.md): held-out real KITTI frames
# one at a time 13.4 cm / 1.07 deg -> 7.6 cm / 0.59 deg, but KITTI-360 (a rig never trained on)
# E_r 1.03 -> 1.79 deg and the held-out random rigs E_t 8.76 -> 10.07 cm.
#
#   dxq fit --config configs/synthetic_cpu.yaml --config configs/recipe/stage4_resolution192.yaml \
#       --config configs/recipe/stage7_resolution256.yaml --config configs/recipe/stage8_pose_weight.yaml \
#       --config configs/recipe/stage9_random_rigs.yaml --config configs/tried/real_frames.yaml \
#       --model.init_from checkpoints/dxq_small_anyrig.ckpt --trainer.default_root_dir runs/tried/real_frames
#
# Why: on synthetic rigs the random-rig model is near its goals, on real frames it is not (one KITTI
# frame: 13.4 cm / 1.07 deg against 4.4 cm / 0.21 deg on the synthetic KITTI-like rig): the gap is the
# images and scans themselves. Real frames are few, so each is listed many times (`repeat`), every
# listing with its own random perturbation, about a fifth of the samples; the photometric augmentation
# is on, so that 14 images are not learned by heart.
#
# Which real frames: KITTI raw frames 0-9 of the sample drive and the four KITTI object frames that are
# not in the held-out set (training/velodyne_reduced 000008 and 000134, testing 000007, unknown_split
# 000001). Held out: KITTI raw 10-19, KITTI object training/velodyne (000000, 000001, 000002, 000114),
# and every KITTI-360 frame (a camera, LiDAR mount and city never trained on). Point the real sources at
# your copy with their `root` (they read the sample frames by default).
trainer:
  max_steps: 512
model:
  optim:
    lr: 1.0e-4
data:
  augment:
    p: 0.8
  train:
    - kind: synthetic
      num_frames: 4096
      seed: 1500
      scan: fov
      rig: random
      render_size: [256, 832]   # not used by random rigs (each draws its own size); part of the cache's key
      pixel_budget: 212992
      rig_rotation_deg: 3.0
      scene_types: [street, highway, parking, offroad]
      root: runs/recipe/data/train_random_rigs_types_1500
      workers: 2
    - kind: synthetic
      num_frames: 512
      seed: 100
      render_size: [256, 832]
      scan: fov
      rig_rotation_deg: 3.0
      root: runs/recipe/data/train256_first512
      workers: 2
    - kind: kitti_raw
      root: ../shared/data/kitti_raw
      date: "2011_09_26"
      sequences: ["unknown"]
      stop: 10
      repeat: 96
    - kind: kitti_object
      root: ../shared/data/kitti_object
      split: training
      velodyne: velodyne_reduced
      repeat: 96
    - kind: kitti_object
      root: ../shared/data/kitti_object
      split: testing
      repeat: 96
    - kind: kitti_object
      root: ../shared/data/kitti_object
      split: unknown_split
      repeat: 96
