# Stage 12 of the CPU training recipe (checkpoints/README.md): the shipped model's settings on
# randomized rigs, each image whole at its own camera's aspect, from the shipped weights.
# Stacked on stage 5's, stage 8's and stage 11's configs:
#
#   dxq fit --config configs/synthetic_cpu.yaml --config configs/recipe/stage5_resolution.yaml \
#       --config configs/recipe/stage8_resolution256.yaml --config configs/recipe/stage11_pose_weight.yaml \
#       --config configs/recipe/stage12_random_rigs.yaml --model.init_from checkpoints/dxq_small_synthetic.ckpt
#
# Why: the shipped model learnt one rig (a KITTI-like camera, an HDL-64E, one mount) and on the
# rigs of other datasets it moves the extrinsic by metres. Here every training scene draws its own
# camera (40-120 deg field of view, aspect 4:3 to 4:1, off-centre principal point), LiDAR (16 to
# 128 beams, uniform and non-uniform patterns) and mount (0.1-2 m lever arms, 1.2-2.2 m high,
# facing forward, sideways or backward) (data/synthetic/random_rig.py, docs/synthetic.md), and the
# network sees each image whole at its aspect at 256 x 832's pixel count (data.pixel_budget), batched
# by size. A quarter of the scenes keep the KITTI-like rig, so that rig is not forgotten.
trainer:
  max_steps: 384
  val_check_interval: 128
  default_root_dir: runs/recipe/stage12
  logger:
    - class_path: lightning.pytorch.loggers.TensorBoardLogger
      init_args: {save_dir: runs/recipe/stage12}
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: runs/recipe/stage12, name: csv}
model:
  lr: 2.0e-4
  pose_weight: 40.0
data:
  pixel_budget: 212992          # 256 x 832; every image at its own aspect
  train:
    - kind: synthetic
      num_frames: 1536
      seed: 1200
      scan: fov
      rig: random
      pixel_budget: 212992
      rig_rotation_deg: 3.0
      root: runs/recipe/data/train_random_rigs
      workers: 2
    - kind: synthetic
      num_frames: 512
      seed: 100
      render_size: [256, 832]
      scan: fov
      rig_rotation_deg: 3.0
      root: runs/recipe/data/train256_first512
      workers: 2
  val:
    kind: synthetic
    num_frames: 32
    seed: 1300
    scan: fov
    rig: random
    pixel_budget: 212992
    rig_rotation_deg: 3.0
    root: runs/recipe/data/val_random_rigs
  test:
    kind: synthetic
    num_frames: 32
    seed: 300
    render_size: [256, 832]
    scan: fov
    rig_rotation_deg: 3.0
