# Stage 4 of the CPU training recipe (configs/recipe/recipe.yaml, docs/recipe.md): the whole network
# at 192 x 624 (1.5x the linear size of stages 1-3), from stage 3's weights. Stacked on
# configs/synthetic_cpu.yaml; stages 5-10 stack on this file too.
#
# Why: the translation lives in the parallax, the depth-dependent part of the flow, and at
# 128 x 416 (f = 241 px) a 5 cm lateral shift moves a point at 5 m by 2.4 px and one at 30 m by
# 0.4 px, against the network's error of 1.3-1.6 px. The network's flow is smoother than the
# truth over depth (near points' flow 0.77x the truth, distant points' 1.6x): it blends near and
# far structure within its 1/8-resolution cells. At 1.5x the size the parallax is 1.5x larger in
# pixels and a cell covers 1.5x less of the scene. The same 1,024 training scenes (seed 100), rendered
# at this size; the evaluation sets too (the test table then runs at 192 x 624).
trainer:
  max_epochs: -1
  max_steps: 640
  val_check_interval: 128
test_after_fit: true
checkpoint:
  monitor: val_E_t_mean
  filename: best-step{step:06d}-Et{val_E_t_mean:.2f}
last_checkpoint:
  every_n_train_steps: 64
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
    num_frames: 1024
    seed: 100
    render_size: [192, 624]
    scan: fov
    rig_rotation_deg: 3.0
    root: runs/recipe/data/train192
  val:
    kind: synthetic
    num_frames: 16
    seed: 200
    render_size: [192, 624]
    scan: fov
    rig_rotation_deg: 3.0
  test:
    kind: synthetic
    num_frames: 32
    seed: 300
    render_size: [192, 624]
    scan: fov
    rig_rotation_deg: 3.0
  image_size: [192, 624]
  max_points: null
  residual_fraction: 0.5
  residual_max_rotation_deg: 1.0
  residual_max_translation: 0.10
