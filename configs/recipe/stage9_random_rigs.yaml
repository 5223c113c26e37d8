# Stage 9 of the CPU training recipe (configs/recipe/recipe.yaml, docs/recipe.md): the shipped model's
# settings on randomized rigs, each image whole at its own camera's aspect, from stage 8's weights
# (checkpoints/dxq_small_synthetic.ckpt). Stacked on stage 4's, stage 7's and stage 8's configs. Its
# export is checkpoints/dxq_small_anyrig.ckpt.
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
model:
  loss:
    geodesic_weight: 40.0
  optim:
    lr: 2.0e-4
data:
  pixel_budget: 212992          # 256 x 832; every image at its own aspect
  train:
    - kind: synthetic
      num_frames: 1536
      seed: 1200
      scan: fov
      rig: random
      render_size: [256, 832]   # not used by random rigs (each draws its own size); part of the cache's key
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
    render_size: [256, 832]   # not used by random rigs (each draws its own size); part of the cache's key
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
