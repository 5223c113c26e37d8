# Stage 7 of the CPU training recipe (configs/recipe/recipe.yaml, docs/recipe.md): stage 4's settings
# at 256 x 832 (4/3 of stage 4's linear size), stacked on stage 4's config, from stage 6's weights.
#
# Why: after stage 6 the lateral translation (E_y, 3.5 of 5.5 cm) is the error left, and it is not
# the pose prior's doing (without the prior E_y is 3.41 cm, E_t worse). The lateral shift shows only
# in the parallax, the depth-dependent part of the horizontal flow, and the one stage that moved E_y
# was stage 4's step from 128 x 416 to 192 x 624 (5.2 -> 4.4 cm); stages 5 and 6 at that size did
# not. At 256 x 832 a 5 cm lateral shift moves a point at 10 m by about 2.4 px instead of 1.8 px,
# and a 1/8-resolution cell covers 3/4 of the scene it did. About 1.8x the cost of a step.
# The first 1,024 scenes of stages 4-6 (seed 100), rendered at this size; validation and test too.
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
    render_size: [256, 832]
    scan: fov
    rig_rotation_deg: 3.0
    root: runs/recipe/data/train256
    workers: 2                  # the first run writes the 1,024 scenes with 2 processes (6.5 min)
  val:
    kind: synthetic
    num_frames: 16
    seed: 200
    render_size: [256, 832]
    scan: fov
    rig_rotation_deg: 3.0
  test:
    kind: synthetic
    num_frames: 32
    seed: 300
    render_size: [256, 832]
    scan: fov
    rig_rotation_deg: 3.0
  image_size: [256, 832]
