# Stage 6 of the CPU training recipe (checkpoints/README.md): stage 5's settings again, stacked on
# it, from stage 5's weights, for 512 more steps (stage 5's validation curve was still falling).
#
#   dxq fit --config configs/synthetic_cpu.yaml --config configs/recipe/stage5_resolution.yaml \
#       --config configs/recipe/stage6_longer.yaml --model.init_from STAGE5.ckpt
#
# Only the step count and the run folder differ from stage 5 (a fresh one-cycle schedule at the
# same peak: its first steps undo part of stage 5, then it gains; stage 7 halves the peak).
trainer:
  max_steps: 512
  default_root_dir: runs/recipe/stage6
  logger:
    - class_path: lightning.pytorch.loggers.TensorBoardLogger
      init_args: {save_dir: runs/recipe/stage6}
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: runs/recipe/stage6, name: csv}
