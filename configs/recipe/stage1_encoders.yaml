# Stage 1 of the CPU training recipe (configs/recipe/recipe.yaml, docs/recipe.md): the two encoders
# alone learn to match the depth image to the camera image, on the feature-matching cross-entropy.
# Stacked on configs/synthetic_cpu.yaml, from scratch.
#
# Such a step skips the context encoder, the GRU and the pose layer (about a third of the cost
# of a full step on the CPU), so thousands of them are affordable; the GRU of stage 2 then reads
# a correlation that already points at the match. The validation logs val_match_u_err /
# val_match_v_err (the correlation peak's error per axis, px) and val_flow_* (the network's flow).
trainer:
  max_epochs: -1
  max_steps: 2500
  val_check_interval: 256
test_after_fit: false
checkpoint:
  monitor: val_match_u_err
  filename: best-step{step:06d}-matchu{val_match_u_err:.2f}
model:
  network:
    depth_dilation: 3
  inference:
    refinement_rounds: 1          # validation as in the run (the base config now evaluates 4 rounds)
  optim:
    feature_warmup_steps: 2500
    lr: 1.0e-3
  panel_every_n_steps: 0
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
