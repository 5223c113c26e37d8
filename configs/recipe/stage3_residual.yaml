# Stage 3 of the CPU training recipe (configs/recipe/recipe.yaml, docs/recipe.md): the whole network
# again, with half of the training samples perturbed within the small residual a first pass leaves
# (rotation within +-1 deg per axis, translation still +-10 cm), and two rounds at evaluation.
# Stacked on configs/synthetic_cpu.yaml, from stage 2's weights.
#
# Why: after stage 2 the flow's errors are spatially structured, not noise: the network
# under-predicts the depth-dependent part of the flow (parallax), which is what carries the
# translation, and a second round from the first round's estimate already lowers E_t a little.
# In the residual samples the parallax is most of the flow, so the flow loss is about it.
trainer:
  max_epochs: -1
  max_steps: 1536
  val_check_interval: 256
test_after_fit: true
checkpoint:
  monitor: val_E_t_mean
  filename: best-step{step:06d}-Et{val_E_t_mean:.2f}
last_checkpoint:
  every_n_train_steps: 128
model:
  network:
    depth_dilation: 3
  pose_layer:
    prior_strength: 0.1
  inference:
    inference_weighting: weighted
    refinement_rounds: 2
  loss:
    feature_weight: 0.5
  optim:
    lr: 2.0e-4
  panel_every_n_steps: 256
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
  residual_fraction: 0.5
  residual_max_rotation_deg: 1.0
  residual_max_translation: 0.10
