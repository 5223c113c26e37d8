# Stage 10 of the CPU training recipe (configs/recipe/recipe.yaml, docs/recipe.md): stage 9's
# randomized rigs on every scene type (street, highway, parking lot, off-road track), new scenes,
# from stage 9's weights (checkpoints/dxq_small_anyrig.ckpt). Stacked like stage 9, with this file last.
#
# Why: after stage 9 the rotation holds on randomized rigs and the translation does not (it needs
# the parallax between near and far structure, which a network that has seen only streets lined
# with facades may read off the facades); new scenes of more kinds, and a lower peak learning rate
# for a stage that continues one on the same rigs. 448 steps fit about two hours on 2 cores.
trainer:
  max_steps: 448
model:
  optim:
    lr: 1.0e-4
data:
  train:
    - kind: synthetic
      num_frames: 2048
      seed: 1400
      scan: fov
      rig: random
      render_size: [256, 832]   # not used by random rigs (each draws its own size); part of the cache's key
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
