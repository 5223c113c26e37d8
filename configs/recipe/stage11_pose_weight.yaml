# Stage 11 of the CPU training recipe (checkpoints/README.md), a trial: stage 8's settings with the
# pose loss weighted 4x (model.pose_weight 40 instead of 10), stacked on stage 5's and stage 8's
# configs, from stage 8's weights.
#
#   dxq fit --config configs/synthetic_cpu.yaml --config configs/recipe/stage5_resolution.yaml \
#       --config configs/recipe/stage8_resolution256.yaml --config configs/recipe/stage11_pose_weight.yaml \
#       --model.init_from STAGE8.ckpt
#
# Why: stage 9 lowered the flow error at the points by a fifth and bought no translation: what is
# left of E_t is a per-scene error in the flow that the pose layer reads as translation, and the
# flow loss (the mean pixel error) does not see it. The geodesic loss through the pose layer does,
# and it is the paper's point that it trains the flow and its uncertainty end to end; but at
# pose_weight 10 its gradient on the stage-8 weights is about a tenth of the flow loss's (norms
# 16-23 against 87-215 on two training batches at 256 x 832, before the clip to 1). At 40 the two
# are of one size. The same 1,024 training scenes as stage 8 (seed 100, 256 x 832).
trainer:
  max_steps: 384
  val_check_interval: 128
  default_root_dir: runs/recipe/stage11
  logger:
    - class_path: lightning.pytorch.loggers.TensorBoardLogger
      init_args: {save_dir: runs/recipe/stage11}
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: runs/recipe/stage11, name: csv}
model:
  lr: 1.0e-4
  pose_weight: 40.0
