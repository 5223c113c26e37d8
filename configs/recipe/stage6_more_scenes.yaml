# Stage 6 of the CPU training recipe (configs/recipe/recipe.yaml, docs/recipe.md): stage 4's settings,
# stacked on it, from stage 5's weights, on twice the training scenes and at half the peak learning rate.
#
# Why: stages 4 and 5 were still improving at their end (validation E_t fell in every late
# interval), and each fresh one-cycle schedule at lr 2e-4 first undid part of the previous
# stage. Half the peak avoids that bump; the 2,048 scenes (seed 100: the first 1,024 are stage
# 4's) mean that stages 4-6 show the first 1,024 scenes about 6.5 times each instead of 8.5.
trainer:
  max_steps: 1024
  val_check_interval: 256
model:
  optim:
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
