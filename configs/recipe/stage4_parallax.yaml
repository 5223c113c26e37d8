# Stage 4 of the CPU training recipe (checkpoints/README.md): the whole network again, from the
# stage-3 weights, with the training signal aimed at the depth-dependent part of the flow.
#
#   dxq fit --config configs/synthetic_cpu.yaml --config configs/recipe/stage4_parallax.yaml \
#       --model.init_from STAGE3.ckpt
#
# Why: after stage 3 the lateral translation is not estimated. Even on frames perturbed by
# translation alone (+-20 cm, no rotation) the network's horizontal flow is close to a common
# shift, which the pose layer reads as yaw (lateral slope 0.24, vertical 0.55, forward 0.67,
# prior 0). Two changes make the parallax the thing to learn:
#   - half of the samples are perturbed by little rotation (+-0.5 deg) and a larger translation
#     (+-20 cm), so the flow is mostly parallax and a common shift cannot explain it;
#   - the geodesic loss weighs its metre part 4x (pose_translation_weight), and its gradient
#     through the pose layer is exactly the part of the flow that tells a shift from a turn.
trainer:
  max_epochs: -1
  max_steps: 1536
  val_check_interval: 256
  default_root_dir: runs/recipe/stage4
  logger:
    - class_path: lightning.pytorch.loggers.TensorBoardLogger
      init_args: {save_dir: runs/recipe/stage4}
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: runs/recipe/stage4, name: csv}
test_after_fit: true
checkpoint:
  monitor: val_E_t_mean
  filename: best-step{step:06d}-Et{val_E_t_mean:.2f}
last_checkpoint:
  every_n_train_steps: 128
model:
  depth_dilation: 3
  feature_loss_weight: 0.5
  pose_prior_strength: 0.1
  pose_translation_weight: 4.0
  inference_weighting: weighted
  refinement_rounds: 2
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
  max_points: null
  residual_fraction: 0.5
  residual_max_rotation_deg: 0.5
  residual_max_translation: 0.20
