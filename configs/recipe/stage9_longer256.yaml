# Stage 9 of the CPU training recipe (checkpoints/README.md): more steps at 256 x 832, stacked on
# stage 5's and stage 8's configs, from stage 8's weights.
#
#   dxq fit --config configs/synthetic_cpu.yaml --config configs/recipe/stage5_resolution.yaml \
#       --config configs/recipe/stage8_resolution256.yaml --config configs/recipe/stage9_longer256.yaml \
#       --model.init_from STAGE8.ckpt
#
# Why: stage 8's validation E_t was still falling steeply at its end (5.69, 4.72, 4.21 cm every 128
# steps) and its flow error at the points is above stage 7's in scene units: the network had not
# finished adapting to the larger input. The same 1,024 scenes, the same peak learning rate and a
# fresh one-cycle schedule, 416 steps (what a session's background run holds at ~13 s a step),
# validated four times.
trainer:
  max_steps: 416
  val_check_interval: 104
  default_root_dir: runs/recipe/stage9
  logger:
    - class_path: lightning.pytorch.loggers.TensorBoardLogger
      init_args: {save_dir: runs/recipe/stage9}
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: runs/recipe/stage9, name: csv}
