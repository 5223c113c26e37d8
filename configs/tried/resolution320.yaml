# A trial of the CPU training recipe (docs/recipe.md), not kept: stage 7's settings at 320 x 1024
# (5/4 of stage 7's linear size), stacked on stage 4's config, from stage 7's weights. Result
# (2026-12-22, 384 steps, 90 min on 2 threads): 4.57 cm on 32 validation scenes against stage 7's
# 4.39 (docs/experiments.md, where this run is called stage 10).
#
#   dxq fit --config configs/synthetic_cpu.yaml --config configs/recipe/stage4_resolution192.yaml \
#       --config configs/tried/resolution320.yaml --model.init_from STAGE7_WEIGHTS.ckpt \
#       --trainer.default_root_dir runs/tried/resolution320
#
# Why: the translation has moved with each step in input size (stage 4 at 192 x 624, stage 7 at
# 256 x 832) and not with more steps at one size (stages 5 and 6, and a longer stage 7). The lateral
# error is still the largest part of E_t after stage 7; at 320 x 1024 a 5 cm lateral shift moves a
# point at 10 m by 3.0 px instead of 2.4 px. A first 128-step trial adapted more slowly than stage 7
# did (validation 5.87 cm at step 128 against stage 7's 5.69), so this trial runs stage 7's full length.
# The first 1,024 scenes of stages 4-7 (seed 100), rendered at this size; validation and test too.
trainer:
  max_steps: 384
  val_check_interval: 128
model:
  optim:
    lr: 1.0e-4
data:
  train:
    kind: synthetic
    num_frames: 1024
    seed: 100
    render_size: [320, 1024]
    scan: fov
    rig_rotation_deg: 3.0
    root: runs/recipe/data/train320
    workers: 2                  # the first run writes the 1,024 scenes with 2 processes (4-10 min)
  val:
    kind: synthetic
    num_frames: 16
    seed: 200
    render_size: [320, 1024]
    scan: fov
    rig_rotation_deg: 3.0
  test:
    kind: synthetic
    num_frames: 32
    seed: 300
    render_size: [320, 1024]
    scan: fov
    rig_rotation_deg: 3.0
  image_size: [320, 1024]
