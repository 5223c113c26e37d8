# Stage 7 of the CPU training recipe (checkpoints/README.md): stage 5's settings, stacked on it,
# from stage 6's weights, on twice the training scenes and at half the peak learning rate.
#
#   dxq fit --config configs/synthetic_cpu.yaml --config configs/recipe/stage5_resolution.yaml \
#       --config configs/recipe/stage7_more_scenes.yaml --model.init_from STAGE6.ckpt
#
# Why: stages 5 and 6 were still improving at their end (validation E_t fell in every late
# interval), and each fresh one-cycle schedule at lr 2e-4 first undid part of the previous
# stage. Half the peak avoids that bump; the 2,048 scenes (seed 100: the first 1,024 are stage
# 5's) mean that stages 5-7 show the first 1,024 scenes about 6.5 times each instead of 8.5.
trainer:
  max_steps: 1024
  val_check_interval: 256
  default_root_dir: runs/recipe/stage7
  logger:
    - class_path: lightning.pytorch.loggers.TensorBoardLogger
      init_args: {save_dir: runs/recipe/stage7}
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: runs/recipe/stage7, name: csv}
model:
  lr: 1.0e-4
data:
  train:
    kind: synthetic
    num_frames: 2048
    seed: 100
    render_size: [192, 624]
    scan: fov
    rig_rotation_deg: 3.0
    root: runs/recipe/data/train192_2048
