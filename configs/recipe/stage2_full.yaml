# Stage 2 of the CPU training recipe (configs/recipe/recipe.yaml, docs/recipe.md): the whole network,
# end to end, from the encoders of stage 1. Stacked on configs/synthetic_cpu.yaml.
#
# The auxiliary feature-matching loss stays on, so the encoders keep improving while the GRU
# learns to read their correlation. The pose prior is weak (0.1): at 1 it caps the
# translation correction at about a third even for perfect flow (experiments/pose_layer_oracle.py).
trainer:
  max_epochs: -1
  max_steps: 1000
  val_check_interval: 100
test_after_fit: true
model:
  network:
    depth_dilation: 3
  pose_layer:
    prior_strength: 0.1
  inference:
    inference_weighting: gated   # validation as in the run that made the shipped model (its release sets weighted)
    refinement_rounds: 1          # validation as in the run (the base config now evaluates 4 rounds)
  loss:
    feature_weight: 0.5
  optim:
    lr: 4.0e-4
  panel_every_n_steps: 200
data:
  train:
    kind: synthetic
    num_frames: 2048
    seed: 100
    render_size: [128, 416]
    scan: fov
    rig_rotation_deg: 3.0
    root: runs/recipe/data/train
  # Stages 1-3 run at 128 x 416; configs/synthetic_cpu.yaml evaluates at the shipped model's 256 x 832.
  val:
    kind: synthetic
    num_frames: 16
    seed: 200
    render_size: [128, 416]
    scan: fov
    rig_rotation_deg: 3.0
  test:
    kind: synthetic
    num_frames: 32
    seed: 300
    render_size: [128, 416]
    scan: fov
    rig_rotation_deg: 3.0
  image_size: [128, 416]
  max_points: null
