# Stage 12 of the CPU training recipe (configs/recipe/recipe.yaml, docs/recipe.md): stage 11 continued on
# hedge-lined suburban streets (scene type `suburb`) mixed with the scenes it was trained on, 512 steps,
# from stage 11's weights. Stacked like stage 11, with this file last. Its export (with the Huber kernel
# of 3 px in the pose layer, chosen on tuning rigs) was checkpoints/dxq_small_anyrig.ckpt until
# 2026-12-24 (the file's git history has it); stage 13 (stage13_bf16.yaml) continues from it.
#
# Why: on KITTI-360 (never trained on) stage 11's flow is good on the road and the far scene (3-5 px)
# and off by 25-45 px on the tall hedge that fills the left third of the drive's images, with many
# points, so the pose follows the hedge (E_x +25 cm on average). A tall hedge is leaf texture in the
# image and a smooth plane in the scan, with one depth edge along its top: nothing in the earlier
# training scenes looks like it (their hedges are low and stand in front of facades). A third of the
# samples are new `suburb` scenes (1,024, seed 1700), the rest stage 10's scenes of every other type
# (2,048) and the 512 KITTI-like ones.
trainer:
  max_steps: 512
model:
  optim:
    lr: 1.0e-4
data:
  train:
    - kind: synthetic
      num_frames: 1024
      seed: 1700
      scan: fov
      rig: random
      render_size: [256, 832]   # not used by random rigs (each draws its own size); part of the cache's key
      pixel_budget: 212992
      rig_rotation_deg: 3.0
      scene_types: [suburb]
      root: runs/recipe/data/train_random_rigs_suburb_1700
      workers: 2
    - kind: synthetic
      num_frames: 2048
      seed: 1400
      scan: fov
      rig: random
      render_size: [256, 832]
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
