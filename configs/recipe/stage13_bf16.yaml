# Stage 13 of the CPU training recipe (configs/recipe/recipe.yaml, docs/recipe.md): stage 12 continued
# on fresh scenes of every type for 1,024 steps, in bfloat16 mixed precision, from stage 12's weights.
# Stacked like stage 12, with this file last. Its export (stage 12's inference settings, the Huber kernel
# included) is checkpoints/dxq_small_anyrig.ckpt.
#
# Why: every stage so far has moved the randomized rigs' translation a little (stage 11 -> 12: E_t
# 8.8 -> 7.9 cm) and none has reached a plateau; steps are what the CPU lacks. bfloat16 autocast makes a
# training step 1.30x faster on this CPU (avx512_bf16; benchmarks/profile_training_step.py
# --precision bf16-mixed: 3.53 s against 4.59 s), the renderer, the correlation volume, the pose layer
# and the geodesic loss stay in float32 / float64 (they turn autocast off). The scenes are new (seeds
# 1800 and 1900, never used before): 1,536 hedge-lined suburbs, the hardest type, and 3,072 of the
# other types, with the 512 KITTI-like scenes that keep the KITTI rig in view.
trainer:
  max_steps: 1024
  precision: bf16-mixed
model:
  optim:
    lr: 1.0e-4
data:
  train:
    - kind: synthetic
      num_frames: 1536
      seed: 1800
      scan: fov
      rig: random
      render_size: [256, 832]   # not used by random rigs (each draws its own size); part of the cache's key
      pixel_budget: 212992
      rig_rotation_deg: 3.0
      scene_types: [suburb]
      root: runs/recipe/data/train_random_rigs_suburb_1800
      workers: 2
    - kind: synthetic
      num_frames: 3072
      seed: 1900
      scan: fov
      rig: random
      render_size: [256, 832]
      pixel_budget: 212992
      rig_rotation_deg: 3.0
      scene_types: [street, highway, parking, offroad]
      root: runs/recipe/data/train_random_rigs_types_1900
      workers: 2
    - kind: synthetic
      num_frames: 512
      seed: 100
      render_size: [256, 832]
      scan: fov
      rig_rotation_deg: 3.0
      root: runs/recipe/data/train256_first512
      workers: 2
