# Stage 11 of the CPU training recipe (configs/recipe/recipe.yaml, docs/recipe.md): stage 10 on twice
# as many new scenes of every type (4,096, seed 1500) for 704 steps, from stage 10's weights. Stacked
# like stage 10, with this file last. Its export was checkpoints/dxq_small_anyrig.ckpt until 2026-12-24;
# stage 12 (stage12_suburb.yaml) continues from it.
#
# Why: stage 10 moved the random-rig validation set only a little (E_t 13.6 -> 12.3 cm, E_r 0.71 ->
# 0.73 deg over 448 steps); a longer stage on fresh scenes tests whether the translation is limited by
# the steps or by what the network can read off one frame.
trainer:
  max_steps: 704
model:
  optim:
    lr: 1.0e-4
data:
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
