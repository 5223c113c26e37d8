# Stage 13 of the CPU training recipe (checkpoints/README.md), prepared and not yet run: stage 12's
# randomized rigs on every scene type (street, highway, parking lot, off-road track) and twice the
# scenes, from stage 12's weights. Stacked like stage 12, with this file last:
#
#   dxq fit --config configs/synthetic_cpu.yaml --config configs/recipe/stage5_resolution.yaml \
#       --config configs/recipe/stage8_resolution256.yaml --config configs/recipe/stage11_pose_weight.yaml \
#       --config configs/recipe/stage12_random_rigs.yaml --config configs/recipe/stage13_scene_types.yaml \
#       --model.init_from checkpoints/dxq_small_anyrig.ckpt
#
# Why: after stage 12 the rotation holds on randomized rigs and the translation does not (it needs
# the parallax between near and far structure, which a network that has seen only streets lined
# with facades may read off the facades); more scenes of more kinds, and a lower peak learning rate
# for a stage that continues one on the same rigs.
trainer:
  max_steps: 768
  default_root_dir: runs/recipe/stage13
  logger:
    - class_path: lightning.pytorch.loggers.TensorBoardLogger
      init_args: {save_dir: runs/recipe/stage13}
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: runs/recipe/stage13, name: csv}
model:
  lr: 1.0e-4
data:
  train:
    - kind: synthetic
      num_frames: 3072
      seed: 1400
      scan: fov
      rig: random
      pixel_budget: 212992
      rig_rotation_deg: 3.0
      scene_types: [street, highway, parking, offroad]
      root: runs/recipe/data/train_random_rigs_types
      workers: 2
    - kind: synthetic
      num_frames: 512
      seed: 100
      render_size: [256, 832]
      scan: fov
      rig_rotation_deg: 3.0
      root: runs/recipe/data/train256_first512
      workers: 2
